"""docs/evaluation.md: every table is generated, from the reports the page command
(``python docs/evaluation_page.py``) runs."""

from __future__ import annotations

import importlib.util
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from driftloc.cellmap import build_chain
from driftloc.evaluation import EvaluationConfig, run_evaluation
from driftloc.evaluation.report.page import TABLES, PageInputs, boundary, headline, same_drifters, versus
from driftloc.fields import two_sinks
from driftloc.model import make_model

DOCS = Path(__file__).resolve().parents[2] / "docs"
PAGE = DOCS / "evaluation.md"


def _generator():
    """``docs/evaluation_page.py``, the page's generator (a script, not a module of the package)."""
    name = "evaluation_page"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, DOCS / "evaluation_page.py")
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module  # its dataclasses look their module up
        spec.loader.exec_module(module)
    return sys.modules[name]


gen = _generator()
PAGE_TRUTHS, copy_figures, render = gen.PAGE_TRUTHS, gen.copy_figures, gen.render
block_names, figures, fill, tables_outside_blocks = gen.block_names, gen.figures, gen.fill, gen.tables_outside_blocks


@pytest.fixture(scope="module")
def reports(tmp_path_factory):
    """The page's two reports on a tiny analytic ocean: the RK4 and the Euler chain."""
    layer = two_sinks(15, 21, speed=0.1)
    cfg = EvaluationConfig.quick(truth=PAGE_TRUTHS, truth_record=0, particles=20, runs=4)
    out = {}
    # (on this smooth ocean the two integrators give the same chain: the Euler model also gets
    # another r, so that its chain samples differ, as they do on the sample)
    for name, integrator, r in (("default", "rk4", 0.8), ("euler", "euler", 0.5)):
        model = make_model(build_chain(layer, dt=6000.0, r=r, littoral=0, integrator=integrator), name=name)
        out[name] = run_evaluation(
            model, config=cfg, truth_layer=layer, progress=False, report_dir=tmp_path_factory.mktemp(name)
        )
    return out


@pytest.fixture(scope="module")
def series_reports():
    """The series part of the page on a tiny series: a uniform current east for a day, then
    west (hourly records, 3 days), its three models (time-varying, frozen first record, 25 h
    mean of the first day) as the page makes them."""
    from driftloc.evaluation.report.series import LATER_MODELS, SERIES_MODELS
    from driftloc.fields import regular_layer
    from driftloc.roms.timemean import time_mean

    t = np.arange(73, dtype=np.float64)
    u = (np.sign(24.0 - t) * 3000.0 / 43200.0)[:, None, None] * np.ones((73, 9, 40))
    times = np.datetime64("2024-01-01T00:00:00", "s") + (t * 3600).astype("timedelta64[s]")
    layer = regular_layer(u, np.zeros_like(u), 1000.0, times=times, name="east-then-west")
    layers = {
        "time-varying": (layer, True),
        "frozen first record": (layer.select_record(0), False),
        "25 h mean of the first day": (time_mean(layer, None, 25.0), False),
    }
    assert set(layers) == set(SERIES_MODELS)
    out = {}
    for label, (lay, tv) in layers.items():
        model = make_model(build_chain(lay, dt=43200.0, littoral=0, time_varying=tv), name=label)
        truths = ("rk4-forecast", "later-day") if label in LATER_MODELS else ("rk4-forecast",)
        cfg = EvaluationConfig.quick(truth=truths, runs=3, steps=(1, 2), experiments=("length",), particles=20)
        out[label] = run_evaluation(model, config=cfg, truth_layer=layer, progress=False, examples=False)
    return out


@pytest.fixture(scope="module")
def inputs(reports, series_reports) -> PageInputs:
    prediction = {"prediction": "| pred |\n|---|", "prediction-series": "| pred s |\n|---|"}
    return PageInputs(
        reports["default"], reports["euler"], "| cal d |\n|---|", "| cal e |\n|---|", series_reports, prediction
    )


def test_every_table_on_the_page_is_generated():
    page = PAGE.read_text()
    assert tables_outside_blocks(page) == []
    names = block_names(page)
    assert names and set(names) <= set(TABLES) and len(names) == len(set(names))
    assert set(TABLES) == set(names), "a table the page no longer shows"


def test_the_page_fills_from_the_reports(reports, inputs, tmp_path):
    page = PAGE.read_text()
    text = render(page, inputs)
    assert block_names(text) == block_names(page)
    assert tables_outside_blocks(text) == []
    # the prose stays as written
    prose = [line for line in page.split("\n") if line and not line.lstrip().startswith(("|", "<!--"))]
    assert [line for line in text.split("\n") if line and not line.lstrip().startswith(("|", "<!--"))] == prose
    assert "| cal e |" in text and "   | cal e |" in text  # indented as in its list item
    # every figure the page shows is one the reports wrote
    copied = copy_figures(page, reports, tmp_path / "img")
    assert sorted(p.name for p in copied) == sorted(f"{name}.png" for name, _, _ in figures(page))
    assert all(p.read_bytes()[:4] == b"\x89PNG" for p in copied)
    with pytest.raises(ValueError, match="unknown table block"):
        render("<!-- table: nonsense -->\n| x |\n<!-- /table -->\n", inputs)
    with pytest.raises(ValueError, match="line 3: a table outside"):
        fill("text\n\n| a | b |\n|---|---|\n", lambda name: "")


def _rows(table: str) -> dict[str, list[str]]:
    out = {}
    for line in table.split("\n")[2:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        out[cells[0]] = cells[1:]
    return out


def test_headline_cells_are_the_medians_of_the_runs(reports):
    rep = reports["default"]
    rows = _rows(headline(rep))
    for s in rep.settings():
        for i, c in enumerate(rep.configs("length")):
            want = [
                np.median([r.final_km for r in rep.select(setting=s, config=c, method=m)])
                for m in ("hmm", "dead_reckoning", "particle_filter")
            ]
            assert rows[f"`{s}`"][i] == " / ".join(f"{v:.1f}" for v in want)
        hmm_lower = all(
            np.median([r.final_km for r in rep.select(setting=s, config=c, method="hmm")])
            < np.median([r.final_km for r in rep.select(setting=s, config=c, method="dead_reckoning")])
            for c in rep.configs("length")
        )
        assert (rows[f"`{s}`"][-1] == "**yes**") == hmm_lower


def test_the_models_are_compared_on_the_same_drifters_only(reports):
    d, e = reports["default"], reports["euler"]
    # the continuous truths do not depend on the model; the chain's samples do
    assert same_drifters(d, e, "rk4") and same_drifters(d, e, "rk4-perturbed")
    rows = _rows(versus(d, e))
    assert "`rk4`" in rows and "`chain`" not in rows
    a = np.array([r.final_km for r in d.select(setting="rk4", experiment="length", method="hmm")])
    b = np.array([r.final_km for r in e.select(setting="rk4", experiment="length", method="hmm")])
    assert rows["`rk4`"][3] == f"{100 * np.mean(a < b):.0f} % / {100 * np.mean(a > b):.0f} %"


def test_the_series_tables_show_each_model_and_its_targets(series_reports):
    from driftloc.evaluation.report.series import forecast_time, later_day, later_day_end
    from driftloc.evaluation.targets import final_target

    rows = _rows(forecast_time(series_reports))
    assert list(rows) == list(series_reports)  # every model runs rk4-forecast
    rep = series_reports["time-varying"]
    want = [
        np.median([r.final_km for r in rep.select(setting="rk4-forecast", config="2", method=m)])
        for m in ("hmm", "hmm_mean", "dead_reckoning", "particle_filter")
    ]
    assert rows["time-varying"][1] == " / ".join(f"{v:.1f}" for v in want)
    later = _rows(later_day(series_reports))
    assert list(later) == ["frozen first record", "25 h mean of the first day"]  # not the time-varying one
    for label, cells in later.items():
        chk = final_target(series_reports[label], "later-day")
        assert (cells[2] == "**met**") == chk.met
        assert "% [" in cells[4] and cells[4].endswith("]")
    assert list(_rows(later_day_end(series_reports))) == list(later)


def test_the_boundary_split_counts_every_drifter(reports):
    rep = reports["default"]
    rows = _rows(boundary(rep))
    for s in rep.settings():
        recs = rep.select(setting=s, experiment="length", method="hmm")
        wall = sum(bool(rep.grid.boundary[r.end_cell]) for r in recs)
        assert (int(rows[f"`{s}`"][0]), int(rows[f"`{s}`"][2])) == (len(recs) - wall, wall)


@pytest.mark.slow
def test_the_generator_fills_the_page_from_a_tiny_run(tmp_path):
    """``regenerate`` end to end on the sample at a tiny size: both models, both evaluations and
    calibration grids, the tidal series; every block filled, the prose kept, the figures copied."""
    quick = gen.QUICK
    tiny = replace(
        quick,
        config=replace(
            quick.config,
            runs=2,
            steps=(3, 4),
            region_runs=1,
            region_steps=3,
            start_runs=2,
            start_steps=3,
            particles=20,
            smoother_particles=10,
            max_regions=2,
        ),
        calibration={"r_values": (0.8,), "q_values": (0.8,), "runs": 1, "steps": (3,), "truth": ("heading",)},
        series=replace(quick.series, runs=2, steps=(1, 2), particles=20, smoother_particles=10),
    )
    out = tmp_path / "docs" / "evaluation.md"
    out.parent.mkdir()
    written = gen.regenerate(PAGE, out, tmp_path / "work", tiny, progress=False, say=lambda m: None)
    text = out.read_text()
    assert written["page"] == out and block_names(text) == block_names(PAGE.read_text())
    assert tables_outside_blocks(text) == []
    assert "| r = 0.8 | **" in text  # the 1 x 1 calibration grids, best in bold
    assert sorted(p.name for k, p in written.items() if k != "page") == sorted(
        f"{name}.png" for name, _, _ in figures(PAGE.read_text())
    )
    with pytest.raises(ValueError, match="unknown table block"):
        bad = tmp_path / "bad.md"
        bad.write_text("<!-- table: nonsense -->\n| x |\n<!-- /table -->\n")
        gen.regenerate(bad, tmp_path / "bad-out.md", tmp_path / "work", tiny, progress=False)

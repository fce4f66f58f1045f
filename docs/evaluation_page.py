"""Regenerating ``docs/evaluation.md``: build the sample's two models, run both evaluations and
both calibration grids, and fill the page's tables and figures.

Run from the repository root::

    python docs/evaluation_page.py            # rewrites docs/evaluation.md and docs/img/evaluation/
                                              # (about 40 minutes under nice on this machine)
    python docs/evaluation_page.py --quick --out /tmp/evaluation.md   # a small run (minutes)

The page is a template: prose written by hand, tables in generated blocks, figures by name. A
generated block is

.. code-block:: markdown

    <!-- table: headline -->
    | ... the table ... |
    <!-- /table -->

and is replaced by the table of that name (indented as the markers are, e.g. inside a list
item); the tables are :data:`driftloc.evaluation.report.page.TABLES`. A figure is a link
``img/evaluation/NAME.png``: ``euler_NAME`` is the Euler report's figure ``NAME``, any other the
default report's. A markdown table outside a block is an error, so that every table on the page
is generated.
"""

from __future__ import annotations

import argparse
import re
import shutil
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's driftloc

from driftloc.cellmap import Chain  # noqa: E402
from driftloc.evaluation.calibrate import calibrate  # noqa: E402
from driftloc.evaluation.config import EvaluationConfig  # noqa: E402
from driftloc.evaluation.report.page import TABLES, PageInputs  # noqa: E402
from driftloc.evaluation.results import EvaluationReport  # noqa: E402
from driftloc.evaluation.runner import run_evaluation  # noqa: E402
from driftloc.layer import Layer  # noqa: E402

# ------------------------------------------------------------------------------- the template

BLOCK = re.compile(
    r"^(?P<indent>[ \t]*)<!-- table: (?P<name>[a-z0-9-]+) -->\n(?P<body>.*?)^(?P=indent)<!-- /table -->$", re.M | re.S
)
FIGURE = re.compile(r"\]\(img/evaluation/(?P<name>[A-Za-z0-9_]+)\.png\)")
#: the prefix of the Euler report's figures on the page
EULER_PREFIX = "euler_"


def block_names(page: str) -> list[str]:
    """Names of the generated blocks, in page order."""
    return [m["name"] for m in BLOCK.finditer(page)]


def tables_outside_blocks(page: str) -> list[int]:
    """1-based numbers of the lines that start a markdown table outside every generated block
    (fenced code is not markdown)."""
    spans = [(m.start(), m.end()) for m in BLOCK.finditer(page)]
    out, pos, fenced, previous_table = [], 0, False, False
    for number, line in enumerate(page.split("\n"), start=1):
        start = pos
        pos += len(line) + 1
        if line.lstrip().startswith("```"):
            fenced = not fenced
        is_table = not fenced and line.lstrip().startswith("|")
        inside = any(a <= start < b for a, b in spans)
        if is_table and not previous_table and not inside:
            out.append(number)
        previous_table = is_table
    return out


def fill(page: str, table: Callable[[str], str]) -> str:
    """``page`` with every generated block's body replaced by ``table(name)``; ``ValueError``
    naming the first table outside the blocks."""
    outside = tables_outside_blocks(page)
    if outside:
        raise ValueError(f"line {outside[0]}: a table outside the generated blocks (<!-- table: NAME -->)")

    def body(m: re.Match[str]) -> str:
        pad = m["indent"]
        lines = [pad + line for line in table(m["name"]).rstrip().split("\n")]
        return "\n".join([f"{pad}<!-- table: {m['name']} -->", *lines, f"{pad}<!-- /table -->"])

    return BLOCK.sub(body, page)


def figures(page: str) -> list[tuple[str, str, str]]:
    """``(page name, report, report figure name)`` of every figure the page shows, with report
    ``"default"`` or ``"euler"``, in page order without repeats."""
    seen: dict[str, tuple[str, str, str]] = {}
    for m in FIGURE.finditer(page):
        name = m["name"]
        if name.startswith(EULER_PREFIX):
            seen.setdefault(name, (name, "euler", name.removeprefix(EULER_PREFIX)))
        else:
            seen.setdefault(name, (name, "default", name))
    return list(seen.values())


# ------------------------------------------------------------------------------- the run

#: the settings of the page: the two headline settings first, then the sector-compass ones for
#: comparison; the other-record truth is record 3 of the sample (3 h later: the shipped sample has
#: no other day)
PAGE_TRUTHS: tuple[str, ...] = ("heading", "heading-mismatch", "chain", "rk4", "rk4-perturbed", "rk4-layer")
TRUTH_RECORD = 3


@dataclass(frozen=True)
class PageRun:
    """How much the page runs: the evaluation and the calibration grids (``calibrate``
    arguments)."""

    config: EvaluationConfig
    calibration: dict[str, Any] = field(default_factory=dict)
    #: the methods of the Euler model's evaluation (the page compares only these across models)
    euler_methods: tuple[str, ...] = ("hmm", "hmm_end", "dead_reckoning", "particle_filter", "straight_line")
    #: the evaluations of the tidal series' models (experiment 1 only; the truths are set per
    #: model, :data:`~driftloc.evaluation.report.series.SERIES_MODELS`)
    series: EvaluationConfig = field(
        default_factory=lambda: EvaluationConfig(
            runs=30, steps=(2, 4, 6, 8), experiments=("length",), particles=300, smoother_particles=100
        )
    )
    #: days of the tidal series (hourly records): its first day makes the frozen models, and
    #: ``later-day`` drifts from ``series.truth_offset_h`` later through ``max(series.steps)`` steps
    series_days: float = 5.0
    #: simulated drifters per setting of the prediction tables, and the particles of its cloud
    prediction_drifters: int = 30
    prediction_particles: int = 300


#: the published page, sized to what one core of a 2-core machine shared by several jobs
#: finishes in about 40 minutes under ``nice`` (the page states the sizes): 10 drifters per
#: length at 20, 60 and 100 readings, 300 particles (100 kept for the smoother), the 3 x 2
#: calibration grids on 4 drifters per length in the headline setting, 30 drifters per length on
#: the tidal series. Still small: the page gives bootstrap intervals where it draws conclusions.
FULL = PageRun(
    EvaluationConfig(
        truth=PAGE_TRUTHS,
        truth_record=TRUTH_RECORD,
        runs=10,
        steps=(20, 60, 100),
        region_runs=3,
        start_runs=5,
        particles=300,
        smoother_particles=100,
    ),
    {"r_values": (0.6, 0.8, 0.95), "q_values": (0.65, 0.8), "runs": 4, "steps": (20, 60, 100), "truth": ("heading",)},
)
#: a smoke test of the whole page (a few minutes)
QUICK = PageRun(
    EvaluationConfig.quick(truth=PAGE_TRUTHS, truth_record=TRUTH_RECORD),
    {"r_values": (0.6, 0.8), "q_values": (0.8,), "runs": 2, "steps": (10, 20), "truth": ("heading",)},
    series=EvaluationConfig.quick(runs=3, steps=(2, 4), experiments=("length",), particles=100),
    series_days=3.0,
    prediction_drifters=3,
    prediction_particles=50,
)


def render(page: str, inputs: PageInputs) -> str:
    """``page`` with every generated block filled from ``inputs`` (``ValueError`` naming an
    unknown block)."""
    unknown = [n for n in block_names(page) if n not in TABLES]
    if unknown:
        raise ValueError(f"unknown table block(s) {unknown} in the page; known: {sorted(TABLES)}")
    return fill(page, lambda name: TABLES[name](inputs))


def copy_figures(page: str, reports: dict[str, EvaluationReport], images: Path) -> list[Path]:
    """Copy every figure the page shows from its report's directory into ``images``."""
    images.mkdir(parents=True, exist_ok=True)
    out = []
    for name, report, figure in figures(page):
        src = {p.stem: p for p in reports[report].files.values()}.get(figure)
        if src is None:
            raise ValueError(f"the page shows img/evaluation/{name}.png, but the {report} report has no {figure}.png")
        out.append(Path(shutil.copyfile(src, images / f"{name}.png")))
    return out


def regenerate(
    template: Path,
    out: Path,
    work: Path,
    run: PageRun = FULL,
    *,
    progress: bool = True,
    say: Callable[[str], None] = lambda m: print(m, file=sys.stderr, flush=True),
) -> dict[str, Path]:
    """Build both models of the shipped sample into ``work/models``, run both evaluations
    (reports in ``work/reports``) and both calibration grids, and write the filled ``template``
    to ``out`` with its figures in ``out``'s ``img/evaluation``. Returns the paths written."""
    from driftloc.build import build_model
    from driftloc.roms import read_layer
    from driftloc.sample import SAMPLE_DEPTH_M, SAMPLE_DT_S, sample_path

    page = template.read_text()
    unknown = [n for n in block_names(page) if n not in TABLES]
    if unknown:  # fail before the long runs
        raise ValueError(f"unknown table block(s) {unknown} in {template}; known: {sorted(TABLES)}")
    layer = read_layer(sample_path(), depth=SAMPLE_DEPTH_M)
    reports: dict[str, EvaluationReport] = {}
    grids: dict[str, str] = {}
    chains = {}
    for name, integrator, corner in (("default", "rk4", "default RK4 chain"), ("euler", "euler", "Euler chain")):
        cfg = run.config if name == "default" else replace(run.config, methods=run.euler_methods)
        say(f"{name} model ({integrator}): build")
        model = build_model(
            sample_path(),
            out=work / "models" / name,
            depth=SAMPLE_DEPTH_M,
            dt=SAMPLE_DT_S,
            integrator=integrator,
            log=lambda m: say("    " + m),
        )
        chains[name] = model.chain
        say(f"{name} model: evaluation")
        reports[name] = run_evaluation(
            model, config=cfg, truth_layer=layer, report_dir=work / "reports" / name, progress=progress
        )
        say(f"{name} model: calibration grid")
        result = calibrate(
            layer, SAMPLE_DT_S, chain_options={"integrator": integrator}, progress=progress, **run.calibration
        )
        grids[name] = result.to_markdown(corner)
    series = series_reports(work, run, progress=progress, say=say)
    inputs = PageInputs(
        reports["default"],
        reports["euler"],
        grids["default"],
        grids["euler"],
        series,
        prediction_inputs(work, run, chains["default"], layer, say=say),
    )
    text = render(page, inputs)
    written = {str(p.name): p for p in copy_figures(page, reports, out.parent / "img" / "evaluation")}
    out.write_text(text)
    written["page"] = out
    return written


def series_reports(
    work: Path, run: PageRun, *, progress: bool, say: Callable[[str], None]
) -> dict[str, EvaluationReport]:
    """Write the tidal series (``work/tidal.nc``), build its models
    (:data:`~driftloc.evaluation.report.series.SERIES_MODELS`, into ``work/models/tidal-*``) and
    evaluate each (reports in ``work/reports/tidal-*``): ``rk4-forecast`` on all, ``later-day``
    on the frozen models of the first day. Returns the reports by model label."""
    from driftloc.build import build_model
    from driftloc.evaluation.report.series import LATER_MODELS, SERIES_MODELS
    from driftloc.roms import read_layer
    from driftloc.sample import SAMPLE_DT_S, tidal_series

    work.mkdir(parents=True, exist_ok=True)
    path = tidal_series(work / "tidal.nc", days=run.series_days)
    layer = read_layer(path, depth=0.0)
    out: dict[str, EvaluationReport] = {}
    for label, options in SERIES_MODELS.items():
        slug = "tidal-" + label.split()[0]
        say(f"series model {label}: build")
        model = build_model(
            path, out=work / "models" / slug, depth=0.0, dt=SAMPLE_DT_S, log=lambda m: say("    " + m), **options
        )  # type: ignore[arg-type]
        truths = ("rk4-forecast", "later-day") if label in LATER_MODELS else ("rk4-forecast",)
        say(f"series model {label}: evaluation ({', '.join(truths)})")
        out[label] = run_evaluation(
            model,
            config=replace(run.series, truth=truths),
            truth_layer=layer,
            report_dir=work / "reports" / slug,
            progress=progress,
        )
    return out


def prediction_inputs(work: Path, run: PageRun, chain: Chain, layer: Layer, *, say: Callable[[str], None]) -> dict[str, str]:
    """The prediction tables (:func:`driftloc.evaluation.prediction.page_tables`): on the sample's
    default model with the sample as truth layer, and on the tidal series' time-varying model
    (built by :func:`series_reports` into ``work/models/tidal-time-varying``)."""
    from driftloc.evaluation.prediction import page_tables
    from driftloc.model import load_model
    from driftloc.roms import read_layer

    say("prediction: the sample's model and the series' time-varying model")
    series = load_model(work / "models" / "tidal-time-varying").chain
    series_layer = read_layer(work / "tidal.nc", depth=0.0)
    cfg = replace(run.config, truth_record=TRUTH_RECORD)
    return page_tables(
        (chain, layer), (series, series_layer, run.series_days), cfg,
        drifters=run.prediction_drifters, particles=run.prediction_particles,
    )  # fmt: skip


def main(argv: Sequence[str] | None = None) -> int:
    """``python docs/evaluation_page.py``: see the module docs."""
    p = argparse.ArgumentParser(
        prog="python docs/evaluation_page.py",
        description="Regenerate docs/evaluation.md: its tables and figures from new evaluations of the sample.",
    )
    p.add_argument("--template", default="docs/evaluation.md", help="the page to fill (default docs/evaluation.md)")
    p.add_argument("--out", default=None, help="where to write the page (default: the template itself)")
    p.add_argument("--work", default="reports/page", help="models and reports go here (default reports/page)")
    p.add_argument("--quick", action="store_true", help="a small run (minutes); needs --out other than the template")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    args = p.parse_args(argv)
    template = Path(args.template)
    out = Path(args.out) if args.out else template
    if args.quick and out.resolve() == template.resolve():
        p.error("--quick would overwrite the published page with smoke-test numbers: give --out")
    try:
        written = regenerate(
            template, out, Path(args.work), QUICK if args.quick else FULL, progress=not args.no_progress
        )
    except (OSError, ValueError) as exc:
        print(f"evaluation page: error: {exc}", file=sys.stderr)
        return 2
    print(f"{written['page']} ({len(written) - 1} figures)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""driftloc calibrate: maximum likelihood of r and q over logs with surfacing fixes, and the new
model version it writes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from driftloc.calibration import calibrate_logs, log_likelihood, split_logs
from driftloc.cellmap import build_chain
from driftloc.cli import build_parser, main
from driftloc.compass import move_direction
from driftloc.fields import two_sinks
from driftloc.hmm import Emission
from driftloc.model import load_model, make_model, save_model
from driftloc.simulate import chain_track, noisy_readings

DT = 6000.0


def _logs(chain, q, n, steps, seed):
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        tr = chain_track(chain, int(rng.integers(chain.n)), steps, rng)
        moves = move_direction(chain.grid, tr.cells[:-1], tr.cells[1:])
        out.append(tr.compass_log(noisy_readings(moves, Emission(q=q), rng), f"fleet-{k}", end=True))
    return out


@pytest.fixture(scope="module")
def fleet():
    layer = two_sinks(15, 21, speed=0.1)
    true_chain = build_chain(layer, DT, r=0.4, littoral=0)
    return layer, true_chain, _logs(true_chain, 0.6, 16, 12, seed=3)


def test_the_fit_recovers_the_parameters_the_logs_were_made_with(fleet):
    layer, true_chain, logs = fleet
    base = build_chain(layer, DT, r=0.95, littoral=0)
    fit, chain = calibrate_logs(
        layer,
        DT,
        logs,
        base_chain=base,
        base_q=0.9,
        r_values=(0.4, 0.95),
        q_values=(0.6, 0.9),
        holdout=0.25,
        chain_options={"littoral": 0},
    )
    assert (fit.best_r, fit.best_q) == (0.4, 0.6)
    assert chain.r == 0.4
    assert len(fit.held_back) == 4 and len(fit.fitted) == 12
    assert not set(fit.held_back) & set(fit.fitted)
    # the grid is the summed forward likelihood of the fitted logs, checked at one point by hand
    fitted = [lg for lg in logs if lg.log_id in fit.fitted]
    assert fit.log_likelihood[1, 1] == pytest.approx(sum(log_likelihood(base, lg, 0.9) for lg in fitted), rel=1e-9)
    # on held-back logs the true parameters explain the data better than the base ones
    assert fit.held_loglik_after > fit.held_loglik_before


def test_split_is_seeded_and_keeps_a_log_to_fit(fleet):
    logs = fleet[2]
    a, b = split_logs(logs, 0.25, seed=1)
    assert [lg.log_id for lg in a] == [lg.log_id for lg in split_logs(logs, 0.25, seed=1)[0]]
    assert len(b) == 4
    assert len(split_logs(logs[:1], 0.9)[0]) == 1
    with pytest.raises(ValueError, match="holdout"):
        split_logs(logs, 1.0)


def test_logs_without_end_fix_are_refused(fleet):
    layer, true_chain, logs = fleet
    bad = [logs[0].model_copy(update={"end": None})]
    with pytest.raises(ValueError, match=r"fleet-0 \(no surfacing fix\)"):
        calibrate_logs(layer, DT, bad, base_chain=true_chain, r_values=(0.4,), q_values=(0.6,))


@pytest.mark.parametrize(
    ("update", "why"),
    [({"north": "magnetic"}, "magnetic north"), ({"interval_s": 2 * DT}, "interval is not the model's step")],
)
def test_logs_the_sector_likelihood_cannot_read_are_refused_by_name(fleet, update, why):
    """The fit's likelihood is the sector emission at the model's step, true north: a magnetic or
    multi-step log would be read wrongly without a word, so it is refused, named with its reason."""
    layer, true_chain, logs = fleet
    bad = [*logs[:3], logs[3].model_copy(update=update)]
    with pytest.raises(ValueError, match=rf"1 of 4 logs cannot calibrate: fleet-3 \({why}\)"):
        calibrate_logs(layer, DT, bad, base_chain=true_chain, r_values=(0.4,), q_values=(0.6,))


def test_cli_writes_a_new_model_version_with_the_fit(fleet, tmp_path, monkeypatch, capsys):
    layer, true_chain, logs = fleet
    base = save_model(make_model(build_chain(layer, DT, r=0.95, littoral=0), name="tiny"), tmp_path / "m1")
    for lg in logs:
        (tmp_path / f"{lg.log_id}.json").write_text(lg.model_dump_json())
    # the CLI reads the ROMS source of the model: stand in the analytic layer for it. The CLI's
    # modules are imported first: driftloc.build binds read_layer when imported, and would keep
    # the stand-in for every later test
    build_parser()
    monkeypatch.setattr("driftloc.readers.read_layer", lambda *a, **k: layer)  # what calibrate_model reads with
    rc = main(
        [
            "calibrate",
            "--model",
            str(base.path),
            "--roms",
            "unused.nc",
            "--logs",
            str(tmp_path / "fleet-*.json"),
            "--out",
            str(tmp_path / "m2"),
            "--r",
            "0.4,0.95",
            "--q",
            "0.6,0.9",
        ]
    )
    assert rc == 0
    new = load_model(tmp_path / "m2")
    assert (new.meta.r, new.meta.compass_q) == (0.4, 0.6)
    assert new.meta.calibration["from_model"]["checksum"] == base.checksum
    assert new.meta.model_id != base.meta.model_id
    assert "held back 4 logs" in capsys.readouterr().out
    # localize uses the calibrated q when --q is not given
    doc = json.loads(json.dumps(new.meta.calibration))
    assert doc["q"] == 0.6

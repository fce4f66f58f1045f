"""Members in the model artifact: saved beside the model's chain, loaded back exactly; a model
without members loads as before; ``driftloc build --members --perturb`` writes them."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from driftloc.cellmap import build_chain
from driftloc.errors import ModelError
from driftloc.fields import two_sinks
from driftloc.members import Perturbation, perturbed_members_of_chain
from driftloc.model import load_model, make_model, save_model
from driftloc.simulate import simulate_chain


@pytest.fixture(scope="module")
def tiny_chain():
    return build_chain(two_sinks(15, 21, speed=0.1), dt=6000.0, littoral=0)


def test_members_round_trip(tiny_chain, tmp_path: Path) -> None:
    members = perturbed_members_of_chain(tiny_chain, 3, Perturbation(0.05, 4.0), seed=3)
    saved = save_model(make_model(tiny_chain, name="tiny", members=members), tmp_path / "m")
    loaded = load_model(saved.path)
    assert loaded.members is not None and loaded.members.k == 3
    assert loaded.members.chains[0] is loaded.chain
    assert loaded.members.labels == members.labels
    assert loaded.members.perturbation == Perturbation(0.05, 4.0)
    for a, b in zip(members.chains, loaded.members.chains, strict=True):
        assert abs(a.P[0] - b.P[0]).max() == 0.0
        assert np.array_equal(a.u, b.u) and np.array_equal(a.v, b.v)
        assert len(a.exit) == len(b.exit)
    doc = json.loads((saved.path / "model.json").read_text())
    assert doc["members"]["k"] == 3 and "member_02_P_000.npz" in doc["files"]
    assert loaded.summary()["members"]["source"] == "perturbed"
    # a member's file is checked like every other
    (saved.path / "member_01_P_000.npz").write_bytes(b"changed")
    with pytest.raises(ModelError, match="member_01_P_000.npz"):
        load_model(saved.path)


def test_a_model_without_members_loads_as_before(tiny_chain, tmp_path: Path) -> None:
    saved = save_model(make_model(tiny_chain, name="tiny"), tmp_path / "m")
    assert load_model(saved.path).members is None
    assert "members" not in json.loads((saved.path / "model.json").read_text())


@pytest.mark.slow
def test_build_command_writes_members(wcofs_path: Path, tmp_path: Path) -> None:
    out = tmp_path / "m"
    done = subprocess.run(
        [sys.executable, "-m", "driftloc.cli", "build", "--roms", str(wcofs_path), "--members", "3", "--perturb",
         "0.1,35", "--out", str(out), "--json"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["members"]["k"] == 3
    model = load_model(out)
    assert model.members is not None and model.members.k == 3
    du = model.members.chains[2].u[0] - model.chain.u[0]
    dv = model.members.chains[2].v[0] - model.chain.v[0]
    assert np.sqrt(np.mean(du**2 + dv**2)) == pytest.approx(0.1, rel=0.05)  # over the cells, not the littoral band
    inner = np.flatnonzero(model.groups.exit_time > 1e6)  # the recirculating interior: stays for the log
    drifter = simulate_chain(model.members.chains[1], int(inner[inner.size // 2]), 6, np.random.default_rng(0))
    log_path = tmp_path / "log.json"
    log_path.write_text(drifter.to_log("members-log", end=True).model_dump_json())
    for extra in ([],):  # the default: a member switching with p = 0.05 per step
        run = subprocess.run(
            [sys.executable, "-m", "driftloc.cli", "localize", "--model", str(out), "--log", str(log_path), *extra],
            capture_output=True, text=True, check=False,
        )  # fmt: skip
        assert run.returncode == 0, run.stderr
        props = json.loads(run.stdout)["properties"]
        assert len(props["members"]["weights"]) == 3 and props["members"]["switch"] == 0.05
    bad = subprocess.run(
        [sys.executable, "-m", "driftloc.cli", "build", "--roms", str(wcofs_path), "--members", "3", "--out",
         str(tmp_path / "x")],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert bad.returncode != 0 and "--perturb" in bad.stderr

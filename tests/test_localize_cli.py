"""``driftloc localize`` of several logs in one process, and what one ``localize`` imports."""

from __future__ import annotations

import json
import subprocess
import sys
from datetime import UTC, datetime
from pathlib import Path

import pytest

from driftloc.cli import main
from tests.support.simlogs import simulated_log

ROOT = Path(__file__).resolve().parent.parent
#: what ``driftloc localize`` must not import: the ROMS readers' xarray and pandas, the plots'
#: matplotlib, the service's Dask (``driftloc.evaluation`` pulls in the last two)
HEAVY = ("xarray", "pandas", "matplotlib", "dask", "distributed", "driftloc.evaluation")


@pytest.fixture(scope="module")
def logs(wcofs_model, tmp_path_factory) -> Path:
    """A directory of three 10-step logs simulated on the sample model (and one non-log file)."""
    where = tmp_path_factory.mktemp("logs")
    for seed in range(3):
        log = simulated_log(wcofs_model, seed, 10, datetime(2024, 10, 17, 2, tzinfo=UTC))
        (where / f"drifter-{seed}.json").write_text(log.model_dump_json())
    (where / "notes.txt").write_text("not a log")
    return where


def test_several_logs_give_the_tracks_one_log_at_a_time_gives(wcofs_model, logs, tmp_path, capsys):
    model = str(wcofs_model.path)
    one = tmp_path / "one.geojson"
    assert main(["localize", "--model", model, "--log", str(logs / "drifter-1.json"), "--out", str(one)]) == 0
    # a directory and a file, in one process: one <log name>.geojson each in the --out directory
    out = tmp_path / "tracks"
    extra = tmp_path / "extra.json"
    extra.write_text((logs / "drifter-0.json").read_text().replace('"log-0"', '"log-extra"'))
    capsys.readouterr()
    assert main(["localize", "--model", model, "--log", str(logs), str(extra), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == [
        "drifter-0.geojson", "drifter-1.geojson", "drifter-2.geojson", "extra.geojson",
    ]  # fmt: skip
    assert json.loads((out / "drifter-1.geojson").read_text()) == json.loads(one.read_text())
    assert [json.loads((out / f"drifter-{s}.geojson").read_text())["properties"]["log_id"] for s in range(3)] == [
        "log-0", "log-1", "log-2",
    ]  # fmt: skip
    assert "log log-2: 10 readings -> end at" in err and "4 of 4 logs localized" in err
    # --log given once per log, NetCDF tracks; an existing directory as --out takes one log too
    nc = tmp_path / "nc"
    args = ["localize", "--model", model, "--log", str(logs / "drifter-0.json"), "--log", str(extra)]
    assert main([*args, "--out", str(nc), "--format", "netcdf"]) == 0
    assert sorted(p.name for p in nc.iterdir()) == ["drifter-0.nc", "extra.nc"]
    assert main(["localize", "--model", model, "--log", str(logs / "drifter-2.json"), "--out", str(out)]) == 0
    assert json.loads((out / "drifter-2.geojson").read_text())["properties"]["log_id"] == "log-2"


def test_a_bad_log_among_several_is_reported_and_the_others_are_written(wcofs_model, logs, tmp_path, capsys):
    model = str(wcofs_model.path)
    bad = tmp_path / "bad.json"
    bad.write_text('{"log_id": "x"}')
    out = tmp_path / "tracks"
    capsys.readouterr()
    assert main(["localize", "--model", model, "--log", str(logs / "drifter-0.json"), str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["drifter-0.geojson"]
    assert f"driftloc localize: error: {bad}" in err and "1 of 2 logs localized" in err
    # refused before any work: no --out, --out a file, two logs writing one track, an empty directory
    twice = tmp_path / "again"
    twice.mkdir()
    (twice / "drifter-0.json").write_text((logs / "drifter-0.json").read_text())
    (tmp_path / "empty").mkdir()
    for given, out_arg, message in (
        ([str(logs)], [], "several logs need --out DIR"),
        ([str(logs)], ["--out", str(bad)], "is a file"),
        ([str(logs), str(twice)], ["--out", str(tmp_path / "t2")], "would both be written to drifter-0.geojson"),
        ([str(tmp_path / "empty")], ["--out", str(tmp_path / "t3")], "a directory without compass logs"),
    ):
        assert main(["localize", "--model", model, "--log", *given, *out_arg]) == 2
        assert message in capsys.readouterr().err, message
    assert not (tmp_path / "t2").exists() and not (tmp_path / "t3").exists()


def test_localize_imports_neither_xarray_nor_the_plots(wcofs_model, logs, tmp_path):
    """A fresh ``driftloc localize`` process imports what the HMM needs only: the ROMS readers'
    xarray/pandas, matplotlib and the evaluation stay out (they cost a second or more per
    process, paid per log by a user who localizes logs one command at a time)."""
    code = (
        "import sys\n"
        "from driftloc.cli import main\n"
        f"code = main(['localize', '--model', {str(wcofs_model.path)!r}, '--log', {str(logs / 'drifter-0.json')!r},"
        f" '--out', {str(tmp_path / 't.geojson')!r}])\n"
        f"print([m for m in {HEAVY!r} if m in sys.modules])\n"
        "raise SystemExit(code)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "[]", done.stdout
    assert (tmp_path / "t.geojson").is_file()

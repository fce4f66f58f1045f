"""``driftloc predict`` on the sample's model: from a fix and from a localized track, JSON on
stdout, GeoJSON and PNG files, clear errors with exit 2."""

from __future__ import annotations

import json
from datetime import datetime

import numpy as np
import pytest

from driftloc.cli import main
from tests.support.simlogs import simulated_log


def _fix(model) -> str:
    grid = model.chain.grid
    i = grid.n // 2
    return f"{grid.lat[i]:.5f},{grid.lon[i]:.5f},2024-10-17T01:00:00Z"


def test_predict_from_a_fix_writes_json_geojson_and_png(tmp_path, capsys, wcofs_model):
    geo, png = tmp_path / "p.geojson", tmp_path / "p.png"
    args = ["predict", "--model", str(wcofs_model.path), "--from", _fix(wcofs_model), "--accuracy-m", "1500"]
    args += ["--at", "2024-10-17T13:00:00Z", "--at", "2024-10-19T01:00:00Z", "--geojson", str(geo), "--plot", str(png)]
    assert main(args + ["--json", "--cells", "--probabilities"]) == 0
    captured = capsys.readouterr()
    doc = json.loads(captured.out)
    for p in doc["predictions"]:
        p_map = p["probability"]
        assert sum(p_map["p"]) + p["outside_probability"] == pytest.approx(1.0)
        assert p["most_likely"]["cell"] in p_map["cells"]
    assert [p["time"] for p in doc["predictions"]] == ["2024-10-17T13:00:00Z", "2024-10-19T01:00:00Z"]
    first, last = doc["predictions"]
    assert first["regions"][1]["level"] == 0.9 and first["regions"][1]["cells"]
    assert last["regions"][1]["area_km2"] > first["regions"][1]["area_km2"]
    assert doc["model"]["checksum"] == wcofs_model.checksum
    assert "past the model's end" in captured.err  # 2 days on a 1-day model: held and said
    features = json.loads(geo.read_text())["features"]
    regions = [f for f in features if f["properties"]["kind"] == "region"]
    assert {f["properties"]["level"] for f in regions} == {0.5, 0.9}
    assert all(f["geometry"]["type"] == "MultiPolygon" and f["geometry"]["coordinates"] for f in regions)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_predict_from_a_localized_track(tmp_path, capsys, wcofs_model):
    log = simulated_log(wcofs_model, 3, 2, datetime(2024, 10, 17, 1))
    (tmp_path / "log.json").write_text(log.model_dump_json())
    track = tmp_path / "track.geojson"
    assert (
        main(["localize", "--model", str(wcofs_model.path), "--log", str(tmp_path / "log.json"), "--out", str(track)])
        == 0
    )
    capsys.readouterr()
    assert (
        main(["predict", "--model", str(wcofs_model.path), "--track", str(track), "--at", "2024-10-18T13:00:00Z"]) == 0
    )
    doc = json.loads(capsys.readouterr().out)
    last = json.loads(track.read_text())["properties"]
    assert doc["start"]["time"] == last["datetimes"][-1]
    assert doc["start"]["kind"] == f"track {log.log_id}"
    assert doc["predictions"][0]["time"] == "2024-10-18T13:00:00Z"


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--from", "45.0,-124.3", "--at", "2024-10-18T00:00:00Z"], "LAT,LON,TIME"),
        (["--from", "FIX", "--at", "2024-10-16T00:00:00Z"], "before the start"),
        (["--from", "FIX", "--at", "2024-10-19T00:00:00Z", "--validity", "refuse"], "validity policy 'refuse'"),
        (["--from", "FIX", "--at", "soon"], "not an ISO 8601 time"),
        (["--from", "0.0,0.0,2024-10-17T01:00:00Z", "--at", "2024-10-18T00:00:00Z"], "on land or outside"),
    ],
)
def test_predict_errors_name_the_problem(capsys, wcofs_model, extra, message):
    extra = [_fix(wcofs_model) if a == "FIX" else a for a in extra]
    assert main(["predict", "--model", str(wcofs_model.path), *extra]) == 2
    assert message in capsys.readouterr().err


def test_track_start_keeps_the_outside_mass(wcofs_model):
    from driftloc.predict import predict, track_start

    n = wcofs_model.chain.n
    feature = {
        "geometry": {"coordinates": [[-124.0, 45.0]]},
        "properties": {"datetimes": ["2024-10-17T01:00:00Z"], "cells": [-1], "outside_probability": 1.0},
    }
    start = track_start(feature, n)
    assert start.outside == 1.0 and not np.any(start.probability)
    fc = predict(wcofs_model.chain, start, ["2024-10-18T01:00:00Z"])
    only = fc.predictions[0]
    assert only.most_likely_cell == -1 and only.most_likely_lon is None and only.outside == 1.0
    assert only.region(0.9).cells.tolist() == [-1]

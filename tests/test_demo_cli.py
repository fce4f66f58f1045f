"""The README's first command (``driftloc demo``) and the core CLI commands, end to end."""

from __future__ import annotations

import json

import pytest

from driftloc.cli import main


def test_demo_runs_end_to_end(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--steps", "12", "--drifters", "3"]) == 0
    captured = capsys.readouterr()
    out = captured.out
    assert "dead_reckoning" in out and "hmm" in out
    assert "metastable region at the last point: " in out
    # issue 16's last bullet and issue 14's open edges: the example track's region, out of the
    # model's k, with its posterior probability, and whether its path left the domain
    region = out.split("metastable region at the last point: ")[1].splitlines()[0]
    assert (region.startswith("M") and " of 3 (P " in region) or region.startswith(("transition zone", "none"))
    assert "leaves the domain within 7 days with probability" in region or region.startswith("none")
    assert "open edges: the most likely path " in out and "P(outside at the end)" in out
    assert "( cells)" not in captured.err and "0 attractors, transient groups B(out)" in captured.err
    medians = out.split("medians over 3 drifters:")[1]
    for m in ("hmm", "hmm_end_fix", "dead_reckoning", "dead_reckoning_end_fix", "particle_filter"):
        assert f"\n{m} " in medians, m
    # dead reckoning corrected to the surfacing fix ends on it, so its median final error is 0
    assert [ln.split()[1] for ln in medians.splitlines() if ln.startswith("dead_reckoning_end_fix")] == ["0.00"]
    for name in ("regions.png", "track.png", "track.geojson", "truth.geojson", "log.json", "model/model.json"):
        assert (tmp_path / name).is_file(), name
    log = json.loads((tmp_path / "log.json").read_text())
    assert log["start_time"].startswith("2024-10-17T01:00")  # inside the sample model's valid window
    feature = json.loads((tmp_path / "track.geojson").read_text())
    assert feature["geometry"]["type"] == "LineString"
    assert len(feature["geometry"]["coordinates"]) == 13 == len(feature["properties"]["datetimes"])
    with_fix = json.loads((tmp_path / "track_endfix.geojson").read_text())
    assert with_fix["geometry"]["coordinates"][-1] == [log["end"]["lon"], log["end"]["lat"]]


def test_build_analyze_localize_cli(tmp_path, capsys, wcofs_path):
    model_dir = tmp_path / "m"
    assert main(["build", "--roms", str(wcofs_path), "--out", str(model_dir), "--json"]) == 0
    capsys.readouterr()
    assert main(["analyze", str(model_dir), "--json", "--plot", str(tmp_path / "map.png")]) == 0
    summary = json.loads(capsys.readouterr().out)
    # open edges: the 12 h flow of the sample's box drains out of it, no class is closed
    assert summary["leaving"]["cells_that_can_leave"] == summary["n_cells"] > 1000
    assert summary["meta"]["integrator"] == "rk4" and summary["meta"]["edges"] == "open"
    assert all("cells" in a for a in summary["attractors"])
    assert all({"domiciles", "cells"} <= set(t) for t in summary["transient_groups"])
    assert len(summary["metastable"]) >= 2 and {"id", "retention", "exit_probability"} <= set(summary["metastable"][0])
    assert (tmp_path / "map.png").stat().st_size > 10_000
    log = {
        "log_id": "cli-1", "depth_m": 0, "start_time": "2024-10-17T02:00:00Z", "interval_s": 43200,
        "start": {"lat": 45.0, "lon": -124.6}, "compass": "N N NE idle E",
    }
    (tmp_path / "log.json").write_text(json.dumps(log))
    out = tmp_path / "track.geojson"
    assert main(["localize", "--model", str(model_dir), "--log", str(tmp_path / "log.json"), "--out", str(out)]) == 0
    feature = json.loads(out.read_text())
    assert len(feature["properties"]["cells"]) == 6
    # the CLI's track carries its 90 % credible regions, one list of cell ids per point
    regions = feature["properties"]["credible_region_cells"]
    assert [len(r) for r in regions] == feature["properties"]["credible_cells"]
    assert feature["properties"]["final_region"].startswith("B")
    # a heading log in magnetic north with a surfacing fix: the track ends at the fix
    heading = {
        "log_id": "cli-h", "depth_m": 0, "start_time": "2024-10-17T02:00:00Z", "end_time": "2024-10-18T20:00:00Z",
        "interval_s": 43200, "start": {"lat": 45.0, "lon": -124.6}, "end": {"lat": 44.98, "lon": -124.62, "accuracy_m": 10},
        "headings": [{"time": "2024-10-17T03:00:00Z", "deg": 190}, {"time": "2024-10-17T04:00:00Z", "deg": 200},
                     {"time": "2024-10-18T09:00:00Z", "deg": 185.5}],
    }  # fmt: skip
    (tmp_path / "heading.json").write_text(json.dumps(heading))
    assert main(["localize", "--model", str(model_dir), "--log", str(tmp_path / "heading.json"), "--out", str(out)]) == 0
    feature = json.loads(out.read_text())
    assert len(feature["properties"]["cells"]) == 5  # 42 h at 12 h: 4 steps, the last one 6 h
    assert feature["geometry"]["coordinates"][-1] == [-124.62, 44.98]
    # the end position printed as the dashboard writes it
    assert "end at 44.9800° N, 124.6200° W (cell" in capsys.readouterr().err
    assert feature["properties"]["datetimes"][-1] == "2024-10-18T20:00:00Z"
    assert feature["properties"]["wmm_model"] == "WMM-2020" and 14 < feature["properties"]["declination_deg"] < 16
    # strict mode: a fix no path reaches in 42 h is an error (exit 2), a warning otherwise
    far = heading | {"end": {"lat": 45.9, "lon": -125.4}}
    (tmp_path / "far.json").write_text(json.dumps(far))
    capsys.readouterr()
    assert main(["localize", "--model", str(model_dir), "--log", str(tmp_path / "far.json"), "--out", str(out)]) == 0
    assert "warning: end fix" in capsys.readouterr().err
    assert json.loads(out.read_text())["properties"]["warnings"]
    args = ["localize", "--model", str(model_dir), "--log", str(tmp_path / "far.json"), "--strict"]
    assert main(args) == 2
    assert "unreachable" in capsys.readouterr().err


def test_positions_are_written_with_their_hemisphere():
    from driftloc.geo import format_latitude, format_longitude, format_position

    assert format_position(45.0, -124.6) == "45.0000° N, 124.6000° W"
    assert (format_latitude(-33.91), format_longitude(18.42)) == ("33.9100° S", "18.4200° E")
    assert format_longitude(-0.00001) == "0.0000° E"  # rounds to zero: no western zero
    assert format_longitude(float("nan")) == "—"


def test_cli_errors_are_one_line_and_exit_2(tmp_path, capsys):
    assert main(["build", "--roms", str(tmp_path / "none.nc"), "--out", str(tmp_path / "m")]) == 2
    err = capsys.readouterr().err
    assert "does not exist" in err and "Traceback" not in err
    (tmp_path / "bad").mkdir()
    assert main(["analyze", str(tmp_path / "bad")]) == 2
    assert "not a driftloc model" in capsys.readouterr().err


def test_track_map_zooms_on_the_tracks(tmp_path, wcofs_path):
    import matplotlib.pyplot as plt

    from driftloc.build import build_model
    from driftloc.plot import plot_regions

    model = build_model(wcofs_path, out=tmp_path / "m")
    g = model.chain.grid
    lon, lat = g.lon[:3].astype(float), g.lat[:3].astype(float)
    seen = {}
    real = plt.close

    def keep_limits(fig=None):  # read the axes before the figure is closed
        if fig is not None and hasattr(fig, "axes"):
            seen["x"], seen["y"] = fig.axes[0].get_xlim(), fig.axes[0].get_ylim()
        real(fig)

    plt.close = keep_limits
    try:
        plot_regions(g, model.groups, tmp_path / "z.png", tracks=[("t", lon, lat)], zoom_pad_km=11.132)
    finally:
        plt.close = real
    assert seen["y"][0] == pytest.approx(lat.min() - 0.1) and seen["y"][1] == pytest.approx(lat.max() + 0.1)
    assert seen["x"][1] - seen["x"][0] < 0.5 * (g.lon.max() - g.lon.min())

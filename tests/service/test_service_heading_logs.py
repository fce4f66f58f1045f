"""Heading logs (degrees, magnetic north) over HTTP (zenoh: test_service_zenoh.py), the surfacing fix as the track's
end, and the warnings of a fix no path reaches: stored and shown with 201, or 422 when the
deployment sets strict mode (DRIFTLOC_STRICT_FIXES)."""

from __future__ import annotations

from datetime import timedelta
from typing import Any

import numpy as np
import pytest

from driftloc.hmm import localize
from driftloc.log import CompassLog
from service.api.app import create_app

pytestmark = pytest.mark.anyio


#: the validity warning of a log that runs past the time its model covers (docs/model.md)
HELD = "past the model's end"


def heading_log(sample_model: Any, make_log: Any, seed: int, end: dict[str, float] | None) -> CompassLog:
    """A simulated drifter's readings as headings in magnetic north (degrees, one per step at its
    middle), with the surfacing fix ``end``."""
    sectors = make_log(seed, steps=12)
    dt = sample_model.chain.dt
    t0 = sectors.start_time
    data = sectors.model_dump(mode="json", exclude={"compass"})
    data.update(
        log_id=f"heading-{seed}", end_time=(t0 + timedelta(seconds=12 * dt)).isoformat(), north="magnetic",
        headings=[{"time": (t0 + timedelta(seconds=(t + 0.5) * dt)).isoformat(), "deg": (45.0 * o - 15.0) % 360}
                  for t, o in enumerate(sectors.observations.tolist()) if o < 8],
        end=end,
    )  # fmt: skip
    return CompassLog.model_validate(data)


def _far_fix(sample_model: Any, log: CompassLog) -> dict[str, float]:
    g = sample_model.chain.grid
    x, y = g.projection.forward(log.start.lon, log.start.lat)
    far = int(np.argmax(np.hypot(g.x - float(x), g.y - float(y))))
    return {"lat": float(g.lat[far]), "lon": float(g.lon[far])}


async def test_a_heading_log_over_http_ends_at_its_fix(client, drifter_id, make_log, sample_model):
    free = heading_log(sample_model, make_log, 41, None)
    expected_free = localize(sample_model.chain, free, groups=sample_model.groups)
    g = sample_model.chain.grid
    last = int(expected_free.cells[-1])
    fix = {"lat": float(g.lat[last]) + 0.003, "lon": float(g.lon[last]) + 0.002, "accuracy_m": 10.0}
    log = heading_log(sample_model, make_log, 41, fix)
    r = await client.post(f"/drifters/{drifter_id}/logs", json=log.model_dump(mode="json"))
    assert r.status_code == 201, r.text
    summary = r.json()
    expected = localize(sample_model.chain, log, groups=sample_model.groups)
    # 12 half-day steps on the sample's frozen field, which stands for one day: the validity
    # warning (the last matrix held), and no warning about the fixes
    assert [w for w in summary["warnings"] if HELD not in w] == [] and summary["wmm_model"] == "WMM-2020"
    assert any(HELD in w for w in summary["warnings"])
    assert expected.declination is not None and expected.declination.deg > 10
    assert summary["declination_deg"] == pytest.approx(expected.declination.deg)
    assert (summary["last"]["lon"], summary["last"]["lat"]) == (fix["lon"], fix["lat"])
    track = (await client.get(summary["track_url"])).json()
    assert track["geometry"]["coordinates"][-1] == [fix["lon"], fix["lat"]]
    assert track["properties"]["cells"] == expected.cells.tolist()
    assert track["properties"]["warnings"] == [f"{log.log_id}: {w}" for w in summary["warnings"]]
    stored = (await client.get(summary["url"])).json()
    assert CompassLog.model_validate_json(stored["raw"]) == log  # the heading log is stored verbatim


async def test_an_unreachable_fix_warns_and_strict_deployments_refuse_it(
    client, drifter_id, make_log, sample_model, settings, asgi_client, api_keys
):
    log = heading_log(sample_model, make_log, 42, _far_fix(sample_model, heading_log(sample_model, make_log, 42, None)))
    r = await client.post(f"/drifters/{drifter_id}/logs", json=log.model_dump(mode="json"))
    assert r.status_code == 201, r.text
    summary = r.json()
    fix_warnings = [w for w in summary["warnings"] if HELD not in w]  # besides the validity warning
    assert len(fix_warnings) == 1 and "unreachable" in fix_warnings[0]
    track = (await client.get(summary["track_url"])).json()
    assert track["properties"]["warnings"] == [f"{log.log_id}: {w}" for w in summary["warnings"]]
    drifter_track = (await client.get(f"/drifters/{drifter_id}/track")).json()
    assert drifter_track["properties"]["warnings"] == track["properties"]["warnings"]
    assert (await client.get(f"/drifters/{drifter_id}/logs")).json()["items"][0]["warnings"] == summary["warnings"]

    strict = create_app(settings.model_copy(update={"strict_fixes": True}))
    try:
        async with asgi_client(strict, api_keys["admin"]) as strict_client:
            r = await strict_client.post(f"/drifters/{drifter_id}-strict/logs", json=log.model_dump(mode="json"))
        assert r.status_code == 422, r.text
        assert r.json()["type"] == "urn:driftloc:problem:log-rejected" and "unreachable" in r.json()["detail"]
    finally:
        strict.state.services.engine.dispose()

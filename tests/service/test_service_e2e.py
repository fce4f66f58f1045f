"""End to end through the ASGI app: post simulated logs for the shipped sample, read tracks
back and compare them with driftloc's own localize on the same log."""

from __future__ import annotations

import csv
import io
import json
from datetime import datetime, timedelta

import numpy as np
import pytest

from driftloc.hmm import localize

pytestmark = pytest.mark.anyio


def iso(t: np.datetime64) -> str:
    return str(np.datetime_as_string(t.astype("datetime64[s]"), unit="s")) + "Z"


async def test_posted_log_gives_the_track_localize_gives(client, drifter_id, make_log,
                                                         sample_model, auth):
    """The drifter posts with its own key, an operator reads with hers."""
    log = make_log(1)
    r = await client.post(f"/drifters/{drifter_id}/logs", json=log.model_dump(mode="json"),
                          headers=auth("drifter", drifter_id))
    assert r.status_code == 201, r.text
    summary = r.json()
    assert r.headers["location"] == summary["url"] == f"/drifters/{drifter_id}/logs/{log.log_id}"
    assert summary["status"] == "done"
    assert summary["n_steps"] == 100

    expected = localize(sample_model.chain, log, groups=sample_model.groups)
    assert summary["model_id"] == sample_model.meta.model_id
    assert summary["log_probability"] == pytest.approx(expected.log_probability)
    assert expected.regions is not None
    assert summary["region"]["label"] == expected.regions.final
    assert list(summary["region"]["absorption"]) == list(expected.regions.attractors)
    assert list(summary["region"]["absorption"].values()) == pytest.approx(
        np.asarray(expected.regions.absorption).ravel().tolist())
    assert summary["last"]["cell"] == int(expected.cells[-1])
    assert summary["last"]["time"] == iso(expected.times[-1])

    operator = auth("operator")
    r = await client.get(summary["track_url"], headers=operator)
    assert r.status_code == 200
    assert r.headers["content-type"].startswith("application/geo+json")
    feature = r.json()
    assert feature["type"] == "Feature" and feature["geometry"]["type"] == "LineString"
    props = feature["properties"]
    assert props["cells"] == expected.cells.tolist()
    np.testing.assert_allclose(feature["geometry"]["coordinates"],
                               np.column_stack([expected.lon, expected.lat]))
    assert props["datetimes"] == [iso(t) for t in expected.times]
    assert props["posterior"] == pytest.approx(expected.posterior.tolist())
    assert props["credible_area_km2"] == pytest.approx(expected.credible.area_km2.tolist())

    # with one log, the drifter's stitched track is that log's track
    r = await client.get(f"/drifters/{drifter_id}/track", headers=operator)
    assert r.json() == feature

    r = await client.get(f"/drifters/{drifter_id}", headers=operator)
    assert r.status_code == 200
    d = r.json()
    assert d["last_time"] == iso(expected.times[-1])
    assert (d["last_lat"], d["last_lon"]) == pytest.approx((expected.lat[-1], expected.lon[-1]))
    assert d["last_region"] == expected.regions.final
    assert d["last_log_id"] == log.log_id


async def test_stitched_track_spans_logs_in_time_order_and_filters(client, drifter_id, make_log):
    # one after the other (overlapping logs: tests/service/test_service_overlap.py), both starting
    # inside the sample model's valid day
    first = make_log(2, steps=1)
    second = make_log(3, steps=20, start_time=first.start_time + timedelta(hours=14))
    for log in (second, first):  # arrival order does not matter
        r = await client.post(f"/drifters/{drifter_id}/logs", json=log.model_dump(mode="json"))
        assert r.status_code == 201, r.text
    r = await client.get(f"/drifters/{drifter_id}/track")
    props = r.json()["properties"]
    assert len(props["datetimes"]) == 23
    assert props["datetimes"] == sorted(props["datetimes"])
    assert props["log_ids"] == [first.log_id] * 2 + [second.log_id] * 21

    since = first.start_time
    until = first.start_time + timedelta(days=2)
    r = await client.get(f"/drifters/{drifter_id}/track",
                         params={"since": since.isoformat(), "until": until.isoformat()})
    times = r.json()["properties"]["datetimes"]
    inside = [t for t in props["datetimes"]
              if since <= datetime.fromisoformat(t.replace("Z", "+00:00")) <= until]
    assert times == inside and len(inside) == 5  # 2 of the first log, 3 of the second

    r = await client.get(f"/drifters/{drifter_id}/track", params={"format": "csv"})
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    assert r.headers["vary"] == "Accept"
    rows = list(csv.DictReader(io.StringIO(r.text)))
    assert len(rows) == 23
    assert [row["time"] for row in rows] == props["datetimes"]
    assert {row["log_id"] for row in rows} == {first.log_id, second.log_id}

    r = await client.get(f"/drifters/{drifter_id}/track", headers={"Accept": "text/csv"})
    assert r.headers["content-type"].startswith("text/csv")


async def test_stored_log_keeps_the_upload_verbatim(client, drifter_id, make_log):
    log = make_log(4, steps=5)
    doc = log.model_dump(mode="json")
    doc["compass"] = "  ".join(doc["compass"]).lower()  # the whitespace-string form
    raw = json.dumps(doc, indent=3)
    r = await client.post(f"/drifters/{drifter_id}/logs", content=raw,
                          headers={"Content-Type": "application/json"})
    assert r.status_code == 201, r.text
    r = await client.get(f"/drifters/{drifter_id}/logs/{log.log_id}")
    assert r.status_code == 200
    stored = r.json()
    assert stored["raw"] == raw
    assert stored["status"] == "done"
    assert stored["region"]["label"]
    r = await client.get(f"{stored['url']}/track", params={"format": "csv"})
    assert len(r.text.strip().splitlines()) == 1 + 6


async def test_fleet_and_log_lists_paginate_with_link_headers(client, drifter_id, make_log):
    logs = [make_log(10 + k, steps=3, start_time=make_log(0).start_time + timedelta(hours=k))
            for k in range(5)]
    for log in logs:
        r = await client.post(f"/drifters/{drifter_id}/logs", json=log.model_dump(mode="json"))
        assert r.status_code == 201
    seen: list[str] = []
    url: str | None = f"/drifters/{drifter_id}/logs?limit=2"
    pages = 0
    while url:
        r = await client.get(url)
        assert r.status_code == 200
        page = r.json()
        seen += [item["log_id"] for item in page["items"]]
        url = page["next"]
        if url:
            assert r.headers["link"] == f'<{url}>; rel="next"'
        else:
            assert "link" not in r.headers
        pages += 1
    assert seen == [log.log_id for log in logs]  # by start time
    assert pages == 3

    ids: list[str] = []
    url = "/drifters?limit=1"
    while url:
        page = (await client.get(url)).json()
        ids += [d["id"] for d in page["items"]]
        url = page["next"]
    assert drifter_id in ids and ids == sorted(ids) and len(ids) == len(set(ids))

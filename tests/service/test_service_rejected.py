"""Nothing a drifter sends is lost (issue 17): an upload refused for its content is kept verbatim
with its problem as a rejected log, listed for operators and reprocessable after a fix, while
the drifter still gets its 4xx; only bodies that are not JSON or too large are dropped, and
counted in ``/healthz``."""

from __future__ import annotations

import json
from datetime import UTC, datetime, timedelta

import httpx
import pytest

from service.api.app import create_app

pytestmark = pytest.mark.anyio


def _doc(make_log, **overrides) -> dict:
    return make_log(301, steps=6, **overrides).model_dump(mode="json")


async def _rejected(client, auth, drifter_id) -> list[dict]:
    r = await client.get("/rejected-logs", params={"drifter_id": drifter_id}, headers=auth("operator"))
    assert r.status_code == 200, r.text
    return r.json()["items"]


async def test_a_log_ahead_of_the_clock_is_kept_listed_and_reprocessed_after_the_fix(
    client, auth, drifter_id, make_log, settings, api_keys
):
    ahead = _doc(make_log, start_time=(datetime.now(UTC) + timedelta(days=2)).isoformat())
    body = json.dumps(ahead, indent=1).encode()  # kept byte for byte, however formatted
    r = await client.post(f"/drifters/{drifter_id}/logs", content=body,
                          headers={**auth("drifter", drifter_id), "Content-Type": "application/json"})
    assert r.status_code == 422 and r.json()["type"] == "urn:driftloc:problem:log-in-future", r.text
    url = r.json()["rejected_url"]

    (item,) = await _rejected(client, auth, drifter_id)
    assert item["url"] == url and item["status"] == "rejected" and item["log_id"] == ahead["log_id"]
    assert item["problem"]["type"] == "urn:driftloc:problem:log-in-future"
    detail = (await client.get(url, headers=auth("operator"))).json()
    assert detail["raw"] == body.decode()
    # the drifter itself may not read the operators' list, nor reprocess
    assert (await client.get("/rejected-logs", headers=auth("drifter", drifter_id))).status_code == 403
    assert (await client.post(f"{url}/reprocess", headers=auth("drifter", drifter_id))).status_code == 403

    # the log is no stored log yet; reprocessing with the same settings refuses it again
    assert (await client.get(f"/drifters/{drifter_id}/logs/{ahead['log_id']}")).status_code == 404
    again = await client.post(f"{url}/reprocess")
    assert again.status_code == 422 and again.json()["rejected_url"] == url

    # the fix: a deployment allowing that much clock skew
    fixed = create_app(settings.model_copy(update={"max_future_s": 10 * 86400.0}))
    try:
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=fixed), base_url="http://t",
                                     headers={"Authorization": f"Bearer {api_keys['admin']}"}) as c:
            done = await c.post(f"{url}/reprocess")
    finally:
        fixed.state.services.engine.dispose()
    # stored as a log now; two days ahead no model is valid yet, so it waits as unmatched
    log_url = f"/drifters/{drifter_id}/logs/{ahead['log_id']}"
    assert done.status_code == 422, done.text
    assert done.json()["type"].endswith("no-matching-model") and done.json()["log_url"] == log_url
    stored = (await client.get(log_url)).json()
    assert stored["raw"] == body.decode() and stored["status"] == "unmatched"
    (item,) = await _rejected(client, auth, drifter_id)
    assert item["status"] == "accepted" and item["log_url"] == log_url
    assert item["reprocessed_at"] is not None


async def test_invalid_fields_are_kept_once_per_content(client, auth, drifter_id, make_log):
    headers = auth("drifter", drifter_id)
    bad = {**_doc(make_log), "depth_m": -5}
    for _ in range(3):
        r = await client.post(f"/drifters/{drifter_id}/logs", json=bad, headers=headers)
        assert r.status_code == 422 and r.json()["type"].endswith("validation-error")
    other = {**_doc(make_log), "compass": 7}
    assert (await client.post(f"/drifters/{drifter_id}/logs", json=other, headers=headers)).status_code == 422
    items = await _rejected(client, auth, drifter_id)
    assert [i["problem"]["errors"][0]["loc"] for i in items] == [["body", "depth_m"], ["body", "compass"]]
    only = await client.get("/rejected-logs", params={"drifter_id": drifter_id, "status": "accepted"},
                            headers=auth("operator"))
    assert only.json()["items"] == []


async def test_bodies_that_are_not_json_or_too_large_are_dropped_and_counted(
    client, anon_client, auth, drifter_id, settings
):
    async def dropped() -> dict:
        return (await anon_client.get("/healthz")).json()["dropped"]

    headers = {**auth("drifter", drifter_id), "Content-Type": "application/json"}
    before = await dropped()
    for body in (b"this is not json", b'{"log_id": "x", ', b"\xff\xfe{}", b""):
        r = await client.post(f"/drifters/{drifter_id}/logs", content=body, headers=headers)
        assert r.status_code == 422, r.text
        assert "rejected_url" not in r.json()
    big = b'{"pad": "' + b"x" * settings.max_body_bytes + b'"}'
    assert (await client.post(f"/drifters/{drifter_id}/logs", content=big, headers=headers)).status_code == 413
    after = await dropped()
    assert after["not_json"] - before["not_json"] == 4
    assert after["too_large"] - before["too_large"] == 1
    assert await _rejected(client, auth, drifter_id) == []


async def test_an_unknown_rejected_log_is_404(client):
    r = await client.get("/rejected-logs/987654321")
    assert r.status_code == 404 and r.json()["type"] == "urn:driftloc:problem:rejected-log-not-found"

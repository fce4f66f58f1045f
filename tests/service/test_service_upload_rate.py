"""A drifter key cannot flood localization: past its token bucket (``DRIFTLOC_UPLOAD_BURST``
uploads at once, one more every ``DRIFTLOC_UPLOAD_INTERVAL_S``) an upload, over HTTP or zenoh's
path through :meth:`Services.upload`, is answered 429 ``too-many-uploads`` with ``Retry-After``
before it is parsed or localized, and kept as a rejected log that an operator can reprocess; other
keys of the fleet keep their own buckets, and admin keys are not bounded."""

from __future__ import annotations

import time
import uuid

import pytest
from sqlalchemy import func, select

from service.errors import TooManyUploads
from service.ingest import pipeline
from service.ingest.rate import UploadRate
from service.storage.tables import Log, RejectedLog

pytestmark = pytest.mark.anyio


def _count(app, table, **where) -> int:
    with app.state.services.sessions() as s:
        q = select(func.count()).select_from(table)
        for column, value in where.items():
            q = q.where(getattr(table, column) == value)
        return int(s.scalar(q))


async def test_a_drifter_key_past_its_rate_gets_429_before_any_work_and_the_log_is_kept(
    own_app, asgi_client, drifter_key, api_keys, make_log, monkeypatch
):
    app = own_app(upload_burst=2, upload_interval_s=3600.0)
    drifter = f"rate-{uuid.uuid4().hex[:8]}"
    key, other = drifter_key(drifter), drifter_key(f"{drifter}-b")
    logs = [make_log(70 + i, steps=6, log_id=f"{drifter}-{i}") for i in range(4)]
    async with asgi_client(app, key) as c:
        for log in logs[:2]:  # the burst
            r = await c.post(f"/drifters/{drifter}/logs", content=log.model_dump_json())
            assert r.status_code == 201, r.text
        parsed: list[bytes] = []
        monkeypatch.setattr(pipeline, "parse_upload", lambda raw, *a: parsed.append(raw))  # no work at all
        r = refused = await c.post(f"/drifters/{drifter}/logs", content=logs[2].model_dump_json())
        assert r.status_code == 429, r.text
        assert r.headers["content-type"] == "application/problem+json"
        assert r.json()["type"] == "urn:driftloc:problem:too-many-uploads"
        assert 3000 <= int(r.headers["Retry-After"]) <= 3600  # one token an hour, none left
        assert parsed == []  # refused before it was parsed, let alone localized
        monkeypatch.undo()
        rejected = (await c.get(r.json()["rejected_url"], headers={"Authorization": f"Bearer {api_keys['admin']}"})).json()
        assert rejected["log_id"] == logs[2].log_id and rejected["problem"]["status"] == 429
        assert _count(app, Log, drifter_id=drifter, log_id=logs[2].log_id) == 0
    async with asgi_client(app, other) as c:  # another key: its own bucket
        r = await c.post(f"/drifters/{drifter}-b/logs", content=logs[3].model_dump_json())
        assert r.status_code == 201, r.text
    async with asgi_client(app, api_keys["admin"]) as admin:  # not bounded; may reprocess the kept log
        for i in range(3):
            extra = make_log(80 + i, steps=6, log_id=f"{drifter}-admin-{i}")
            assert (await admin.post(f"/drifters/{drifter}/logs", content=extra.model_dump_json())).status_code == 201
        r = await admin.post(refused.json()["rejected_url"] + "/reprocess")
        assert r.status_code == 201, r.text
    assert _count(app, RejectedLog, drifter_id=drifter) == 1
    assert _count(app, Log, drifter_id=drifter, log_id=logs[2].log_id) == 1  # nothing lost


async def test_the_zenoh_path_refuses_past_the_rate_and_keeps_the_log(own_app, drifter_key, make_log):
    """What the gateway calls: :meth:`Services.upload_async` by the owner of the key the upload
    carried (:meth:`Services.authenticate`)."""
    app = own_app(upload_burst=1, upload_interval_s=3600.0)
    services = app.state.services
    drifter = f"rate-z-{uuid.uuid4().hex[:8]}"
    principal = services.authenticate(drifter_key(drifter))
    first, second = (make_log(90 + i, steps=6, log_id=f"{drifter}-{i}").model_dump_json().encode() for i in range(2))
    await services.upload_async(drifter, first, principal=principal)
    with pytest.raises(TooManyUploads) as refused:
        await services.upload_async(drifter, second, principal=principal)
    assert refused.value.headers["Retry-After"] and refused.value.extensions["rejected_url"].startswith("/rejected-logs/")
    assert _count(app, RejectedLog, drifter_id=drifter) == 1 and _count(app, Log, drifter_id=drifter) == 1


def test_a_token_bucket_refills_at_its_rate():
    rate = UploadRate(burst=3, interval_s=0.2)
    assert [rate.take("k") for _ in range(3)] == [None, None, None]
    wait = rate.take("k")
    assert wait is not None and 0 < wait <= 0.2
    assert rate.take("other") is None  # per key
    time.sleep(0.25)
    assert rate.take("k") is None and rate.take("k") is not None  # one token back, not more
    time.sleep(0.7)  # capped at the burst
    assert [rate.take("k") for _ in range(4)].count(None) == 3

"""The model registry over HTTP, the model cache, and health/readiness."""

from __future__ import annotations

import shutil
import uuid

import httpx
import pytest

from service.api.app import create_app
from service.storage.modelcache import LoadedModel, ModelCache

pytestmark = pytest.mark.anyio


async def test_models_list_and_detail_with_attractor_summary(client, sample_model):
    r = await client.get("/models")
    assert r.status_code == 200
    ids = [m["id"] for m in r.json()["items"]]
    mid = sample_model.meta.model_id
    assert mid in ids
    r = await client.get(f"/models/{mid}")
    assert r.status_code == 200
    m = r.json()
    assert m["depth"] == 0.0 and m["dt"] == 43200.0 and m["status"] == "active"
    assert m["bbox"] == pytest.approx(list(sample_model.meta.bbox))
    assert m["valid_from"] == sample_model.meta.valid_from
    assert m["checksum"] == sample_model.checksum
    summary = sample_model.groups.summary()
    assert [a["label"] for a in m["summary"]["attractors"]] == [
        a["label"] for a in summary["attractors"]]
    assert m["summary"]["transient_groups"] == summary["transient_groups"]


async def test_registering_the_same_artifact_again_is_200(client, sample_model):
    r = await client.post("/models", json={"path": str(sample_model.path)})
    assert r.status_code == 200
    assert r.json()["id"] == sample_model.meta.model_id
    assert r.headers["location"] == f"/models/{sample_model.meta.model_id}"


@pytest.mark.parametrize("path", ["/", "does-not-exist", "\x00"])
async def test_registering_a_non_model_is_422(client, path):
    r = await client.post("/models", json={"path": path})
    assert r.status_code == 422, r.text
    assert r.headers["content-type"] == "application/problem+json"


async def test_tampered_artifact_is_refused_by_checksum(client, sample_model, settings):
    copy = settings.model_dir / f"tampered-{uuid.uuid4().hex[:8]}"  # artifacts register from there only
    shutil.copytree(sample_model.path, copy)
    npz = next(copy.glob("P_*.npz"))
    data = bytearray(npz.read_bytes())
    data[len(data) // 2] ^= 0xFF
    npz.write_bytes(bytes(data))
    r = await client.post("/models", json={"path": str(copy)})
    assert r.status_code == 422
    assert "checksum" in r.json()["detail"]


async def test_health_and_readiness(client):
    r = await client.get("/healthz")
    assert r.status_code == 200 and r.json()["status"] == "ok"
    assert set(r.json()["dropped"]) == {"not_json", "too_large"}
    r = await client.get("/readyz")
    assert r.status_code == 200
    assert r.json()["models_loaded"] >= 1 and r.json()["models_registered"] >= 1


async def test_a_model_is_read_from_disk_once_per_process(settings, make_log, monkeypatch, api_keys, asgi_client):
    import service.storage.registry as registry

    calls: list[str] = []
    real = registry.load_model
    monkeypatch.setattr(registry, "load_model",
                        lambda path, **kw: calls.append(str(path)) or real(path, **kw))
    fresh = create_app(settings)  # its own, empty model cache
    try:
        async with asgi_client(fresh, api_keys["admin"]) as c:
            for seed in (70, 71, 72):
                r = await c.post("/drifters/cache-check/logs", json=make_log(seed, steps=5).model_dump(mode="json"))
                assert r.status_code == 201, r.text
            assert (await c.get("/readyz")).status_code == 200
    finally:
        fresh.state.services.engine.dispose()
    assert len(calls) == 1


async def test_readiness_fails_without_a_loadable_model(settings, migrated_database):
    empty = create_app(settings.model_copy(update={"database_url": migrated_database}))
    try:
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=empty),
                                     base_url="http://t") as c:
            r = await c.get("/readyz")
            assert r.status_code == 503
            assert r.headers["content-type"] == "application/problem+json"
            assert "no active model" in r.json()["detail"]
            assert (await c.get("/healthz")).status_code == 200
    finally:
        empty.state.services.engine.dispose()


def test_model_cache_is_a_bounded_lru():
    cache = ModelCache(2)
    made: list[str] = []

    def loader(name: str):
        def load() -> LoadedModel:
            made.append(name)
            return name  # type: ignore[return-value]
        return load

    for name in ("a", "b", "a", "c", "a", "b"):
        assert cache.get((name, "sum"), loader(name)) == name
    # a stays (recently used), b was evicted by c and loaded again
    assert made == ["a", "b", "c", "b"]
    assert len(cache) == 2 and ("a", "sum") in cache and ("c", "sum") not in cache

"""Access control: every endpoint x every kind of caller, from one table.

The test is parametrized over the routes of the app itself, so an endpoint added without a row in
:data:`TABLE` fails here. Callers: no key, a malformed key, an unknown key, a revoked key, a
drifter key for the drifter in the path, a drifter key of another drifter, an operator key, an
admin key. Allowed calls get the endpoint's normal answer; the others 401 (with
``WWW-Authenticate``) or 403, as problem details. Also: keys over zenoh, keys are hashed at rest,
and a refused request is refused before its body is read.
"""

from __future__ import annotations

import json
import re
from typing import Any

import pytest
from fastapi.routing import iter_route_contexts
from sqlalchemy import select

from service.api.app import create_app
from service.api.deps import route_policies
from service.ingest.pipeline import ingest_log
from service.jobs.queue import enqueue
from service.problems import Problem
from service.settings import Settings
from service.storage.keys import KeyStore, create_key, digest, revoke_key
from service.storage.rejected import store_rejected
from service.storage.tables import ApiKey

pytestmark = pytest.mark.anyio

PROBLEM = "application/problem+json"
PUBLIC = frozenset({"public"})
READ = frozenset({"operator", "admin"})
ADMIN = frozenset({"admin"})
UPLOAD = frozenset({"drifter", "admin"})
#: one rule for every reprocessing (a rejected upload, a failed log): operators and admins. It
#: runs the pipeline again on what a drifter sent; the caller adds no content of its own
REPROCESS = frozenset({"operator", "admin"})

#: (method, path template) -> (who may call it, the status an allowed call gets here)
TABLE: dict[tuple[str, str], tuple[frozenset[str], int]] = {
    ("POST", "/drifters/{drifter_id}/logs"): (UPLOAD, 201),
    ("GET", "/drifters/{drifter_id}/logs"): (READ, 200),
    ("GET", "/drifters/{drifter_id}/logs/{log_id}"): (READ, 200),
    ("GET", "/drifters/{drifter_id}/logs/{log_id}/track"): (READ, 200),
    ("GET", "/drifters"): (READ, 200),
    ("GET", "/drifters/{drifter_id}"): (READ, 200),
    ("GET", "/drifters/{drifter_id}/track"): (READ, 200),
    ("GET", "/drifters/{drifter_id}/prediction"): (READ, 422),  # allowed; now is years after the sample's fix
    ("PATCH", "/drifters/{drifter_id}"): (READ, 200),
    ("GET", "/models"): (READ, 200),
    ("GET", "/models/{model_id}"): (READ, 200),
    ("GET", "/models/{model_id}/regions"): (READ, 200),
    ("GET", "/models/{model_id}/cells"): (READ, 200),
    ("POST", "/models"): (ADMIN, 200),  # the sample again: already registered
    ("POST", "/models/rebuild"): (ADMIN, 422),  # allowed, but no such forecast file here
    ("POST", "/models/{model_id}/calibrate"): (ADMIN, 422),  # allowed, but a holdout out of range
    ("GET", "/rejected-logs"): (READ, 200),
    ("GET", "/rejected-logs/{rejected_id}"): (READ, 200),
    ("POST", "/rejected-logs/{rejected_id}/reprocess"): (REPROCESS, 422),  # allowed, still refused
    ("GET", "/failed-logs"): (READ, 200),
    ("POST", "/drifters/{drifter_id}/logs/{log_id}/reprocess"): (REPROCESS, 409),  # allowed; the log is done, not failed
    ("GET", "/jobs"): (READ, 200),
    ("GET", "/jobs/{job_id}"): (READ, 200),
    ("GET", "/forwarding"): (READ, 200),
    ("GET", "/healthz"): (PUBLIC, 200),
    ("GET", "/readyz"): (PUBLIC, 200),
    ("GET", "/"): (PUBLIC, 200),
    ("GET", "/openapi.json"): (PUBLIC, 200),
    ("GET", "/docs"): (PUBLIC, 200),
    ("GET", "/docs/oauth2-redirect"): (PUBLIC, 200),
    ("GET", "/redoc"): (PUBLIC, 200),
    ("GET", "/static/{path}"): (PUBLIC, 200),
    ("GET", "/docs/assets/{path}"): (PUBLIC, 200),
}

def test_every_reprocessing_follows_one_rule():
    """Each reprocess route of the app (by its path) is for exactly the :data:`REPROCESS` roles."""
    app = create_app(Settings(database_url="sqlite://", _env_file=None))
    try:
        found = {p.path: {r.value for r in p.roles or ()} for p in route_policies(app) if p.path.endswith("/reprocess")}
    finally:
        app.state.services.engine.dispose()
    assert len(found) == 2 and all(roles == REPROCESS for roles in found.values()), found


CALLERS = ["none", "malformed", "unknown", "revoked", "drifter", "other-drifter", "operator", "admin"]
UNAUTHENTICATED = {"none", "malformed", "unknown", "revoked"}


def app_routes() -> list[tuple[str, str]]:
    """(method, path) of every route of the app (HEAD aside), the static mount as one."""
    app = create_app(Settings(database_url="sqlite://", _env_file=None))
    routes = set()
    for route in iter_route_contexts(app.routes):
        if route.methods is None:  # a mount: its files
            routes.add(("GET", f"{route.path}/{{path}}"))
            continue
        routes |= {(m, route.path) for m in route.methods if m != "HEAD"}
    app.state.services.engine.dispose()
    return sorted(routes)


ROUTES = app_routes()


def expected(route: tuple[str, str], caller: str) -> int:
    roles, ok = TABLE[route]  # KeyError: a new endpoint needs a row in TABLE
    if roles == PUBLIC:
        return ok
    if caller in UNAUTHENTICATED:
        return 401
    if caller == "other-drifter":
        return 403
    return ok if caller in roles else 403


@pytest.fixture(scope="module")
def world(app, api_keys, sample_model, make_log) -> dict[str, Any]:
    """A drifter with a stored log, a job, and a key of each kind."""
    services = app.state.services
    drifter_id = "table-drifter"
    log = make_log(200, steps=4, log_id="table-log")
    with services.sessions() as s:
        ingest_log(s, services.registry, drifter_id, log)
        own = create_key(s, "drifter", drifter_id=drifter_id).key
        other = create_key(s, "drifter", drifter_id="someone-else").key
        revoked = create_key(s, "operator")
        revoke_key(s, revoked.record.id)
        job = enqueue(s, "table-test", {}, max_attempts=1)
        rejected_id = store_rejected(s, drifter_id, '{"log_id": 7}', Problem(title="Invalid", status=422))
    return {
        "rejected_id": rejected_id,
        "drifter_id": drifter_id,
        "log": log.model_dump(mode="json"),
        "model_id": sample_model.meta.model_id,
        "model_path": str(sample_model.path),
        "job_id": job.id,
        "keys": {
            "none": None,
            "malformed": "not-a-key",
            "unknown": "dlk_0123456789ab_" + "A" * 43,
            "revoked": revoked.key,
            "drifter": own,
            "other-drifter": other,
            "operator": api_keys["operator"],
            "admin": api_keys["admin"],
        },
    }


def request_for(route: tuple[str, str], world: dict[str, Any]) -> dict[str, Any]:
    method, template = route
    values = {
        "drifter_id": world["drifter_id"],
        "log_id": world["log"]["log_id"],
        "model_id": world["model_id"],
        "job_id": str(world["job_id"]),
        "rejected_id": str(world["rejected_id"]),
        "path": "swagger-ui.css" if template.startswith("/docs/") else "js/main.js",
    }
    url = re.sub(r"\{(\w+)\}", lambda m: values[m.group(1)], template)
    body = (
        {
            "/drifters/{drifter_id}/logs": world["log"],
            "/models": {"path": world["model_path"]},
            "/models/rebuild": {"roms": "no-such-forecast.nc"},
            "/models/{model_id}/calibrate": {"holdout": 2},
            "/drifters/{drifter_id}": {"surfacing_interval_s": 86400.0},
        }.get(template)
        if method in ("POST", "PATCH")
        else None
    )
    return {"method": method, "url": url, "json": body}


@pytest.mark.parametrize("caller", CALLERS)
@pytest.mark.parametrize("route", ROUTES, ids=[f"{m} {p}" for m, p in ROUTES])
async def test_endpoint_x_role(route, caller, world, anon_client):
    want = expected(route, caller)
    key = world["keys"][caller]
    req = request_for(route, world)
    headers = {"Authorization": f"Bearer {key}"} if key else {}
    r = await anon_client.request(req["method"], req["url"], json=req["json"], headers=headers)
    assert r.status_code == want, (route, caller, r.text[:500])
    if want in (401, 403):
        assert r.headers["content-type"] == PROBLEM
        problem = r.json()
        assert problem["status"] == want and problem["type"].endswith("unauthorized" if want == 401 else "forbidden")
        assert ("www-authenticate" in r.headers) == (want == 401)
        if want == 401:
            assert r.headers["www-authenticate"].startswith('Bearer realm="driftloc"')


def test_the_table_has_no_stale_rows():
    assert set(TABLE) == set(ROUTES), "TABLE and the app's routes differ: keep them equal"


def test_the_table_matches_the_policies_the_routes_declare(app):
    for policy in route_policies(app):
        for method in policy.methods:
            roles, _ = TABLE[(method, policy.path)]
            declared = PUBLIC if policy.roles is None else frozenset(r.value for r in policy.roles)
            assert declared == roles, (method, policy.path)


def test_every_protected_operation_documents_its_roles_and_401_403(app):
    spec = app.openapi()
    for (method, path), (roles, _) in TABLE.items():
        op = spec["paths"].get(path, {}).get(method.lower())
        if op is None:  # not in the document (docs, static files, the page)
            assert roles == PUBLIC
            continue
        if roles == PUBLIC:
            assert "security" not in op, path
        else:
            assert op["security"] == [{"apiKey": []}] and set(op["x-roles"]) == roles
            assert {"401", "403"} <= set(op["responses"]), path
    assert spec["components"]["securitySchemes"]["apiKey"]["scheme"] == "bearer"


@pytest.mark.parametrize(
    "header",
    [
        "",
        "Bearer",
        "Bearer ",
        "Basic dXNlcjpwYXNz",
        "Token abc",
        "Bearer " + "x" * 300,
        "bearer not-a-key",
        "Bearer dlk_",
    ],
)
async def test_malformed_authorization_headers_are_401(anon_client, header):
    r = await anon_client.get("/drifters", headers={"Authorization": header})
    assert r.status_code == 401 and r.headers["content-type"] == PROBLEM
    assert r.headers["www-authenticate"].startswith("Bearer ")


async def test_the_scheme_is_case_insensitive(anon_client, api_keys):
    r = await anon_client.get("/drifters", headers={"Authorization": f"bEaReR {api_keys['operator']}"})
    assert r.status_code == 200


async def test_a_refused_request_is_refused_before_its_body_is_read(anon_client, settings):
    async def body():
        raise AssertionError("the body of an unauthenticated request was read")
        yield b""  # pragma: no cover

    r = await anon_client.post("/models", content=body(), headers={"Content-Type": "application/json"})
    assert r.status_code == 401
    huge = {"Content-Length": str(10 * settings.max_body_bytes), "Content-Type": "application/json"}
    r = await anon_client.post("/drifters/x/logs", content=b"{}", headers=huge)
    assert r.status_code == 401  # not 413: who is asking comes first
    r = await anon_client.post("/models", content=b"{not json", headers={"Content-Type": "application/json"})
    assert r.status_code == 401  # not 422


async def test_a_revoked_key_stops_working(app, anon_client):
    with app.state.services.sessions() as s:
        new = create_key(s, "operator")
    headers = {"Authorization": f"Bearer {new.key}"}
    assert (await anon_client.get("/models", headers=headers)).status_code == 200
    with app.state.services.sessions() as s:
        revoke_key(s, new.record.id)
    r = await anon_client.get("/models", headers=headers)
    assert r.status_code == 401 and "revoked" in r.json()["detail"]


def test_keys_are_stored_hashed(app):
    with app.state.services.sessions() as s:
        new = create_key(s, "admin", name="hash check")
        row = s.scalars(select(ApiKey).where(ApiKey.id == new.record.id)).one()
        stored = json.dumps({c.name: str(getattr(row, c.name)) for c in ApiKey.__table__.columns})
    secret = new.key.split("_", 2)[2]  # dlk_<id>_<secret>: the secret itself may hold "_"
    assert secret not in stored and new.key not in stored
    assert row.key_sha256 == digest(new.key) and new.key.startswith(f"dlk_{row.id}_")


def test_the_key_cache_forgets_after_its_ttl(app, monkeypatch):
    import service.storage.keys as keys_module

    services = app.state.services
    store = KeyStore(services.sessions, ttl_s=5.0)
    with services.sessions() as s:
        new = create_key(s, "operator")
    assert store.cached(new.key) is None
    assert store.authenticate(new.key).key_id == new.record.id
    assert store.cached(new.key) is not None
    with services.sessions() as s:
        revoke_key(s, new.record.id)
    now = keys_module.time.monotonic()
    monkeypatch.setattr(keys_module.time, "monotonic", lambda: now + 6.0)
    assert store.cached(new.key) is None  # 5 s later it is looked up again: revoked
    from service.errors import Unauthorized

    with pytest.raises(Unauthorized):
        store.authenticate(new.key)


def test_a_key_with_another_drifters_id_cannot_upload_through_ingest(app, drifter_key, make_log):
    """The zenoh path: ingest_upload checks the key it is handed."""
    from service.errors import Forbidden, Unauthorized
    from service.ingest.pipeline import ingest_upload

    services = app.state.services
    raw = make_log(201, steps=3).model_dump_json().encode()
    with services.sessions() as s:
        for key, error in ((None, Unauthorized), ("dlk_bad", Unauthorized), (drifter_key("mine"), Forbidden)):
            with pytest.raises(error):
                ingest_upload(s, services.registry, "not-mine", raw, max_steps=100, api_key=key)
        out = ingest_upload(s, services.registry, "mine", raw, max_steps=100, api_key=drifter_key("mine"))
    assert out.log.status == "done"

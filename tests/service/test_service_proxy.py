"""Behind the shipped nginx (docker/nginx.conf, run on loopback) one client's failed keys lock
out that client only: ``serve --forwarded-allow-ips`` trusts the proxy's ``X-Forwarded-For``
from the proxy's address alone, so the failure limiter counts each client at its own address,
and a client that connects past the proxy cannot pass for another by sending the header itself.

Distinct clients are distinct loopback addresses (Linux answers all of 127.0.0.0/8); nginx
connects to the service from ``PROXY`` (``proxy_bind``), the only address it trusts."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator

import httpx
import pytest

from service.services import make_services
from service.settings import Settings
from service.storage.engine import make_engine
from service.storage.keys import create_key
from service.storage.migrate import upgrade
from service.storage.sample import register_sample
from tests.support.localserver import running_service
from tests.support.nginx import nginx_binary, running_nginx
from tests.support.tools import required

PROXY = "127.0.0.9"
BAD, HONEST, SPOOFER = "127.0.0.2", "127.0.0.3", "127.0.0.4"
LIMIT = 5
UNKNOWN = "dlk_0123456789ab_" + "A" * 43


@pytest.fixture
def behind_nginx(new_database, settings, app, tmp_path) -> Iterator[tuple[str, str, str]]:
    """(nginx URL, the service's own URL, an operator key): ``serve --forwarded-allow-ips PROXY``
    with LIMIT failures per client, on a fresh database with the sample model, behind nginx."""
    required(nginx_binary(), "nginx", "nginx-light")
    with new_database() as url:
        engine = make_engine(url, pool_size=1)
        upgrade(engine)
        engine.dispose()
        services = make_services(Settings(database_url=url, model_dir=settings.model_dir, _env_file=None))
        try:
            with services.sessions() as session:
                register_sample(session, services.registry)  # built already: the session's model dir
                key = create_key(session, "operator", name="proxy test").key
        finally:
            services.engine.dispose()
        env = {k: v for k, v in os.environ.items() if not k.startswith("DRIFTLOC_") and k != "FORWARDED_ALLOW_IPS"}
        env.update(
            DRIFTLOC_DATABASE_URL=url, DRIFTLOC_MODEL_DIR=str(settings.model_dir), DRIFTLOC_BOOTSTRAP_ADMIN_KEY="false",
            DRIFTLOC_MAX_AUTH_FAILURES=str(LIMIT), DRIFTLOC_AUTH_FAILURE_WINDOW_S="300",
            DRIFTLOC_API_KEY_CACHE_S="0", DRIFTLOC_RECOVERY_INTERVAL_S="0",
        )
        with running_service(env, cwd=tmp_path, args=["--forwarded-allow-ips", PROXY]) as service:
            upstream = service.base_url.removeprefix("http://")
            with running_nginx(upstream, bind=PROXY) as proxy:
                yield proxy, service.base_url, key


def client_at(address: str) -> Callable[..., httpx.Response]:
    """``get(url, key)``: a GET with ``key`` as bearer token from the loopback ``address``."""
    transport = httpx.HTTPTransport(local_address=address)

    def get(url: str, key: str, **headers: str) -> httpx.Response:
        with httpx.Client(transport=transport, timeout=30) as c:
            return c.get(url, headers={"Authorization": f"Bearer {key}", **headers})

    return get


def test_one_bad_client_behind_nginx_locks_out_only_itself(behind_nginx):
    proxy, direct, key = behind_nginx
    bad, honest, spoofer = client_at(BAD), client_at(HONEST), client_at(SPOOFER)
    assert honest(f"{proxy}/drifters", key).status_code == 200  # the control: through the proxy
    for _ in range(LIMIT):
        assert bad(f"{proxy}/drifters", UNKNOWN).status_code == 401
    locked = bad(f"{proxy}/drifters", UNKNOWN)
    assert locked.status_code == 429 and int(locked.headers["Retry-After"]) >= 1
    # every other client behind the same proxy is its own: its failures are not used up (an
    # unknown key is answered 401, looked up, not 429) and its key works
    assert honest(f"{proxy}/drifters", UNKNOWN).status_code == 401
    assert honest(f"{proxy}/drifters", key).status_code == 200
    assert client_at("127.0.0.5")(f"{proxy}/drifters", UNKNOWN).status_code == 401

    # past the proxy a forged X-Forwarded-For is not trusted: the spoofer's failures count
    # against its own address, not the honest client's that it names
    for _ in range(LIMIT):
        assert spoofer(f"{direct}/drifters", UNKNOWN, **{"X-Forwarded-For": HONEST}).status_code == 401
    assert spoofer(f"{direct}/drifters", UNKNOWN, **{"X-Forwarded-For": HONEST}).status_code == 429
    assert honest(f"{proxy}/drifters", UNKNOWN).status_code == 401  # 2 of its LIMIT used

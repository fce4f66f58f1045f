"""The zenoh router restarted while an upload is being handled: the gateway (a client of the
router) is not restarted and reconnects by itself, the drifter's client retries when its first
try gets no answer, and the log is stored exactly once (the retry is answered with the stored
result). A router in this process, closed and opened again on the same endpoint."""

from __future__ import annotations

import threading
import uuid
from concurrent.futures import ThreadPoolExecutor

import anyio
import zenoh
from sqlalchemy import func, select

from service.client.drifter import DrifterClient, RetryPolicy, client_options
from service.client.protocol import ZenohOptions, gateway_key, wait_for_gateway
from service.gateway.server import Gateway
from service.storage.tables import Log
from tests.support.localserver import free_port

WAIT_S = 20.0


def _router(endpoint: str) -> zenoh.Session:
    return ZenohOptions(mode="router", listen=[endpoint], scouting=False).open()


def _stored(app, drifter_id: str, log_id: str) -> int:
    with app.state.services.sessions() as s:
        q = select(func.count()).select_from(Log).where(Log.drifter_id == drifter_id, Log.log_id == log_id)
        return int(s.scalar(q))


def test_a_router_restart_during_an_upload_loses_nothing_and_stores_it_once(app, api_keys, make_log):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    key = api_keys["admin"]
    drifter_id = f"restart-{uuid.uuid4().hex[:8]}"
    router = _router(endpoint)
    services = app.state.services
    handling, restarted = threading.Event(), threading.Event()
    calls: list[str] = []
    class HeldServices:
        """The app's services, whose first upload waits until the router has been restarted
        (its answer then goes to a session the router no longer knows)."""

        def __getattr__(self, name):
            return getattr(services, name)

        async def upload_async(self, *args, **kwargs):
            calls.append(args[0])
            if len(calls) == 1:
                handling.set()
                assert await anyio.to_thread.run_sync(restarted.wait, WAIT_S), "the test did not restart the router"
            return await services.upload_async(*args, **kwargs)

    gateway_session = ZenohOptions(mode="client", connect=[endpoint], scouting=False).open(WAIT_S)
    gateway = Gateway(HeldServices(), gateway_session, gateway_id=f"test-{uuid.uuid4().hex[:8]}", threads=2).start()
    try:
        retry = RetryPolicy(attempts=8, first_delay_s=0.5, max_delay_s=2.0)
        with DrifterClient(client_options([endpoint]), retry=retry) as client:
            assert wait_for_gateway(client.session, WAIT_S) == [gateway_key(gateway.gateway_id)]
            log = make_log(41, steps=8, log_id=f"{drifter_id}-1").model_dump_json().encode()
            with ThreadPoolExecutor(1) as pool:
                sending = pool.submit(client.send, drifter_id, log, api_key=key, timeout_s=3.0, wait_s=WAIT_S)
                assert handling.wait(WAIT_S), "the upload never reached the gateway"
                router.close()  # the router goes away while the gateway handles the upload
                router = _router(endpoint)  # and comes back on the same endpoint
                restarted.set()
                result = sending.result(timeout=3 * WAIT_S)
            assert result.summary["status"] == "done" and result.attempts >= 2  # answered on a retry
            assert result.replayed  # ... with the result the first try stored
            assert result.summary["log_id"] == f"{drifter_id}-1"
            assert _stored(app, drifter_id, f"{drifter_id}-1") == 1  # stored exactly once
            assert len(calls) >= 2  # the retry reached the same gateway, reconnected by itself

            # and the reconnected gateway serves the next upload at once
            second = make_log(42, steps=8, log_id=f"{drifter_id}-2").model_dump_json().encode()
            after = client.send(drifter_id, second, api_key=key, timeout_s=WAIT_S, wait_s=WAIT_S)
            assert after.summary["status"] == "done" and after.attempts == 1 and not after.replayed
            assert _stored(app, drifter_id, f"{drifter_id}-2") == 1
    finally:
        gateway.close()
        gateway_session.close()
        router.close()

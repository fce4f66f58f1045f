"""The shipped router configuration (docker/zenoh/router.json5, with the drifters' rules that
docker/zenoh/add-user.sh writes into DIR/router.json5) closes the zenoh side: a router in this
process, opened from that very file (only its certificate, key and user-file paths and its
listen endpoint pointed at this test's), refuses sessions without credentials, keeps each drifter
on its own key, gives queries and uploads to the gateway only and tracks to track readers only;
and the gateway and ``send-log`` still work end to end through it.

The TLS material and the passwords are made at test time by the operators' own scripts
(docker/zenoh/make-certs.sh, add-user.sh). Waits end on events (replies, matching status, a received
sample) with deadlines; the "nothing arrives" checks wait ``QUIET_S`` after a positive control of
the same kind has arrived, so they cannot pass just because the router was slow."""

from __future__ import annotations

import json
import queue
import secrets
import shutil
import subprocess
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from sqlalchemy import func, select

from service.cli.main import main
from service.client.drifter import DrifterClient, RetryPolicy, UploadRefused, client_options
from service.client.protocol import ZenohOptions, gateway_key, log_key, track_key, wait_for_gateway
from service.gateway.server import Gateway, zenoh_options
from service.storage.tables import Log
from tests.support.localserver import free_port

pytestmark = [
    pytest.mark.anyio,
    pytest.mark.skipif(shutil.which("openssl") is None, reason="make-certs.sh needs openssl"),
]

ROOT = Path(__file__).resolve().parents[2]
MAKE_CERTS = ROOT / "docker" / "zenoh" / "make-certs.sh"
ADD_USER = ROOT / "docker" / "zenoh" / "add-user.sh"

WAIT_S = 15.0  # deadline of every wait for something that must happen
QUIET_S = 1.5  # how long nothing must arrive, after the control arrived
#: identities of the test's users.txt: the gateway, the track reader, two drifters, and an
#: authenticated user the file grants nothing
USERS = ("gateway", "tracks", "drifter-1", "drifter-2", "nobody")
DRIFTERS = ("drifter-1", "drifter-2")


@pytest.fixture(scope="module")
def secrets_dir(tmp_path_factory) -> Path:
    """CA, router certificate (for 127.0.0.1), a random password per user and the router's
users.txt, made by the operators' scripts."""
    out = tmp_path_factory.mktemp("zenoh-secrets")
    subprocess.run(["sh", str(MAKE_CERTS), str(out), "127.0.0.1", "localhost"], check=True, capture_output=True)
    for user in USERS:
        add_user(out, user, *(["--drifter"] if user in DRIFTERS else []))
    return out


def add_user(secrets_dir: Path, *args: str) -> None:
    """``docker/zenoh/add-user.sh DIR ARGS...``, as an operator runs it."""
    subprocess.run(["sh", str(ADD_USER), str(secrets_dir), *args], check=True, capture_output=True)


def passwords(secrets_dir: Path) -> dict[str, str]:
    """Each user's password, from the file add-user.sh gave it."""
    return {user: (secrets_dir / f"{user}.password").read_text().strip() for user in USERS}


def router_config(secrets_dir: Path, endpoint: str) -> zenoh.Config:
    """The configuration add-user.sh wrote from the shipped template, with this test's files and
    endpoint instead of the container's."""
    config = zenoh.Config.from_file(str(secrets_dir / "router.json5"))
    for key, value in (
        ("listen/endpoints", [endpoint]),
        ("transport/link/tls/listen_certificate", str(secrets_dir / "router.pem")),
        ("transport/link/tls/listen_private_key", str(secrets_dir / "router-key.pem")),
        ("transport/auth/usrpwd/dictionary_file", str(secrets_dir / "users.txt")),
    ):
        config.insert_json5(key, json.dumps(value))
    return config


@pytest.fixture
def key(api_keys) -> str:
    """The key uploads carry (admin: any drifter id; API key rights are test_service_auth's)."""
    return api_keys["admin"]


@pytest.fixture
def endpoint() -> str:
    return f"tls/127.0.0.1:{free_port()}"


@pytest.fixture
def router(secrets_dir, endpoint) -> Iterator[zenoh.Session]:
    session = zenoh.open(router_config(secrets_dir, endpoint))
    yield session
    session.close()


@pytest.fixture
def options(router, secrets_dir, endpoint) -> Callable[..., ZenohOptions]:
    """``options(user)``: how ``user`` connects (client mode, TLS checked against the test CA)."""
    pw = passwords(secrets_dir)

    def _options(user: str | None, password: str | None = None) -> ZenohOptions:
        return client_options(
            [endpoint], user=user, password=password if password or user is None else pw[user],
            root_ca=str(secrets_dir / "ca.pem"),
        )

    return _options


@pytest.fixture
def connect(options) -> Iterator[Callable[[str], zenoh.Session]]:
    """``connect(user)``: an open session of ``user`` (closed afterwards)."""
    opened: list[zenoh.Session] = []

    def _connect(user: str) -> zenoh.Session:
        opened.append(options(user).open())
        return opened[-1]

    yield _connect
    for session in reversed(opened):
        session.close()


@pytest.fixture
def gateway(app, connect) -> Iterator[Gateway]:
    """The real gateway on the test app's services, connected as the ``gateway`` user."""
    # one pool thread: uploads are handled in the order they arrive (an answer means every earlier
    # upload of that drifter's session was handled)
    session = connect("gateway")
    gw = Gateway(app.state.services, session, gateway_id=f"test-{uuid.uuid4().hex[:8]}", threads=1).start()
    yield gw
    gw.close()


@pytest.fixture
def drifter1(gateway, options) -> Iterator[DrifterClient]:
    with DrifterClient(options("drifter-1"), retry=RetryPolicy(attempts=2, first_delay_s=0.05)) as client:
        assert wait_for_gateway(client.session, WAIT_S) == [gateway_key(gateway.gateway_id)]
        yield client


@pytest.fixture
def upload(make_log) -> Callable[[int], bytes]:
    """``upload(seed)``: a log's JSON with a log id no other run uses (the drifter ids are fixed)."""
    return lambda seed: make_log(seed, steps=6, log_id=f"sec-{uuid.uuid4().hex[:12]}").model_dump_json().encode()


def _stored(app, log_id: str) -> int:
    with app.state.services.sessions() as s:
        return s.scalar(select(func.count()).select_from(Log).where(Log.log_id == log_id))


def _replies(session: zenoh.Session, key: str, payload: bytes, attachment: bytes | None, timeout_s: float) -> list:
    """Every reply (ok payload as dict, or ``("err", problem)``) to one ``get`` sent to all queryables."""
    out: list[Any] = []
    for reply in session.get(
        key, payload=payload, attachment=attachment, target=zenoh.QueryTarget.ALL, timeout=timeout_s
    ):
        out.append(json.loads(reply.ok.payload.to_bytes()) if reply.ok else ("err", reply.err.payload.to_string()))
    return out


def _collect(session: zenoh.Session, key: str) -> tuple[Any, queue.Queue]:
    received: queue.Queue = queue.Queue()
    sub = session.declare_subscriber(key, lambda s: received.put((str(s.key_expr), s.payload.to_bytes())))
    return sub, received


# ----------------------------------------------------------------------------------- refusals


def test_a_session_without_the_right_credentials_cannot_connect(options, secrets_dir, endpoint):
    refused = {
        "no credentials": options(None),
        "a wrong password": options("gateway", "not-the-password"),
        "an unknown user": options("intruder", "whatever"),
        "an unchecked certificate": client_options([endpoint], user="gateway", password=passwords(secrets_dir)["gateway"]),
        "plain tcp": client_options([endpoint.replace("tls/", "tcp/")], user="gateway",
                                    password=passwords(secrets_dir)["gateway"]),
    }
    for why, opts in refused.items():
        with pytest.raises(zenoh.ZError):
            opts.open().close()
            pytest.fail(f"a session with {why} was let in")
    options("gateway").open().close()  # the control: the right credentials are let in


def test_a_drifter_cannot_query_another_drifters_key(app, drifter1, upload, key):
    own, other = upload(1), upload(2)
    answered = _replies(drifter1.session, log_key("drifter-1"), own, key.encode(), WAIT_S)
    assert [r["status"] for r in answered] == ["done"]  # the control: its own key is answered
    assert _replies(drifter1.session, log_key("drifter-2"), other, key.encode(), QUIET_S) == []
    drifter1.session.put(log_key("drifter-2"), other, attachment=key.encode())  # nor a put
    drifter1.send("drifter-1", upload(3), api_key=key, timeout_s=WAIT_S)  # after the put, in order
    assert _stored(app, json.loads(other)["log_id"]) == 0


def test_a_drifter_added_with_add_user_may_query_its_own_key_only(app, secrets_dir, upload, key, tmp_path: Path):
    """One command adds a drifter's user and its access rule (``add-user.sh DIR NAME --drifter``):
    a router restarted on the files it wrote lets the new drifter's credentials query its own key
    and not another drifter's, and an existing drifter's not the new one's."""
    added = tmp_path / "secrets"
    shutil.copytree(secrets_dir, added)
    add_user(added, "drifter-7", "--drifter")
    add_user(added, "drifter-7")  # its password rotated: it stays a drifter with its rule
    assert "drifter-7" not in (secrets_dir / "router.json5").read_text()
    endpoint = f"tls/127.0.0.1:{free_port()}"
    pw = passwords(added) | {"drifter-7": (added / "drifter-7.password").read_text().strip()}

    def options(user: str) -> ZenohOptions:
        return client_options([endpoint], user=user, password=pw[user], root_ca=str(added / "ca.pem"))

    router = zenoh.open(router_config(added, endpoint))
    gateway_session = options("gateway").open()
    gw = Gateway(app.state.services, gateway_session, gateway_id=f"test-{uuid.uuid4().hex[:8]}", threads=1)
    gw.start()
    try:
        with options("drifter-7").open() as seven, options("drifter-1").open() as one:
            assert wait_for_gateway(seven, WAIT_S) == [gateway_key(gw.gateway_id)]
            own = _replies(seven, log_key("drifter-7"), upload(20), key.encode(), WAIT_S)
            assert [r["status"] for r in own] == ["done"], own  # its own key: answered by the gateway
            other = upload(21)
            assert _replies(seven, log_key("drifter-1"), other, key.encode(), QUIET_S) == []
            intruding = upload(22)
            assert wait_for_gateway(one, WAIT_S) == [gateway_key(gw.gateway_id)]
            assert _replies(one, log_key("drifter-7"), intruding, key.encode(), QUIET_S) == []
            mine = _replies(one, log_key("drifter-1"), upload(23), key.encode(), WAIT_S)
            assert [r["status"] for r in mine] == ["done"]  # the control: drifter-1 still has its own
            assert _stored(app, json.loads(other)["log_id"]) == 0
            assert _stored(app, json.loads(intruding)["log_id"]) == 0
    finally:
        gw.close()
        gateway_session.close()
        router.close()

    add_user(added, "drifter-7", "--remove")  # revoking: no user line, no rule left
    assert "drifter-7" not in (added / "router.json5").read_text() + (added / "users.txt").read_text()


def test_only_the_gateway_receives_queries_and_uploads(app, connect, drifter1, upload, key):
    """A queryable or subscriber on the log keys of any other identity gets no upload, and so no
    API key (uploads carry them as attachments)."""
    caught: queue.Queue = queue.Queue()
    rogues = []
    for user in ("drifter-2", "tracks", "nobody"):
        session = connect(user)

        def steal(query: zenoh.Query, user: str = user) -> None:
            caught.put((user, str(query.key_expr), query.attachment))
            query.reply(query.key_expr, json.dumps({"status": "rogue"}))
            query.drop()

        rogues.append(session.declare_queryable("driftloc/drifters/*/logs", steal, complete=True))
        rogues.append(session.declare_subscriber("driftloc/drifters/**", lambda s, u=user: caught.put((u, str(s.key_expr)))))
    log, put = upload(4), upload(5)
    drifter1.session.put(log_key("drifter-1"), put, attachment=key.encode())
    answered = _replies(drifter1.session, log_key("drifter-1"), log, key.encode(), WAIT_S)
    assert [r["status"] for r in answered] == ["done"], answered  # the gateway's answer only
    with pytest.raises(queue.Empty):
        pytest.fail(f"a rogue received an upload: {caught.get(timeout=QUIET_S)}")
    assert _stored(app, json.loads(log)["log_id"]) == 1
    assert _stored(app, json.loads(put)["log_id"]) == 1  # the put reached the gateway, before the query
    assert len(rogues) == 6


#: every identity of the test's users.txt but the gateway: none may publish a track
FORGERS = tuple(user for user in USERS if user != "gateway")


@pytest.mark.parametrize("forger_user", FORGERS)
def test_only_track_readers_receive_tracks_and_only_the_gateway_publishes_them(connect, gateway, forger_user):
    """A put on the tracks key by any user but the gateway reaches no track reader (a second
    session of the track reader itself included: readers may subscribe, not publish)."""
    reader_sub, tracks = _collect(connect("tracks"), "driftloc/tracks/**")
    eavesdroppers: queue.Queue = queue.Queue()
    subs = [reader_sub] + [
        connect(user).declare_subscriber("driftloc/tracks/**", lambda s, u=user: eavesdroppers.put(u))
        for user in ("drifter-1", "drifter-2", "nobody")
    ]
    forger = connect(forger_user)  # its own session: a session's own puts reach its subscribers locally
    forged = json.dumps({"drifter_id": "drifter-2", "forged": forger_user})
    forger.put(track_key("drifter-2"), forged)
    deadline = time.monotonic() + WAIT_S
    seen: list[dict] = []
    while not any(doc.get("probe") for doc in seen):  # until the reader gets the gateway's put
        assert time.monotonic() < deadline, "the track reader received nothing from the gateway"
        gateway.session.put(track_key("drifter-1"), json.dumps({"drifter_id": "drifter-1", "probe": True}))
        try:
            while True:
                seen.append(json.loads(tracks.get(timeout=0.2)[1]))
        except queue.Empty:
            pass
    forger.put(track_key("drifter-2"), forged)
    time.sleep(QUIET_S)  # the forged puts had as long as the gateway's needed, and more
    while not tracks.empty():
        seen.append(json.loads(tracks.get()[1]))
    assert not [doc for doc in seen if doc.get("forged")], f"{forger_user} published a track"
    assert eavesdroppers.empty(), f"{eavesdroppers.get()} received a track without the right"
    assert len(subs) == 4


# --------------------------------------------------------------------------------- happy path


async def test_gateway_and_drifter_with_their_credentials_work_end_to_end(client, connect, drifter1, upload, key):
    sub, tracks = _collect(connect("tracks"), "driftloc/tracks/drifter-1")
    result = drifter1.send("drifter-1", upload(6), api_key=key, timeout_s=WAIT_S, wait_s=WAIT_S)
    assert result.summary["status"] == "done" and result.summary["drifter_id"] == "drifter-1"
    key_expr, payload = tracks.get(timeout=WAIT_S)
    while json.loads(payload)["log_id"] != result.summary["log_id"]:  # earlier runs' tracks may be pending
        key_expr, payload = tracks.get(timeout=WAIT_S)
    assert json.loads(payload) == result.summary  # published by the gateway, read by the reader
    assert (await client.get(result.summary["url"])).json()["log_id"] == result.summary["log_id"]
    sub.undeclare()


def test_send_log_reads_its_secrets_from_files_or_the_environment(
    drifter1, endpoint, secrets_dir, upload, key, tmp_path: Path, capsys, monkeypatch
):
    log = tmp_path / "log.json"
    log.write_bytes(upload(7))
    key_file, password_file = tmp_path / "api-key", tmp_path / "zenoh-password"
    key_file.write_text(key + "\n")
    password_file.write_text(passwords(secrets_dir)["drifter-1"] + "\n")
    base = ["send-log", "--zenoh", endpoint, "--drifter", "drifter-1", "--zenoh-ca", str(secrets_dir / "ca.pem")]
    files = ["--api-key-file", str(key_file), "--zenoh-password-file", str(password_file)]
    assert main([*base, *files, str(log)]) == 0  # the zenoh user is the drifter id
    captured = capsys.readouterr()
    assert json.loads(captured.out)["status"] == "done" and "deprecated" not in captured.err

    log.write_bytes(upload(8))
    monkeypatch.setenv("DRIFTLOC_API_KEY", key)
    monkeypatch.setenv("DRIFTLOC_ZENOH_PASSWORD", passwords(secrets_dir)["drifter-1"])
    assert main([*base, str(log)]) == 0
    assert json.loads(capsys.readouterr().out)["status"] == "done"

    monkeypatch.delenv("DRIFTLOC_API_KEY")
    log.write_bytes(upload(9))
    assert main([*base, "--api-key", key, str(log)]) == 0  # the old flag still works, with a warning
    captured = capsys.readouterr()
    assert json.loads(captured.out)["status"] == "done"
    assert "--api-key is deprecated" in captured.err and key not in captured.err


def test_no_error_echoes_a_presented_key(drifter1, endpoint, secrets_dir, upload, key, tmp_path: Path, capsys):
    presented = f"dlk_{secrets.token_hex(6)}_{secrets.token_urlsafe(32)}"  # well-formed, unknown
    fragments = [presented[i : i + 8] for i in range(0, len(presented) - 8, 4)]

    def echoed(text: str) -> list[str]:
        return [f for f in fragments if f in text]

    for attachment in (presented, "x" * 2000 + presented):
        with pytest.raises(UploadRefused) as refused:
            drifter1.send("drifter-1", upload(10), api_key=attachment, timeout_s=WAIT_S)
        assert refused.value.status == 401 and echoed(json.dumps(refused.value.problem)) == []
    envelope = json.dumps({"api_key": presented * 40, "log": json.loads(upload(11))}).encode()
    with pytest.raises(UploadRefused) as refused:  # over the field's length limit: 422
        drifter1.send("drifter-1", envelope, timeout_s=WAIT_S)
    assert refused.value.status == 422 and echoed(json.dumps(refused.value.problem)) == []

    log = tmp_path / "log.json"
    log.write_bytes(upload(12))
    key_file = tmp_path / "api-key"
    key_file.write_text(presented)
    password_file = tmp_path / "pw"
    password_file.write_text(passwords(secrets_dir)["drifter-1"])
    base = ["send-log", "--zenoh", endpoint, "--drifter", "drifter-1", "--zenoh-ca", str(secrets_dir / "ca.pem")]
    assert main([*base, "--api-key-file", str(key_file), "--zenoh-password-file", str(password_file), str(log)]) == 1
    captured = capsys.readouterr()
    assert echoed(captured.out + captured.err) == []
    password_file.write_text(presented)  # a wrong zenoh password: the router refuses the session
    assert main([*base, "--zenoh-password-file", str(password_file), "--wait", "0.5", str(log)]) == 2
    captured = capsys.readouterr()
    assert "cannot reach" in captured.err and echoed(captured.out + captured.err) == []


def test_the_gateway_connects_with_its_settings(router, secrets_dir, endpoint, settings):
    """``DRIFTLOC_ZENOH_USER`` / ``_PASSWORD_FILE`` / ``_ROOT_CA`` (as compose sets them) open the
    gateway's session; a password file that cannot be read is named, its content never shown."""
    configured = settings.model_copy(update={
        "zenoh_mode": "client", "zenoh_connect": [endpoint], "zenoh_scouting": False, "zenoh_user": "gateway",
        "zenoh_password_file": secrets_dir / "gateway.password", "zenoh_root_ca": secrets_dir / "ca.pem",
    })
    options = zenoh_options(configured)
    assert passwords(secrets_dir)["gateway"] not in repr(options)
    options.open().close()
    with pytest.raises(zenoh.ZError):  # the control: without the password file the router refuses
        zenoh_options(configured.model_copy(update={"zenoh_user": None, "zenoh_password_file": None})).open()
    missing = secrets_dir / "no-such.password"
    with pytest.raises(ValueError, match="no-such.password"):
        zenoh_options(configured.model_copy(update={"zenoh_password_file": missing}))

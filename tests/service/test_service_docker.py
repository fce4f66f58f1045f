"""The docker files are right without a Docker engine: every command docker/compose.yaml and
docker/Dockerfile run is a real ``driftloc-service`` subcommand (parsed by the real parser), every
``DRIFTLOC_*`` variable is a setting (and its value valid), the services they name exist, and the
image's healthcheck asks a real endpoint; list settings (endpoints, depths) read commas or JSON."""

from __future__ import annotations

import ipaddress
import json
import re
import shlex
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import pytest
import yaml
from sqlalchemy import make_url

from service.cli.main import build_parser
from service.settings import Settings

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = ROOT / "docker" / "compose.yaml"
REPLICAS = ROOT / "docker" / "compose.replicas.yaml"
NGINX = ROOT / "docker" / "nginx.conf"
DOCKERFILE = ROOT / "docker" / "Dockerfile"


@pytest.fixture(scope="module")
def compose() -> dict[str, Any]:
    return yaml.safe_load(COMPOSE.read_text())


@pytest.fixture(scope="module")
def replicas() -> dict[str, Any]:
    return yaml.safe_load(REPLICAS.read_text())


def dockerfile_instructions() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) with continuation lines joined and comments dropped."""
    text = re.sub(r"\\\n", " ", DOCKERFILE.read_text())
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            word, _, rest = line.partition(" ")
            out.append((word.upper(), rest.strip()))
    return out


def parse_command(argv: list[str]) -> Any:
    """The real CLI's parse of ``argv`` (``driftloc-service ...``), failing the test if refused."""
    assert argv[0] == "driftloc-service", argv
    try:
        args = build_parser().parse_args(argv[1:])
    except SystemExit as exc:  # argparse refuses: unknown subcommand or option
        pytest.fail(f"`{shlex.join(argv)}` is not a valid driftloc-service command ({exc})")
    assert callable(args.func)
    return args


def test_compose_has_the_services_of_the_deployment(compose):
    services = compose["services"]
    assert {"api", "worker", "gateway", "postgres", "zenoh"} <= set(services)
    assert services["postgres"]["image"] == "postgres:15"
    assert "pg_isready" in " ".join(services["postgres"]["healthcheck"]["test"])
    assert services["zenoh"]["image"].startswith("eclipse/zenoh")


def test_every_compose_command_is_a_driftloc_service_subcommand(compose):
    commands = {
        name: svc["command"] for name, svc in compose["services"].items()
        if "command" in svc and svc.get("image", "").startswith("driftloc")
    }
    assert {"api", "worker", "gateway", "migrate", "watcher", "forwarder"} <= set(commands)
    parsed = {name: parse_command(argv) for name, argv in commands.items()}
    assert parsed["api"].command == "serve" and parsed["worker"].command == "worker"
    assert parsed["gateway"].command == "gateway" and parsed["forwarder"].command == "forward"
    assert parsed["watcher"].command == "rebuild" and parsed["watcher"].watch == "/data/forecasts"
    assert parsed["watcher"].every == 3600.0


def test_compose_environment_is_real_settings_pointing_at_real_services(compose, monkeypatch):
    services = compose["services"]
    for name, svc in services.items():
        env = svc.get("environment") or {}
        for key in env:
            if key.startswith("DRIFTLOC_"):
                assert key.removeprefix("DRIFTLOC_").lower() in Settings.model_fields, f"{name}: {key} is no setting"
        # a variable without a value is passed on from the shell running compose (none set here)
        driftloc_env = {k: str(v) for k, v in env.items() if k.startswith("DRIFTLOC_") and v is not None}
        if not driftloc_env:
            continue
        for key, value in driftloc_env.items():
            monkeypatch.setenv(key, value)
        settings = Settings(_env_file=None)  # every value valid
        for key in driftloc_env:
            monkeypatch.delenv(key)
        assert make_url(settings.database_url).host == "postgres"
        for endpoint in settings.zenoh_connect:
            host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
            assert host in services and f"{port}:{port}" in services[host]["ports"]
        for dep in svc.get("depends_on", {}):
            assert dep in services, f"{name} depends on unknown service {dep}"
        for volume in svc.get("volumes", []):
            source = volume.split(":")[0]
            if not source.startswith(("/", ".", "$")):
                assert source in compose["volumes"], f"{name}: undeclared volume {source}"


def _mount(volume: str) -> tuple[str, str]:
    """(source, target) of a short-syntax volume (the source may be ``${VAR:-default}``)."""
    parts = volume.rsplit(":", 2)
    if len(parts) == 3 and parts[2] in ("ro", "rw") and not parts[0].endswith("${"):
        return parts[0], parts[1]
    source, target = volume.rsplit(":", 1)
    return source, target


def test_compose_runs_the_secured_router_and_the_gateway_connects_with_credentials(compose):
    """zenohd gets the router.json5 that docker/zenoh/add-user.sh writes into the secrets
    directory from docker/zenoh/router.json5 (TLS only, authentication, access rules, one per
    drifter; tested with a router in test_service_zenoh_security), not its open default; the
    gateway connects over TLS as the ``gateway`` user with the files mounted where its settings
    point."""
    router = compose["services"]["zenoh"]
    config = router["command"][router["command"].index("-c") + 1]
    mounts = dict(reversed(_mount(v)) for v in router["volumes"])
    assert config == "/zenoh/secrets/router.json5"  # add-user.sh's output, in the secrets mount
    assert mounts["/zenoh/secrets"] == "${DRIFTLOC_ZENOH_SECRETS:-./zenoh/secrets}"
    assert 'template=${DRIFTLOC_ZENOH_TEMPLATE:-$(dirname "$0")/router.json5}' in (
        ROOT / "docker" / "zenoh" / "add-user.sh"
    ).read_text()  # ... rendered from the shipped template
    shipped = (ROOT / "docker" / "zenoh" / "router.json5").read_text()
    secret_dirs = {p.rsplit("/", 1)[0] for p in re.findall(r'"(/zenoh/secrets/[^"]+)"', shipped)}
    assert secret_dirs == {"/zenoh/secrets"} and "/zenoh/secrets" in mounts  # the operator's files

    gateway = compose["services"]["gateway"]
    env = gateway["environment"]
    assert all(e.startswith("tls/") for e in env["DRIFTLOC_ZENOH_CONNECT"].split(","))
    assert env["DRIFTLOC_ZENOH_USER"] == "gateway" and "DRIFTLOC_ZENOH_PASSWORD" not in env
    gateway_mounts = {_mount(v)[1] for v in gateway["volumes"]}
    assert {env["DRIFTLOC_ZENOH_PASSWORD_FILE"], env["DRIFTLOC_ZENOH_ROOT_CA"]} <= gateway_mounts


def test_compose_builds_the_dockerfile_from_the_repository_root(compose):
    for name, svc in compose["services"].items():
        if "build" in svc:
            context = (COMPOSE.parent / svc["build"]["context"]).resolve()
            assert context == ROOT and (context / svc["build"]["dockerfile"]) == DOCKERFILE, name


def test_dockerfile_runs_real_things_as_a_non_root_user():
    instructions = dockerfile_instructions()
    words = [w for w, _ in instructions]
    (base,) = [a for w, a in instructions if w == "FROM"]
    assert base == "python:3.11-slim"
    (user,) = [a for w, a in instructions if w == "USER"]
    assert user.split(":")[0] not in ("root", "0")
    assert words.index("USER") > max(i for i, w in enumerate(words) if w == "RUN")  # installs as root
    assert any(w == "RUN" and "pip install" in a and ".[service]" in a for w, a in instructions)
    for w, a in instructions:
        if w == "COPY":
            *sources, _ = a.split()
            for source in sources:
                assert (ROOT / source).exists(), f"COPY {source}: not in the repository"

    (cmd,) = [json.loads(a) for w, a in instructions if w == "CMD"]
    args = parse_command(cmd)
    assert args.command == "serve" and args.host == "0.0.0.0"


def test_dockerfile_healthcheck_asks_healthz_of_the_served_port(app):
    instructions = dockerfile_instructions()
    (health,) = [a for w, a in instructions if w == "HEALTHCHECK"]
    argv = json.loads(health[health.index("CMD") + 3 :].strip())
    assert argv[:2] == ["python", "-c"]
    compile(argv[2], "<healthcheck>", "exec")  # valid Python, stdlib only
    assert re.findall(r"^import ([\w., ]+)", argv[2]) == ["urllib.request, sys"]
    url = urlparse(re.search(r"'(http://[^']+)'", argv[2]).group(1))
    (cmd,) = [json.loads(a) for w, a in instructions if w == "CMD"]
    assert url.port == parse_command(cmd).port
    assert "get" in app.openapi()["paths"][url.path]


@pytest.mark.parametrize(
    ("value", "expected"),
    [
        ("tcp/a:7447", ["tcp/a:7447"]),
        ("tcp/a:7447, tcp/b:7447", ["tcp/a:7447", "tcp/b:7447"]),
        ('["tcp/a:7447"]', ["tcp/a:7447"]),
        ("", []),
    ],
)
def test_list_settings_read_commas_or_json(monkeypatch, value, expected):
    monkeypatch.setenv("DRIFTLOC_ZENOH_CONNECT", value)
    monkeypatch.setenv("DRIFTLOC_REBUILD_DEPTHS", "10, 50")
    settings = Settings(_env_file=None)
    assert settings.zenoh_connect == expected and settings.rebuild_depths == [10.0, 50.0]


def test_the_api_is_published_through_the_proxy_it_trusts_only(compose):
    """nginx is the one HTTP door, at a fixed address in a fixed subnet, and that address is the
    only one whose X-Forwarded-For uvicorn trusts (``FORWARDED_ALLOW_IPS``): the failure limiter
    counts each client at its own address (test_service_proxy.py runs this through nginx)."""
    services = compose["services"]
    api, proxy = services["api"], services["proxy"]
    assert "ports" not in api  # replicas would clash on a published port; the proxy has it
    assert proxy["image"].startswith("nginx:") and proxy["ports"] == ["8000:8000"]
    (mount,) = proxy["volumes"]
    source, target, _ = mount.split(":")
    assert (COMPOSE.parent / source).resolve() == NGINX and target.startswith("/etc/nginx/conf.d/")
    address = proxy["networks"]["default"]["ipv4_address"]
    (subnet,) = [c["subnet"] for c in compose["networks"]["default"]["ipam"]["config"]]
    assert ipaddress.ip_address(address) in ipaddress.ip_network(subnet)
    assert api["environment"]["FORWARDED_ALLOW_IPS"] == address
    assert api["environment"]["DRIFTLOC_DATABASE_URL"] == compose["x-driftloc"]["environment"]["DRIFTLOC_DATABASE_URL"]


def test_the_replicas_override_only_runs_more_api_replicas(compose, replicas):
    assert replicas["services"] == {"api": {"deploy": {"replicas": 3}}}
    assert "api" in compose["services"]["proxy"]["depends_on"]


def test_nginx_spreads_requests_over_the_api_service_at_the_port_it_serves(compose):
    conf = NGINX.read_text()
    upstream = re.search(r"upstream (\w+) \{(.*?)\}", conf, re.S)
    assert upstream is not None
    name, body = upstream.groups()
    assert "least_conn;" in body
    (server,) = re.findall(r"^\s*server ([\w.-]+):(\d+)", body, re.M)
    serve = parse_command(compose["services"]["api"]["command"])
    assert server == ("api", str(serve.port)) and serve.host == "0.0.0.0"
    assert re.search(rf"proxy_pass http://{name};", conf)
    assert re.search(r"^\s*listen 8000;", conf, re.M)
    limit = re.search(r"client_max_body_size (\d+)m;", conf)
    assert limit is not None and int(limit.group(1)) * 2**20 >= Settings(_env_file=None).max_body_bytes


def test_the_forwarder_passes_every_forwarding_setting_on_from_the_shell(compose):
    """Its destinations are not in the file (no secrets committed, no env file to require): each
    ``DRIFTLOC_FORWARD_*`` setting is listed without a value, so compose passes it on when set."""
    env = compose["services"]["forwarder"]["environment"]
    forwarding = {f"DRIFTLOC_{name.upper()}" for name in Settings.model_fields if name.startswith("forward_")}
    assert forwarding and forwarding <= set(env)
    assert all(env[key] is None for key in forwarding)

"""Run Debian's nginx on loopback in front of a local service, with the proxy settings of the
shipped docker/nginx.conf (for the tests that need a real reverse proxy; not part of serving)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx

from tests.support.localserver import free_port

SHIPPED = Path(__file__).resolve().parents[2] / "docker" / "nginx.conf"


def nginx_binary() -> str | None:
    """The nginx executable (Debian installs it in /usr/sbin, not always on PATH), or ``None``."""
    return shutil.which("nginx") or shutil.which("nginx", path="/usr/sbin:/usr/local/sbin")


def loopback_config(upstream: str, port: int, bind: str, prefix: Path) -> str:
    """docker/nginx.conf made to run unprivileged on loopback: listening on 127.0.0.1:``port``,
    proxying to ``upstream`` (``HOST:PORT``) from the source address ``bind``, its files under
    ``prefix``; every ``proxy_*`` line of the shipped server block kept as it is."""
    shipped = SHIPPED.read_text()
    server = re.sub(r"server api:8000[^;]*;", f"server {upstream};", shipped)
    server = re.sub(r"listen 8000;", f"listen 127.0.0.1:{port};", server)
    server = server.replace("location / {", f"location / {{\n        proxy_bind {bind};", 1)
    if server == shipped or f"proxy_bind {bind}" not in server or upstream not in server:
        raise ValueError("docker/nginx.conf no longer has the lines this test rewrites")
    return f"""daemon off;
master_process off;
worker_processes 1;
pid {prefix}/nginx.pid;
error_log {prefix}/error.log warn;
events {{ worker_connections 256; }}
http {{
    access_log off;
    client_body_temp_path {prefix}/body;
    proxy_temp_path {prefix}/proxy;
    fastcgi_temp_path {prefix}/fastcgi;
    uwsgi_temp_path {prefix}/uwsgi;
    scgi_temp_path {prefix}/scgi;
{server}
}}
"""


@contextmanager
def running_nginx(upstream: str, *, bind: str = "127.0.0.1", timeout_s: float = 20.0) -> Iterator[str]:
    """nginx on a free loopback port in front of ``upstream``, connecting to it from ``bind``;
    yields its base URL once it answers, and stops it afterwards."""
    binary = nginx_binary()
    if binary is None:
        raise FileNotFoundError("nginx is not installed (apt-get install nginx-light)")
    prefix = Path(tempfile.mkdtemp(prefix="driftloc-nginx-"))
    port = free_port()
    conf = prefix / "nginx.conf"
    conf.write_text(loopback_config(upstream, port, bind, prefix))
    proc = subprocess.Popen([binary, "-p", str(prefix), "-c", str(conf), "-e", str(prefix / "error.log")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=dict(os.environ))
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + timeout_s
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"nginx exited with {proc.returncode}: {proc.stderr.read().decode(errors='replace')}")
            try:
                httpx.get(f"{base}/healthz", timeout=2.0)
                break
            except httpx.HTTPError:
                if time.monotonic() > deadline:
                    raise TimeoutError(f"nginx did not answer within {timeout_s:g} s") from None
                time.sleep(0.1)
        yield base
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        shutil.rmtree(prefix, ignore_errors=True)

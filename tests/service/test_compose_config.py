"""docker/compose.yaml, alone and with the replicas override docker/compose.replicas.yaml,
passes ``docker-compose config`` (Debian's docker-compose 1.29, which needs no engine; ``.ci/run``
installs it and fails without it), and that check does catch a fault (a file Compose 1.29
refuses: the top-level ``name:`` it does not know, the ``!reset`` tag of Compose v2), so a tool
that accepts anything cannot pass. Skips, saying so, where the tool is not installed, except in
CI (``CI`` set), where it fails."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from tests.support.tools import required

DOCKER = Path(__file__).resolve().parents[2] / "docker"
COMPOSE = DOCKER / "compose.yaml"
REPLICAS = DOCKER / "compose.replicas.yaml"


def _config(*paths: Path) -> subprocess.CompletedProcess[str]:
    tool = required(shutil.which("docker-compose"), "docker-compose", "docker-compose")
    files = [arg for path in paths for arg in ("-f", str(path))]
    return subprocess.run(
        [tool, *files, "config", "-q"], capture_output=True, text=True, timeout=120, cwd=paths[0].parent
    )


def test_docker_compose_accepts_the_compose_file():
    done = _config(COMPOSE)
    assert done.returncode == 0, done.stdout + done.stderr


def test_docker_compose_accepts_the_replicas_override():
    done = _config(COMPOSE, REPLICAS)
    assert done.returncode == 0, done.stdout + done.stderr


def test_docker_compose_config_refuses_a_top_level_name(tmp_path: Path):
    """The fault this file had: Compose v2's ``name:``, unknown to 1.29."""
    broken = tmp_path / "docker" / "compose.yaml"
    broken.parent.mkdir()
    broken.write_text("name: driftloc\n" + COMPOSE.read_text())
    done = _config(broken)
    assert done.returncode != 0
    assert "name" in done.stderr, done.stderr


def test_docker_compose_config_refuses_compose_v2_reset(tmp_path: Path):
    """The fault the replicas override had: ``!reset`` (Compose v2 only) clearing a value."""
    base = tmp_path / "docker" / "compose.yaml"
    base.parent.mkdir()
    base.write_text(COMPOSE.read_text())
    override = base.parent / "compose.replicas.yaml"
    override.write_text(REPLICAS.read_text() + "    ports: !reset []\n")
    done = _config(base, override)
    assert done.returncode != 0
    assert "!reset" in done.stderr, done.stderr

"""Tools a test needs from the machine (Debian packages ``.ci/run`` installs): a test without one
skips on a developer's machine and fails in CI (``CI`` set), so CI cannot go green without it."""

from __future__ import annotations

import os

import pytest


def required(path: str | None, what: str, package: str) -> str:
    """``path`` (a tool found on this machine); without one skip, or fail under ``CI``."""
    if path:
        return path
    message = f"{what} is not installed (apt-get install {package}; .ci/run does)"
    if os.environ.get("CI"):
        pytest.fail(f"{message}: CI must run this check")
    pytest.skip(message)

"""Hypothesis profiles of the suite, chosen by ``HYPOTHESIS_PROFILE`` (loaded by tests/conftest.py):

* ``ci`` (the default): each property test runs half its budget of examples (at least 10), the
  same ones every run (``derandomize``: no example database, a failure reproduces on any
  machine); the README's test command and ``.ci/run`` use it;
* ``thorough``: ten times the budget, random draws, failures kept in the example database
  (``.hypothesis/``) and tried first next time: for a nightly-size run or before a release.

A test states its budget with :func:`examples` (``@settings(max_examples=examples(60))``);
cases that once failed are pinned with ``@example`` and run under every profile.
"""

from __future__ import annotations

import os

from hypothesis import settings

PROFILE_ENV = "HYPOTHESIS_PROFILE"
#: examples run per example of a test's budget, by profile
SCALE = {"ci": 0.5, "thorough": 10.0}
#: the fewest examples a property test runs
MIN_EXAMPLES = 10

settings.register_profile("ci", max_examples=50, deadline=None, derandomize=True, database=None, print_blob=True)
settings.register_profile("thorough", max_examples=1000, deadline=None, print_blob=True)


def profile() -> str:
    """The selected profile's name (``ci`` unless ``HYPOTHESIS_PROFILE`` names another)."""
    name = os.environ.get(PROFILE_ENV, "ci")
    if name not in SCALE:
        raise ValueError(f"{PROFILE_ENV}={name!r}: the profiles are {', '.join(SCALE)}")
    return name


def examples(budget: int) -> int:
    """The examples a property test with ``budget`` runs under the selected profile."""
    return max(MIN_EXAMPLES, round(budget * SCALE[profile()]))


def load() -> None:
    """Make the selected profile Hypothesis's default."""
    settings.load_profile(profile())

"""Property-based API tests against the committed OpenAPI document (schemathesis): no server
errors and no response the document does not describe, authenticated with an admin key (so every
operation is reached; roles are tested in test_service_auth). ``DRIFTLOC_FUZZ_EXAMPLES`` sets the
examples per operation (default: a budget of 30 under the Hypothesis profile, 15 with ``ci``, 300
with ``thorough``; see tests/support/hypothesis_profiles.py); thousands of cases in a nightly-size
run (e.g. ``DRIFTLOC_FUZZ_EXAMPLES=100``: 100 per operation, 1,700 in all)."""

from __future__ import annotations

import json
import os
from typing import Any

import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.specs.openapi.checks import positive_data_acceptance

from service.api.openapi import SPEC_PATH
from tests.support.hypothesis_profiles import examples


class _AppOfTheSession:
    """The session's app, known only once its fixture ran: schemathesis binds the app to each
    operation when the tests are collected (the checks' own requests, e.g. ignored_auth's repeat
    without the key and with a wrong one, go there too)."""

    target: Any = None

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        await self.target(scope, receive, send)


APP = _AppOfTheSession()
schema = schemathesis.openapi.from_dict(json.loads(SPEC_PATH.read_text()))
schema.app = APP


@schema.auth()
class AdminKey:
    """Every case carries the admin key, except a negative case whose point is a missing or
    broken Authorization header (schemathesis then leaves it as generated)."""

    key: str = ""

    def get(self, case: Any, ctx: Any) -> str:
        return self.key

    def set(self, case: Any, data: str, ctx: Any) -> None:
        case.headers = {**(case.headers or {}), "Authorization": f"Bearer {data}"}


#: operations whose well-formed requests may still be refused with a documented 422 by design:
#: a log no model matches (or that starts on land), a path that is not a model artifact or
#: holds no forecast
DOMAIN_422 = {
    "POST /drifters/{drifter_id}/logs", "POST /models", "POST /models/rebuild",
    "POST /rejected-logs/{rejected_id}/reprocess",  # a rejected log refused again (or unmatched)
}


def refusable(case) -> bool:
    """A schema-valid request the API may refuse: a domain 422, or a pagination cursor the
    service never issued (cursors are opaque: no schema can tell a valid one)."""
    return case.operation.label in DOMAIN_422 or "cursor" in (case.query or {})


EXAMPLES = int(os.environ.get("DRIFTLOC_FUZZ_EXAMPLES", examples(30)))


@schema.parametrize()
@settings(
    max_examples=EXAMPLES, deadline=None, derandomize=True, database=None, suppress_health_check=list(HealthCheck)
)
def test_api_conforms_to_its_spec(case, served):
    excluded = [positive_data_acceptance] if refusable(case) else []
    case.call_and_validate(excluded_checks=excluded)


@pytest.fixture(scope="module")
def served(app, api_keys) -> None:
    APP.target = app
    AdminKey.key = api_keys["admin"]

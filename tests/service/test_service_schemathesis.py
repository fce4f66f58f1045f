"""Property-based API tests against the committed OpenAPI document (schemathesis): no server
errors and no response the document does not describe, for a bounded number of examples."""

from __future__ import annotations

import json

import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.specs.openapi.checks import positive_data_acceptance

from service.openapi import SPEC_PATH

schema = schemathesis.openapi.from_dict(json.loads(SPEC_PATH.read_text()))

#: operations whose well-formed requests may still be refused with a documented 422 by design:
#: a log no model matches (or that starts on land), a path that is not a model artifact or
#: holds no forecast
DOMAIN_422 = {"POST /drifters/{drifter_id}/logs", "POST /models", "POST /models/rebuild"}


def refusable(case) -> bool:
    """A schema-valid request the API may refuse: a domain 422, or a pagination cursor the
    service never issued (cursors are opaque: no schema can tell a valid one)."""
    return case.operation.label in DOMAIN_422 or "cursor" in (case.query or {})


@schema.parametrize()
@settings(max_examples=30, deadline=None, derandomize=True, database=None,
          suppress_health_check=list(HealthCheck))
def test_api_conforms_to_its_spec(case, app):
    excluded = [positive_data_acceptance] if refusable(case) else []
    case.call_and_validate(app=app, excluded_checks=excluded)

"""Property-based fuzzing of the upload parser (hypothesis): whatever bytes arrive, the parser
returns a log or raises the one validation problem (422 with the fields named), never anything
else; valid logs parse to themselves. ``DRIFTLOC_FUZZ_EXAMPLES`` sets the examples per property
(default: a budget of 300 under the Hypothesis profile, 150 with ``ci``, 3,000 with ``thorough``;
see tests/support/hypothesis_profiles.py)."""

from __future__ import annotations

import json
import math
import os
from datetime import UTC, datetime

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from driftloc.compass import SYMBOLS
from driftloc.log import CompassLog
from service.errors import InvalidRequest
from service.ingest.parse import parse_upload
from service.problems import problem_for
from tests.support.hypothesis_profiles import examples

EXAMPLES = int(os.environ.get("DRIFTLOC_FUZZ_EXAMPLES", examples(300)))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])
MAX_STEPS = 500

json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(10**20), 10**20)
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=10), inner, max_size=5),
    max_leaves=20,
)
symbols = st.sampled_from([*SYMBOLS, *(s.lower() for s in SYMBOLS)])
fixes = st.fixed_dictionaries(
    {"lat": st.floats(-90, 90, allow_nan=False), "lon": st.floats(-180, 180, allow_nan=False)}
)
valid_logs = st.fixed_dictionaries(
    {
        "log_id": st.from_regex(r"\A[A-Za-z0-9][A-Za-z0-9._-]{0,40}\Z"),
        "depth_m": st.floats(0, 11_000, allow_nan=False),
        "start_time": st.datetimes(datetime(1990, 1, 1), datetime(2030, 1, 1), timezones=st.just(UTC)).map(
            lambda t: t.isoformat()
        ),
        "interval_s": st.floats(1, 86_400, allow_nan=False),
        "start": fixes,
        "compass": st.one_of(
            st.lists(symbols, min_size=1, max_size=MAX_STEPS),
            st.lists(symbols, min_size=1, max_size=MAX_STEPS).map(" ".join),
        ),
    },
    optional={"end": fixes},
)
#: a valid log with one field replaced by anything, removed, or one field added
mutated_logs = st.tuples(
    valid_logs,
    st.sampled_from(["log_id", "depth_m", "start_time", "interval_s", "start", "compass", "end", "x"]),
    st.one_of(st.just(None), json_values),
    st.booleans(),
).map(lambda t: {k: v for k, v in {**t[0], t[1]: t[2]}.items() if not (t[3] and k == t[1])})
#: non-finite numbers and huge ones, as JSON text the standard library writes (NaN, Infinity, 1e999)
special_numbers = st.sampled_from(["NaN", "Infinity", "-Infinity", "1e999", "-1e999", "1e-400", "1" * 400])


def parses_or_refuses(raw: bytes) -> CompassLog | None:
    """The parser's only outcomes: a log, or InvalidRequest mapping to a 422 listing fields."""
    try:
        return parse_upload(raw, MAX_STEPS)
    except InvalidRequest as exc:
        problem, _ = problem_for(exc)
        assert problem.status == 422 and problem.errors, problem
        json.dumps(problem.model_dump(mode="json"))  # serializable, whatever the input
        return None


@FUZZ
@given(st.binary(max_size=2_000))
def test_arbitrary_bytes(raw):
    parses_or_refuses(raw)


@FUZZ
@given(json_values)
def test_arbitrary_json(value):
    parses_or_refuses(json.dumps(value).encode())


@FUZZ
@given(mutated_logs)
def test_logs_with_a_field_changed_removed_or_added(doc):
    parses_or_refuses(json.dumps(doc).encode())


@FUZZ
@given(valid_logs, st.sampled_from(["depth_m", "interval_s", "lat", "lon"]), special_numbers)
def test_non_finite_or_huge_numbers(doc, field, token):
    text = json.dumps(doc)
    target = doc["start"][field] if field in ("lat", "lon") else doc[field]
    text = text.replace(f'"{field}": {json.dumps(target)}', f'"{field}": {token}', 1)
    log = parses_or_refuses(text.encode())
    if log is not None:  # only a finite value in range can get through
        value = getattr(log.start, field) if field in ("lat", "lon") else getattr(log, field)
        assert math.isfinite(value)


@FUZZ
@given(valid_logs)
def test_valid_logs_parse_to_themselves(doc):
    log = parses_or_refuses(json.dumps(doc).encode())
    assert log is not None
    compass = doc["compass"].split() if isinstance(doc["compass"], str) else doc["compass"]
    assert [s.lower() for s in compass] == [s.lower() for s in log.compass]
    assert log.n_steps == len(compass) and log.start_time.tzinfo is not None
    assert parse_upload(log.model_dump_json().encode(), MAX_STEPS) == log  # the canonical form round-trips

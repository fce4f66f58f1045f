"""The CompassLog contract: parsing, validation messages, times and files."""

from __future__ import annotations

import json
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from driftloc.compass import SYMBOLS
from driftloc.errors import LogError
from driftloc.log import MAX_STEPS, CompassLog, compass_json_schema, load_log, parse_log, parse_log_json
from tests.support.hypothesis_profiles import examples

EXAMPLE: dict[str, Any] = {
    "log_id": "dive-0017",
    "depth_m": 10,
    "start_time": "2011-07-03T06:00:00Z",
    "interval_s": 3600,
    "start": {"lat": 33.61, "lon": -118.02},
    "end": {"lat": 33.55, "lon": -117.91},
    "compass": ["NE", "NE", "E", "idle", "SE"],
}


def with_(**changes: Any) -> dict[str, Any]:
    d = json.loads(json.dumps(EXAMPLE))
    d.update(changes)
    return d


def test_example_parses() -> None:
    log = CompassLog.model_validate(EXAMPLE)
    assert log.log_id == "dive-0017" and log.n_steps == 5
    assert log.start_time == datetime(2011, 7, 3, 6, tzinfo=UTC)
    assert log.end is not None and log.end.lon == -117.91
    obs = log.observations
    assert obs.dtype == np.int8
    np.testing.assert_array_equal(obs, [1, 1, 2, 8, 3])


def test_times_are_t_plus_one_points() -> None:
    log = parse_log(EXAMPLE)
    t = log.times
    assert t.shape == (6,)
    assert t[0] == np.datetime64("2011-07-03T06:00:00")
    assert t[-1] == np.datetime64("2011-07-03T11:00:00")
    assert np.all(np.diff(t) == np.timedelta64(3600, "s"))


def test_fractional_interval_times() -> None:
    t = parse_log(with_(interval_s=0.5)).times
    assert t[-1] - t[0] == np.timedelta64(2500, "ms")


def test_compass_as_one_string_and_case() -> None:
    log = parse_log(with_(compass="ne NE e IDLE se"))
    assert log.compass == ("NE", "NE", "E", "idle", "SE")


def test_end_is_optional() -> None:
    d = with_()
    del d["end"]
    assert parse_log(d).end is None


def test_json_round_trip() -> None:
    log = parse_log(EXAMPLE)
    again = parse_log_json(log.model_dump_json())
    assert again == log
    dumped = json.loads(log.model_dump_json())
    assert dumped["start_time"] == "2011-07-03T06:00:00Z"
    assert dumped["compass"] == EXAMPLE["compass"]


def test_naive_time_is_utc_and_offsets_convert() -> None:
    assert parse_log(with_(start_time="2011-07-03T06:00:00")).start_time == datetime(2011, 7, 3, 6, tzinfo=UTC)
    log = parse_log(with_(start_time="2011-07-03T08:00:00+02:00"))
    assert log.start_time == datetime(2011, 7, 3, 6, tzinfo=UTC)
    assert log.start_time.utcoffset().total_seconds() == 0  # type: ignore[union-attr]
    assert log.times[0] == np.datetime64("2011-07-03T06:00:00")


@pytest.mark.parametrize(
    ("changes", "pattern"),
    [
        ({"compass": ["N", "E", "NNE"]}, r"compass\[2\].*'NNE'"),
        ({"compass": "N E up"}, r"compass\[2\].*'up'"),
        ({"compass": []}, "empty"),
        ({"compass": ""}, "empty"),
        ({"compass": 5}, "list of symbols"),
        ({"start": {"lat": 91.0, "lon": 0.0}}, r"start\.lat"),
        ({"start": {"lat": 0.0, "lon": -181.0}}, r"start\.lon"),
        ({"end": {"lat": -90.5, "lon": 0.0}}, r"end\.lat"),
        ({"start": {"lat": float("nan"), "lon": 0.0}}, r"start\.lat.*finite"),
        ({"interval_s": float("inf")}, r"interval_s.*finite"),
        ({"interval_s": 0}, r"interval_s.*greater than 0"),
        ({"interval_s": -60}, r"interval_s"),
        ({"depth_m": -1}, r"depth_m.*greater than or equal to 0"),
        ({"depth_m": float("nan")}, r"depth_m"),
        ({"log_id": ""}, r"log_id"),
        ({"log_id": "x" * 129}, r"log_id.*at most 128"),
        ({"log_id": "../etc/passwd"}, r"log_id.*pattern"),
        ({"log_id": "dive 17"}, r"log_id.*pattern"),
        ({"log_id": "-dive"}, r"log_id.*pattern"),
        ({"start_time": "yesterday"}, r"start_time"),
        ({"surprise": 1}, r"surprise.*not permitted"),
    ],
)
def test_validation_messages(changes: dict[str, Any], pattern: str) -> None:
    with pytest.raises(LogError, match=pattern):
        parse_log(with_(**changes))
    with pytest.raises(ValidationError):
        CompassLog.model_validate(with_(**changes))


def test_missing_field() -> None:
    d = with_()
    del d["start"]
    with pytest.raises(LogError, match=r"start: Field required"):
        parse_log(d)


def test_log_id_limits() -> None:
    assert parse_log(with_(log_id="x" * 128)).log_id == "x" * 128
    assert parse_log(with_(log_id="A1.b_c-2")).log_id == "A1.b_c-2"


def test_max_steps_default_and_configurable() -> None:
    assert MAX_STEPS == 100_000
    ok = parse_log(with_(compass=["N"] * MAX_STEPS))
    assert ok.n_steps == MAX_STEPS
    with pytest.raises(LogError, match=f"{MAX_STEPS + 1} readings, more than the maximum"):
        parse_log(with_(compass=["N"] * (MAX_STEPS + 1)))
    with pytest.raises(LogError, match="6 readings, more than the maximum of 5"):
        parse_log(with_(compass=["N"] * 6), max_steps=5)
    assert parse_log(with_(compass=["N"] * 5), max_steps=5).n_steps == 5
    with pytest.raises(ValidationError, match="maximum of 3"):
        CompassLog.model_validate(EXAMPLE, context={"max_steps": 3})
    # an already validated log is re-checked against a smaller limit
    with pytest.raises(LogError, match="maximum of 2"):
        parse_log(parse_log(EXAMPLE), max_steps=2)


def test_log_is_immutable() -> None:
    log = parse_log(EXAMPLE)
    with pytest.raises(ValidationError):
        log.depth_m = 3.0  # type: ignore[misc]


def test_load_log_names_the_file(tmp_path: Path) -> None:
    good = tmp_path / "good.json"
    good.write_text(json.dumps(EXAMPLE))
    assert load_log(good).log_id == "dive-0017"

    with pytest.raises(LogError, match="missing.json: cannot read"):
        load_log(tmp_path / "missing.json")
    broken = tmp_path / "broken.json"
    broken.write_text('{"log_id": ')
    with pytest.raises(LogError, match="broken.json: not valid JSON"):
        load_log(broken)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(with_(compass=["N", "X"])))
    with pytest.raises(LogError, match=r"bad.json: invalid compass log: compass: compass\[1\]"):
        load_log(bad)
    binary = tmp_path / "binary.json"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(LogError, match="binary.json"):
        load_log(binary)


finite_lat = st.floats(-90, 90, allow_nan=False)
finite_lon = st.floats(-180, 180, allow_nan=False)


@settings(max_examples=examples(50), deadline=None)
@given(
    log_id=st.from_regex(r"\A[A-Za-z0-9][A-Za-z0-9._-]{0,20}\Z"),
    depth=st.floats(0, 5000, allow_nan=False),
    interval=st.floats(1, 86400, allow_nan=False),
    lat=finite_lat,
    lon=finite_lon,
    compass=st.lists(st.sampled_from(SYMBOLS), min_size=1, max_size=50),
    as_string=st.booleans(),
)
def test_valid_logs_round_trip(
    log_id: str, depth: float, interval: float, lat: float, lon: float, compass: list[str], as_string: bool
) -> None:
    d = {
        "log_id": log_id,
        "depth_m": depth,
        "start_time": "2020-01-01T00:00:00Z",
        "interval_s": interval,
        "start": {"lat": lat, "lon": lon},
        "compass": " ".join(compass) if as_string else compass,
    }
    log = parse_log(d)
    assert log.compass == tuple(compass)
    assert log.times.size == len(compass) + 1
    np.testing.assert_array_equal(log.observations, [SYMBOLS.index(c) for c in compass])
    assert parse_log_json(log.model_dump_json()) == log


# ---------------------------------------------------------------------------------------------
# start_time: ISO 8601 only; the last position must exist (year <= 9999)
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("value", [1309672800, 1309672800.5, "1309672800", " 1309672800", "1.3e9", "2011", 0, -1])
def test_start_time_refuses_unix_times(value: Any) -> None:
    with pytest.raises(LogError, match=r"start_time: must be an ISO 8601 date-time"):
        parse_log(with_(start_time=value))
    with pytest.raises(ValidationError, match="ISO 8601"):
        CompassLog.model_validate_json(json.dumps(with_(start_time=value)))


@pytest.mark.parametrize(
    ("value", "expected"),
    [
        ("2011-07-03T06:00:00Z", datetime(2011, 7, 3, 6, tzinfo=UTC)),
        ("2011-07-03T06:00:00.250+00:00", datetime(2011, 7, 3, 6, 0, 0, 250_000, tzinfo=UTC)),
        ("2011-07-03 08:00:00+02:00", datetime(2011, 7, 3, 6, tzinfo=UTC)),
        ("2011-07-03T06:00", datetime(2011, 7, 3, 6, tzinfo=UTC)),
        ("2011-07-03", datetime(2011, 7, 3, tzinfo=UTC)),
        (datetime(2011, 7, 3, 6), datetime(2011, 7, 3, 6, tzinfo=UTC)),
    ],
)
def test_start_time_iso_forms(value: Any, expected: datetime) -> None:
    assert parse_log(with_(start_time=value)).start_time == expected


def test_start_time_messages() -> None:
    with pytest.raises(LogError, match=r"start_time: Input should be a valid datetime"):
        parse_log(with_(start_time="yesterday"))
    for value in (None, True, [2011, 7, 3]):
        with pytest.raises(LogError, match=r"start_time: Input should be a valid datetime"):
            parse_log(with_(start_time=value))
    with pytest.raises(LogError, match=r"not the number 1309672800 \(Unix times are not accepted\)"):
        parse_log(with_(start_time=1309672800))
    schema = CompassLog.model_json_schema()["properties"]["start_time"]
    assert schema["type"] == "string" and schema["format"] == "date-time"


def test_log_must_end_by_the_year_9999() -> None:
    last = datetime(9999, 12, 31, 23, 0, tzinfo=UTC)
    ok = parse_log(with_(start_time="9999-12-31T18:00:00Z", interval_s=3600))  # 5 readings: 23:00
    assert ok.end_time == last and ok.times[-1] == np.datetime64("9999-12-31T23:00:00")
    for changes in (
        {"start_time": "9999-12-31T19:00:01Z", "interval_s": 3600},
        {"start_time": "9999-12-01T00:00:00Z", "interval_s": 86400.0 * 365},
        {"interval_s": 1e300},
        {"interval_s": 1e15},
    ):
        with pytest.raises(LogError, match=r"log: the log would end after the year 9999: 5 readings every"):
            parse_log(with_(**changes))
        with pytest.raises(ValidationError, match="after the year 9999"):
            CompassLog.model_validate_json(json.dumps(with_(**changes)))
    assert parse_log(EXAMPLE).end_time == datetime(2011, 7, 3, 11, tzinfo=UTC)


# ---------------------------------------------------------------------------------------------
# the compass field's JSON schema is the parser's rule
# ---------------------------------------------------------------------------------------------


def test_compass_schema_is_the_fields_schema() -> None:
    prop = dict(CompassLog.model_json_schema()["properties"]["compass"])
    assert prop.pop("default") == []  # optional since heading logs: one of compass or headings
    assert prop == compass_json_schema()
    assert compass_json_schema()["anyOf"][0]["minItems"] == 1


BLANKS_ALL = [" ", "\t", "\n", "\r", "\f", "\v", "\u00a0", "\u2003", "\x1c", "\x85", "\u3000", "\ufeff"]
_token = st.one_of(
    st.sampled_from(SYMBOLS).flatmap(
        lambda s: st.lists(st.booleans(), min_size=len(s), max_size=len(s)).map(
            lambda up: "".join(c.upper() if u else c.lower() for c, u in zip(s, up, strict=True))
        )
    ),
    st.sampled_from(["NNE", "up", "ıdle", "ſ", "Ｎ", "N-E", "0", "", "nw\u0301", "iDlE"]),
)
_blanks = st.lists(st.sampled_from(BLANKS_ALL), max_size=3).map("".join)


@st.composite
def compass_values(draw: st.DrawFn) -> Any:
    if draw(st.booleans()):  # one string
        tokens = draw(st.lists(_token, max_size=6))
        out = draw(_blanks)
        for tok in tokens:
            out += tok + draw(_blanks.filter(bool) if draw(st.booleans()) else _blanks)
        return out
    items = draw(st.lists(st.tuples(_blanks, _token, _blanks).map("".join), max_size=5))
    if draw(st.integers(0, 9)) == 0:
        items.append(draw(st.sampled_from([3, None, ["N"]])))
    return items


@settings(max_examples=examples(400), deadline=None)
@given(value=compass_values())
def test_compass_schema_accepts_exactly_what_the_parser_accepts(value: Any) -> None:
    """The schema, checked by a JSON-schema validator with its own regex engine, and the parser
    agree on every value: symbols in any case, ASCII blanks around and between them, nothing else
    (Unicode spaces, look-alike letters)."""
    jsonschema_rs = pytest.importorskip("jsonschema_rs")
    schema_ok = jsonschema_rs.validator_for(compass_json_schema()).is_valid(value)
    try:
        CompassLog.model_validate(with_(compass=value))
        parser_ok = True
    except ValidationError:
        parser_ok = False
    assert schema_ok == parser_ok, value

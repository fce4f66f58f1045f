"""Two logs of one drifter that overlap in time do not interleave in its track (issue 17): one
position per time, the log stored later winning over the overlap, and each log still readable
whole by itself."""

from __future__ import annotations

import csv
import io
from datetime import timedelta

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from service.storage.tracks import latest_wins
from tests.service.conftest import SAMPLE_START
from tests.support.hypothesis_profiles import examples

pytestmark = pytest.mark.anyio


def _reference(times: np.ndarray, pks: np.ndarray) -> np.ndarray:
    """Brute force: a point stays unless a later log's [first, last] contains its time."""
    keep = np.ones(times.size, dtype=bool)
    for i in range(times.size):
        for other in set(pks.tolist()):
            span = times[pks == other]
            if other > pks[i] and span.min() <= times[i] <= span.max():
                keep[i] = False
    return keep


@settings(max_examples=examples(200), deadline=None)
@given(st.lists(st.tuples(st.integers(0, 40), st.integers(1, 8), st.integers(1, 5)), min_size=1, max_size=6))
def test_latest_wins_matches_the_brute_force_rule(logs):
    """Random logs (start, points, step in s), stored in list order."""
    times, pks = [], []
    for pk, (start, n, step) in enumerate(logs, start=1):
        times += [start + k * step for k in range(n)]
        pks += [pk] * n
    t = np.array(times, dtype="datetime64[s]")
    p = np.array(pks, dtype=np.int64)
    order = np.argsort(t, kind="stable")
    t, p = t[order], p[order]
    keep = latest_wins(t, p)
    np.testing.assert_array_equal(keep, _reference(t, p))
    assert np.unique(t[keep]).size == keep.sum()  # one position per time


async def test_overlapping_logs_give_one_position_per_time_the_later_upload_winning(
    client, auth, drifter_id, make_log, sample_model
):
    headers = auth("drifter", drifter_id)
    dt = timedelta(seconds=float(sample_model.meta.dt))
    # both start inside the sample model's valid day; uploaded second, the second starts one step
    # into the first: they share 6 times
    first = make_log(320, steps=6, log_id="first", start_time=SAMPLE_START - timedelta(hours=4))
    second = make_log(321, steps=6, log_id="second", start_time=first.start_time + dt)
    for log in (first, second):
        r = await client.post(f"/drifters/{drifter_id}/logs", json=log.model_dump(mode="json"), headers=headers)
        assert r.status_code == 201, r.text

    r = await client.get(f"/drifters/{drifter_id}/track", params={"format": "csv"}, headers=auth("operator"))
    rows = list(csv.DictReader(io.StringIO(r.text)))
    times = [row["time"] for row in rows]
    assert len(times) == len(set(times)) == 1 + 7  # no two positions at one time
    assert [row["log_id"] for row in rows] == ["first"] + ["second"] * 7
    assert times == sorted(times)

    # each log by itself is whole
    for log in (first, second):
        feature = (await client.get(f"/drifters/{drifter_id}/logs/{log.log_id}/track", headers=auth("operator"))).json()
        assert len(feature["properties"]["datetimes"]) == log.n_steps + 1
        assert set(feature["properties"]["log_ids"]) == {log.log_id}

"""A stored track (one ``tracks`` row of packed arrays) holds exactly what the localized track
held: every float bit for bit, every time to the microsecond, read back through the ORM."""

from __future__ import annotations

from datetime import UTC, datetime

import numpy as np
from sqlalchemy import insert

from driftloc.hmm import Credible, Track
from service.storage.tables import Drifter, Log, LogStatus
from service.storage.tracks import read_track, write_track


def _track(n: int) -> Track:
    rng = np.random.default_rng(7)
    awkward = np.array([1.0 / 3.0, 5e-324, 1.7976931348623157e308, 0.1 + 0.2, 1e-300, 2.0**-1074 * 3])
    post = np.concatenate([awkward, rng.random(n - awkward.size)])
    return Track(
        log_id="bulk",
        times=np.datetime64("2024-10-17T06:00:00.000001") + np.arange(n) * np.timedelta64(43_199_000_007, "us"),
        cells=rng.integers(0, 1_000_000, n),
        lon=-125.0 + rng.random(n),
        lat=np.nextafter(44.0 + rng.random(n), 90.0),
        posterior=post,
        log_probability=-1.0,
        log_likelihood=-1.0,
        credible=Credible(level=0.9, area_km2=rng.random(n) * 1e3, n_cells=np.ones(n, dtype=np.int64)),
    )


def test_stored_points_read_back_exactly(fresh_services):
    track = _track(101)
    now = datetime(2024, 10, 20, tzinfo=UTC)
    with fresh_services.sessions() as s:
        s.execute(insert(Drifter).values(id="d-1", created_at=now))
        log_pk = s.execute(
            insert(Log).values(
                drifter_id="d-1", log_id="bulk", content_sha256="0" * 64, raw="{}", received_at=now,
                start_time=now, interval_s=43_199.0, depth_m=0.0, n_steps=100, start_lat=44.0,
                start_lon=-125.0, status=LogStatus.done,
            ).returning(Log.id)
        ).scalar_one()
        write_track(s, log_pk, track)
        s.commit()
        points = read_track(s, "d-1", log_pk=log_pk)
    assert len(points) == track.n_points
    expected_times = [t.replace(tzinfo=UTC) for t in track.times.astype("datetime64[us]").tolist()]
    assert points.datetimes() == expected_times
    for name, column in (("lat", track.lat), ("lon", track.lon), ("posterior", track.posterior),
                         ("credible_area_km2", track.credible.area_km2)):
        assert getattr(points, name).tobytes() == column.tobytes(), name  # bit for bit, subnormals included
    assert points.cells.tolist() == track.cells.tolist()
    assert points.log_ids.tolist() == ["bulk"] * track.n_points

"""An upload of a drifter the process knows to be stored skips the statement adding it, and one
whose drifter is not stored after all (a database restored under a running process) still
stores it."""

from __future__ import annotations

from dataclasses import replace

from sqlalchemy import delete, event, select

from service.ingest.known import KnownDrifters
from service.ingest.pipeline import ingest_log
from service.storage.tables import Drifter, Log


def _drifter_inserts(services, run) -> int:
    seen = []

    def count(_conn, _cursor, statement, *_):
        if statement.lstrip().upper().startswith("INSERT INTO DRIFTERS"):
            seen.append(statement)

    event.listen(services.engine, "before_cursor_execute", count)
    try:
        run()
    finally:
        event.remove(services.engine, "before_cursor_execute", count)
    return len(seen)


def test_a_known_drifter_is_not_added_again(app, drifter_id, make_log):
    services = app.state.services
    options = replace(services.ingest_options, known_drifters=KnownDrifters())

    def upload(seed: int):
        with services.sessions() as s:
            assert ingest_log(s, services.registry, drifter_id, make_log(seed, steps=6), options=options).log.status == "done"

    assert _drifter_inserts(services, lambda: upload(601)) == 1
    assert drifter_id in options.known_drifters
    assert _drifter_inserts(services, lambda: upload(602)) == 0
    without = replace(options, known_drifters=None)
    with services.sessions() as s:
        assert _drifter_inserts(
            services, lambda: ingest_log(s, services.registry, drifter_id, make_log(603, steps=6), options=without)
        ) == 1


def test_a_known_drifter_that_is_not_stored_is_added(app, drifter_id, make_log):
    services = app.state.services
    options = replace(services.ingest_options, known_drifters=KnownDrifters())
    with services.sessions() as s:
        ingest_log(s, services.registry, drifter_id, make_log(604, steps=6), options=options)
        s.execute(delete(Drifter).where(Drifter.id == drifter_id))  # its logs go with it (cascade)
        s.commit()
    assert drifter_id in options.known_drifters  # what the process still believes
    with services.sessions() as s:
        out = ingest_log(s, services.registry, drifter_id, make_log(605, steps=6), options=options)
        assert out.log.status == "done"
        assert s.get(Drifter, drifter_id) is not None
        assert s.scalars(select(Log.log_id).where(Log.drifter_id == drifter_id)).all() == ["log-605"]
    assert drifter_id in options.known_drifters


def test_known_drifters_are_bounded():
    known = KnownDrifters(size=2)
    for name in ("a", "b", "c"):
        known.add(name)
    assert "a" not in known and "b" in known and "c" in known and len(known) == 2
    known.discard("b")
    assert "b" not in known

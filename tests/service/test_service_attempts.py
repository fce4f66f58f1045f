"""Bounded work per log (issue 17): a log whose processing keeps dying is tried
``max_log_attempts`` times, counted on the log, then stored ``failed`` with its problem (no
endless retry loop of the recovery sweeps); and a log too large for its model (cells x steps over
the budget) is refused before any work."""

from __future__ import annotations

import dataclasses
import time

import pytest
from sqlalchemy import select

import service.ingest.pipeline as pipeline
from service.errors import ProcessingFailed, WorkOverBudget
from service.ingest.pipeline import ingest_log
from service.ingest.recovery import recover
from service.problems import StoredProblem
from service.storage.tables import Log, LogStatus, TrackRecord


def _row(services, drifter_id: str) -> Log:
    with services.sessions() as s:
        row = s.scalars(select(Log).where(Log.drifter_id == drifter_id)).one()
        s.expunge(row)
        return row


@pytest.mark.parametrize("how", ["raises", "dies"])
def test_a_log_whose_processing_keeps_failing_is_tried_a_bounded_number_of_times(
    app, make_log, drifter_id, monkeypatch, how
):
    services = app.state.services
    options = dataclasses.replace(services.ingest_options, lease_s=0.05, max_attempts=3)
    log = make_log(310, steps=6, log_id="crashing")
    calls = []
    real = pipeline.localize

    def crashing(hmm, compass_log, *args, **kw):
        if compass_log.log_id == "crashing":
            calls.append(1)
            raise RuntimeError("a bug in the localization")
        return real(hmm, compass_log, *args, **kw)

    monkeypatch.setattr(pipeline, "localize", crashing)
    if how == "dies":  # killed mid-way: nobody gives the lease back, it expires
        monkeypatch.setattr(pipeline, "_release", lambda *a: None)
    with services.sessions() as s, pytest.raises(RuntimeError):
        ingest_log(s, services.registry, drifter_id, log, options=options)
    assert _row(services, drifter_id).attempts == 1

    for _ in range(6):  # every sweep of every worker, for a while
        time.sleep(0.06)
        recover(services.sessions, services.registry, options)
    assert len(calls) == 3
    row = _row(services, drifter_id)
    assert row.status == LogStatus.failed and row.attempts == 3 and row.lease_token is None
    assert row.problem["type"] == "urn:driftloc:problem:processing-failed"
    assert "failed 3 times" in row.problem["detail"]
    # the drifter uploading it again gets that problem, and no further attempt is made
    with services.sessions() as s, pytest.raises(StoredProblem) as replay:
        ingest_log(s, services.registry, drifter_id, log, options=options)
    assert replay.value.problem.type.endswith("processing-failed") and len(calls) == 3


def test_a_crashed_log_is_given_up_with_the_problem_raised_to_the_uploader(app, make_log, drifter_id, monkeypatch):
    services = app.state.services
    options = dataclasses.replace(services.ingest_options, lease_s=0.05, max_attempts=1)
    monkeypatch.setattr(pipeline, "localize", lambda *a, **k: (_ for _ in ()).throw(RuntimeError("bug")))
    log = make_log(311, steps=6)
    with services.sessions() as s, pytest.raises(RuntimeError):
        ingest_log(s, services.registry, drifter_id, log, options=options)
    with services.sessions() as s, pytest.raises(ProcessingFailed):
        ingest_log(s, services.registry, drifter_id, log, options=options)
    assert _row(services, drifter_id).status == LogStatus.failed


def test_a_log_over_the_work_budget_is_refused_before_any_work(app, make_log, drifter_id, monkeypatch):
    services = app.state.services
    with services.sessions() as s:
        (record,) = services.registry.active(s)
    steps = 20
    budget = record.n_cells * (steps + 1) - 1  # one cell-step short
    options = dataclasses.replace(services.ingest_options, max_work=budget)
    monkeypatch.setattr(pipeline, "localize", lambda *a, **k: pytest.fail("localized over the budget"))
    with services.sessions() as s, pytest.raises(WorkOverBudget) as refused:
        ingest_log(s, services.registry, drifter_id, make_log(312, steps=steps), options=options)
    assert refused.value.status == 422 and str(budget) in refused.value.detail
    row = _row(services, drifter_id)
    assert row.status == LogStatus.failed and row.problem["type"].endswith("work-over-budget")
    with services.sessions() as s:
        assert s.get(TrackRecord, row.id) is None

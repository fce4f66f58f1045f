"""The one concurrency setting of a process: concurrent uploads share a bounded number of running
localizations (its ingest threads and localization slots), the default shares the CPUs among the
worker processes, and the variables it replaced are read as it, with a warning."""

from __future__ import annotations

import logging
import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import pytest

import service.ingest.pipeline as ingest
import service.settings as settings_module
from service.services import make_services
from service.settings import Settings


@pytest.fixture
def six_cpus(monkeypatch):
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2, 3, 4, 5})
    for name in ("DRIFTLOC_LOCALIZE_CONCURRENCY", "DRIFTLOC_LOCALIZE_THREADS", "DRIFTLOC_NUMBA_THREADS"):
        monkeypatch.delenv(name, raising=False)


def test_default_concurrency_shares_the_cpus_among_the_workers(six_cpus):
    assert Settings(workers=1, _env_file=None).concurrency == 6
    assert Settings(workers=2, _env_file=None).concurrency == 3
    assert Settings(workers=4, _env_file=None).concurrency == 1  # 6 // 4
    assert Settings(workers=8, _env_file=None).concurrency == 1  # never 0
    assert Settings(workers=8, localize_concurrency=5, _env_file=None).concurrency == 5
    # each localization gets the CPUs its process's other localizations leave
    assert Settings(workers=1, _env_file=None).numba_threads_per_localization == 1
    assert Settings(workers=1, localize_concurrency=2, _env_file=None).numba_threads_per_localization == 3
    assert Settings(workers=2, localize_concurrency=5, _env_file=None).numba_threads_per_localization == 1


def test_concurrency_comes_from_the_environment(six_cpus, monkeypatch):
    monkeypatch.setenv("DRIFTLOC_LOCALIZE_CONCURRENCY", "3")
    assert Settings(_env_file=None).concurrency == 3
    monkeypatch.setenv("DRIFTLOC_LOCALIZE_CONCURRENCY", "0")
    with pytest.raises(ValueError, match="localize_concurrency"):
        Settings(_env_file=None)


def test_the_old_variables_are_read_as_the_concurrency(six_cpus, monkeypatch):
    monkeypatch.setenv("DRIFTLOC_LOCALIZE_THREADS", "4")
    assert Settings(_env_file=None).concurrency == 4
    monkeypatch.delenv("DRIFTLOC_LOCALIZE_THREADS")
    monkeypatch.setenv("DRIFTLOC_NUMBA_THREADS", "2")  # 2 numba threads per localization on 6 CPUs
    both = Settings(workers=1, _env_file=None)
    assert (both.concurrency, both.numba_threads_per_localization) == (3, 2)
    monkeypatch.setenv("DRIFTLOC_LOCALIZE_THREADS", "5")  # the alias before the converted one
    assert Settings(_env_file=None).concurrency == 5
    monkeypatch.setenv("DRIFTLOC_LOCALIZE_CONCURRENCY", "1")  # the setting itself before both
    assert Settings(_env_file=None).concurrency == 1
    monkeypatch.setenv("DRIFTLOC_LOCALIZE_THREADS", "0")
    with pytest.raises(ValueError, match="localize_threads"):
        Settings(_env_file=None)


def test_an_old_variable_is_warned_about_once_per_process(six_cpus, monkeypatch, caplog, tmp_path):
    settings_module._warn_once.cache_clear()
    monkeypatch.setenv("DRIFTLOC_LOCALIZE_THREADS", "2")
    settings = Settings(_env_file=None, database_url=f"sqlite:///{tmp_path / 'x.db'}")
    with caplog.at_level(logging.WARNING, logger="service.services"):
        for _ in range(3):
            services = make_services(settings)
            assert services.limiter.total_tokens == 2
            services.engine.dispose()
    warned = [r.getMessage() for r in caplog.records if "DRIFTLOC_LOCALIZE_THREADS" in r.getMessage()]
    assert len(warned) == 1 and "DRIFTLOC_LOCALIZE_CONCURRENCY" in warned[0]
    assert not any("DRIFTLOC_NUMBA_THREADS" in r.getMessage() for r in caplog.records)
    caplog.clear()
    monkeypatch.delenv("DRIFTLOC_LOCALIZE_THREADS")
    with caplog.at_level(logging.WARNING, logger="service.services"):
        make_services(Settings(_env_file=None, database_url=settings.database_url)).engine.dispose()
    assert caplog.records == []  # the current setting alone: nothing to warn about


@pytest.mark.parametrize("slots", [1, 2])
def test_concurrent_uploads_run_at_most_slots_localizations_at_once(app, drifter_id, make_log, monkeypatch, slots):
    services = app.state.services
    running, most = 0, 0
    lock = threading.Lock()
    real = ingest.localize

    def watched(*args, **kwargs):
        nonlocal running, most
        with lock:
            running += 1
            most = max(most, running)
        try:
            time.sleep(0.05)  # long enough for the other threads to arrive
            return real(*args, **kwargs)
        finally:
            with lock:
                running -= 1

    monkeypatch.setattr(ingest, "localize", watched)
    options = replace(services.ingest_options, localize_slots=threading.BoundedSemaphore(slots))
    logs = [make_log(700 + 10 * slots + k, steps=20) for k in range(6)]

    def upload(log):
        with services.sessions() as session:
            return ingest.ingest_log(session, services.registry, drifter_id, log, options=options)

    with ThreadPoolExecutor(6) as pool:
        results = list(pool.map(upload, logs))
    assert [r.log.status for r in results] == ["done"] * 6
    assert most == slots
    assert running == 0

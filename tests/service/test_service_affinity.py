"""Worker CPU affinity: the shares of the CPUs, the slot each worker claims, and a real
``serve --workers 2`` whose workers run on different CPUs."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from service import affinity, slots
from service.localserver import running_service
from service.settings import Settings


@given(n_cpus=st.integers(1, 64), data=st.data())
def test_shares_are_disjoint_non_empty_and_cover_every_cpu(n_cpus, data):
    cpus = sorted(data.draw(st.sets(st.integers(0, 255), min_size=n_cpus, max_size=n_cpus)))
    parts = data.draw(st.integers(1, n_cpus))
    shares = [affinity.share(cpus, k, parts) for k in range(parts)]
    assert all(shares)
    assert set().union(*shares) == set(cpus)
    assert sum(len(s) for s in shares) == len(cpus)  # disjoint
    assert max(map(len, shares)) - min(map(len, shares)) <= 1


def test_share_refuses_impossible_requests():
    with pytest.raises(ValueError, match="empty"):
        affinity.share([0, 1], 0, 3)
    with pytest.raises(ValueError, match="does not exist"):
        affinity.share([0, 1], 2, 2)


def test_each_claim_takes_the_next_free_slot_and_a_released_one_is_taken_again(tmp_path: Path):
    held_before = len(slots._held)
    try:
        assert slots.claim_slot(tmp_path, 2) == 0
        assert slots.claim_slot(tmp_path, 2) == 1
        assert slots.claim_slot(tmp_path, 2) is None  # all held
        slots._held.pop(held_before).close()  # the holder of slot 0 dies
        assert slots.claim_slot(tmp_path, 2) == 0
    finally:
        while len(slots._held) > held_before:
            slots._held.pop().close()


def test_pinning_is_on_by_default_only_for_several_workers_on_enough_cpus_of_a_server_database(monkeypatch):
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2, 3})
    pg = "postgresql+psycopg://u@h:5432/db"
    assert not Settings(workers=1, database_url=pg, _env_file=None).should_pin_workers
    assert Settings(workers=2, database_url=pg, _env_file=None).should_pin_workers
    assert Settings(workers=4, database_url=pg, _env_file=None).should_pin_workers
    assert not Settings(workers=5, database_url=pg, _env_file=None).should_pin_workers
    assert not Settings(workers=2, database_url=pg, pin_workers=False, _env_file=None).should_pin_workers
    assert not Settings(workers=2, database_url="sqlite:///f.db", _env_file=None).should_pin_workers
    assert Settings(workers=2, database_url="sqlite:///f.db", pin_workers=True, _env_file=None).should_pin_workers


def _allowed(pid: int) -> str:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("Cpus_allowed_list:"):
            return line.split(":", 1)[1].strip()
    raise AssertionError("no Cpus_allowed_list")


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs 2 CPUs")
def test_two_served_workers_run_on_different_cpus(tmp_path: Path):
    env = {
        **os.environ, "DRIFTLOC_DATABASE_URL": f"sqlite:///{tmp_path / 'fleet.db'}",
        "DRIFTLOC_MODEL_DIR": str(tmp_path / "models"), "DRIFTLOC_RECOVERY_INTERVAL_S": "0",
    }
    env["DRIFTLOC_PIN_WORKERS"] = "true"  # (not the default on SQLite)
    with running_service(env, workers=2, cwd=tmp_path) as svc:
        children = svc.worker_pids()
        assert len(children) == 2
        slot_dir = slots.slot_directory(str(svc.pid))
        locks = {"worker-0.lock", "worker-1.lock"}
        deadline = time.monotonic() + 60  # ready means one worker answers: the other may be starting
        everything = _allowed(svc.pid)  # what an unpinned worker may use

        def settled() -> bool:
            held = locks <= {p.name for p in slot_dir.iterdir()}
            return held and everything not in {_allowed(pid) for pid in children}

        while not settled() and time.monotonic() < deadline:
            time.sleep(0.1)
        allowed = {_allowed(pid) for pid in children}
        assert {p.name for p in slot_dir.iterdir()} == locks | {"load"}
    assert len(allowed) == 2, allowed  # one CPU each, not the same
    assert not slot_dir.exists()  # removed when the server stopped

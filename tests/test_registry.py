"""The job registry: what it records, that it survives restarts, and how it lists."""
from __future__ import annotations

import sqlite3
import subprocess
import sys
import threading
import uuid
from pathlib import Path

import pytest

from storage.paths import PathError
from storage.registry import InvalidTransition, Progress, Registry, SweepNotFound
from waiting import START_SECONDS, allow

SWEEP = {"name": "paper example", "systems": [], "theta": [0.5, 1.0]}
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def path(tmp_path) -> Path:
    return tmp_path / "registry.sqlite3"


@pytest.fixture
def registry(path) -> Registry:
    return Registry(path)


def test_new_sweep_is_queued_with_its_file_and_a_uuid(registry):
    record = registry.add(SWEEP, total=50)
    assert isinstance(record.id, uuid.UUID)
    assert record.status == "queued"
    assert record.name == "paper example"
    assert record.progress == Progress(done=0, total=50, failed=0)
    assert record.sweep == SWEEP
    assert record.errors == []
    assert record.created_at.tzinfo is not None
    assert record.started_at is None and record.finished_at is None


def test_a_new_registry_on_the_same_file_sees_everything(path):
    first = Registry(path)
    record = first.add(SWEEP, total=10)
    first.set_status(record.id, "running")
    first.set_progress(record.id, done=4, failed=1)
    first.add_error(record.id, {"cell": [0, 3], "error": "ValueError: boom"})
    del first
    restarted = Registry(path).get(record.id)
    assert restarted.status == "running"
    assert restarted.progress == Progress(done=4, total=10, failed=1)
    assert restarted.errors == [{"cell": [0, 3], "error": "ValueError: boom"}]
    assert restarted.sweep == SWEEP
    assert restarted.started_at is not None


def test_records_of_a_killed_process_survive(path):
    script = (
        "import os, sys; from storage.registry import Registry; "
        f"r = Registry({str(path)!r}); s = r.add({{'name': 'killed'}}, total=3); "
        "r.set_status(s.id, 'running'); r.set_progress(s.id, done=2); "
        "print(s.id, flush=True); os._exit(9)"
    )
    result = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True,
                            text=True, timeout=allow(START_SECONDS))
    assert result.returncode == 9, result.stderr
    record = Registry(path).get(result.stdout.strip())
    assert (record.name, record.status, record.progress.done) == ("killed", "running", 2)


def test_file_is_in_wal_mode(registry, path):
    with sqlite3.connect(path) as connection:
        assert connection.execute("PRAGMA journal_mode").fetchone()[0] == "wal"


def test_list_is_newest_first(registry):
    ids = [registry.add({"name": f"sweep {k}"}).id for k in range(4)]
    assert [record.id for record in registry.list()] == ids[::-1]


def test_pages_cover_every_sweep_once(registry):
    ids = [registry.add({"name": f"sweep {k}"}).id for k in range(7)]
    pages = [registry.list(limit=3, offset=offset) for offset in (0, 3, 6)]
    assert [len(page) for page in pages] == [3, 3, 1]
    assert [record.id for page in pages for record in page] == ids[::-1]
    assert registry.list(limit=3, offset=7) == []


def test_status_filter_lists_only_that_status(registry):
    queued, running, cancelled = (registry.add({"name": name}) for name in "abc")
    registry.set_status(running.id, "running")
    registry.set_status(cancelled.id, "cancelled")
    assert [record.id for record in registry.list(status="running")] == [running.id]
    assert [record.id for record in registry.list(status="queued")] == [queued.id]
    assert registry.count() == 3 and registry.count(status="cancelled") == 1


def test_unknown_status_filter_is_refused(registry):
    with pytest.raises(ValueError, match="status: must be one of"):
        registry.list(status="done")


@pytest.mark.parametrize("limit, offset, message", [
    (0, 0, "limit: must be between 1 and 1000"),
    (1001, 0, "limit: must be between 1 and 1000"),
    (10, -1, "offset: must be >= 0"),
])
def test_bad_page_is_refused(registry, limit, offset, message):
    with pytest.raises(ValueError, match=message):
        registry.list(limit=limit, offset=offset)


def test_running_stamps_started_at_once(registry):
    record = registry.add(SWEEP)
    first = registry.set_status(record.id, "running")
    again = registry.set_status(record.id, "running")  # a restarted service takes it up
    assert first.started_at is not None
    assert again.started_at == first.started_at
    assert again.finished_at is None


@pytest.mark.parametrize("status", ["succeeded", "failed", "cancelled"])
def test_terminal_status_stamps_finished_at_and_is_final(registry, status):
    record = registry.add(SWEEP)
    registry.set_status(record.id, "running")
    finished = registry.set_status(record.id, status)
    assert finished.finished_at is not None and finished.finished_at >= finished.started_at
    with pytest.raises(InvalidTransition, match=f"cannot go from {status} to running"):
        registry.set_status(record.id, "running")


@pytest.mark.parametrize("status", ["failed", "cancelled"])
def test_a_failed_or_cancelled_sweep_is_requeued_clean_keeping_started_at(registry, status):
    record = registry.add(SWEEP, total=4)
    started = registry.set_status(record.id, "running").started_at
    registry.set_progress(record.id, done=2, failed=2)
    registry.add_error(record.id, {"error": "disk full"})
    registry.set_status(record.id, status)
    again = registry.requeue(record.id)
    assert (again.status, again.finished_at, again.errors) == ("queued", None, [])
    assert again.progress == Progress(done=2, total=4, failed=0) and again.started_at == started


@pytest.mark.parametrize("status", ["queued", "running", "succeeded"])
def test_only_a_failed_or_cancelled_sweep_can_be_requeued(registry, status):
    record = registry.add(SWEEP)
    if status != "queued":
        registry.set_status(record.id, "running")
    if status == "succeeded":
        registry.set_status(record.id, "succeeded")
    with pytest.raises(InvalidTransition, match=f"only a failed or cancelled sweep.*{status}"):
        registry.requeue(record.id)


def test_queued_sweep_cannot_succeed_without_running(registry):
    record = registry.add(SWEEP)
    with pytest.raises(InvalidTransition, match="cannot go from queued to succeeded"):
        registry.set_status(record.id, "succeeded")


def test_unknown_status_is_refused(registry):
    record = registry.add(SWEEP)
    with pytest.raises(ValueError, match="status: must be one of"):
        registry.set_status(record.id, "paused")


def test_progress_counts_not_given_keep_their_value(registry):
    record = registry.add(SWEEP, total=8)
    registry.set_progress(record.id, done=3)
    registry.set_progress(record.id, failed=1)
    assert registry.get(record.id).progress == Progress(done=3, total=8, failed=1)


def test_errors_accumulate_oldest_first(registry):
    record = registry.add(SWEEP)
    registry.add_error(record.id, "first")
    registry.add_error(record.id, {"cell": [1, 2], "error": "second"})
    assert registry.get(record.id).errors == ["first", {"cell": [1, 2], "error": "second"}]


def test_threads_appending_errors_lose_none(registry):
    record = registry.add(SWEEP)

    def append(worker: int) -> None:
        for k in range(20):
            registry.add_error(record.id, [worker, k])

    threads = [threading.Thread(target=append, args=(worker,)) for worker in range(6)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    errors = registry.get(record.id).errors
    assert len(errors) == 120
    assert sorted(map(tuple, errors)) == [(w, k) for w in range(6) for k in range(20)]


@pytest.mark.parametrize("call", [
    lambda registry, sweep_id: registry.get(sweep_id),
    lambda registry, sweep_id: registry.set_status(sweep_id, "running"),
    lambda registry, sweep_id: registry.set_progress(sweep_id, done=1),
    lambda registry, sweep_id: registry.add_error(sweep_id, "x"),
    lambda registry, sweep_id: registry.delete(sweep_id),
])
def test_unknown_id_is_not_found(registry, call):
    with pytest.raises(SweepNotFound, match="no sweep with id"):
        call(registry, uuid.uuid4())


def test_id_that_is_not_a_uuid_is_refused(registry):
    with pytest.raises(PathError, match="not a sweep id"):
        registry.get("../../etc/passwd")


def test_deleted_sweep_is_gone(registry):
    record = registry.add(SWEEP)
    registry.delete(record.id)
    with pytest.raises(SweepNotFound):
        registry.get(record.id)
    assert registry.count() == 0


def test_unfinished_lists_queued_and_running_oldest_first(registry):
    running, done, queued = (registry.add({"name": name}) for name in "abc")
    registry.set_status(running.id, "running")
    registry.set_status(done.id, "running")
    registry.set_status(done.id, "succeeded")
    assert [record.id for record in registry.unfinished()] == [running.id, queued.id]


def test_given_id_is_kept_and_duplicates_refused(registry):
    sweep_id = uuid.uuid4()
    assert registry.add(SWEEP, sweep_id=str(sweep_id)).id == sweep_id
    with pytest.raises(sqlite3.IntegrityError):
        registry.add(SWEEP, sweep_id=sweep_id)


def test_record_serializes_to_json_types(registry):
    record = registry.add(SWEEP, total=2)
    data = record.to_dict()
    assert data["id"] == str(record.id)
    assert data["progress"] == {"done": 0, "total": 2, "failed": 0}
    assert data["created_at"] == record.created_at.isoformat() and data["started_at"] is None

"""The job registry: every sweep's id, status, progress, timings and errors, in SQLite.

One file (``DataRoot.registry_path``) in WAL mode, so that readers (the REST routes)
never wait for the writer (the sweep's progress) and a restarted service finds every
sweep as it was. Each call opens its own connection, with a busy timeout, which makes a
``Registry`` safe to share between threads and processes (the API processes of
``serve --workers N`` share one file); changes that read before they write run in one
``BEGIN IMMEDIATE`` transaction.

The API process that coordinates the sweeps takes each one up with ``claim``, which
moves it from queued to running for that process (its ``runner``) in one transaction,
so that a sweep is taken up once however many processes look; ``release`` says the
runner has stopped writing to the sweep's store.
"""
from __future__ import annotations

import json
import sqlite3
import threading
import uuid
from collections.abc import Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterator

from storage.errors import InvalidTransition, RegistryError, SweepNotFound
from storage.paths import parse_sweep_id

__all__ = [
    "STATUSES",
    "TERMINAL",
    "Progress",
    "SweepRecord",
    "SweepNotFound",
    "InvalidTransition",
    "Registry",
]

STATUSES = ("queued", "running", "succeeded", "failed", "cancelled")
TERMINAL = frozenset({"succeeded", "failed", "cancelled"})

# Which status may follow which. running -> running and queued -> queued let a restarted
# service take up a sweep again; nothing leaves a terminal status.
_TRANSITIONS = {
    "queued": {"queued", "running", "failed", "cancelled"},
    "running": {"running", "queued", "succeeded", "failed", "cancelled"},
    "succeeded": set(),
    "failed": set(),
    "cancelled": set(),
}

_SCHEMA = """
CREATE TABLE IF NOT EXISTS sweeps (
    seq         INTEGER PRIMARY KEY AUTOINCREMENT,
    id          TEXT NOT NULL UNIQUE,
    name        TEXT,
    status      TEXT NOT NULL CHECK (status IN ('queued', 'running', 'succeeded',
                                                'failed', 'cancelled')),
    done        INTEGER NOT NULL DEFAULT 0,
    total       INTEGER NOT NULL DEFAULT 0,
    failed      INTEGER NOT NULL DEFAULT 0,
    created_at  TEXT NOT NULL,
    started_at  TEXT,
    finished_at TEXT,
    errors      TEXT NOT NULL DEFAULT '[]',
    sweep       TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS sweeps_by_status ON sweeps (status, seq);
"""

_ADDED_COLUMNS = {
    "runs": "INTEGER NOT NULL DEFAULT 0",
    "runner": "TEXT",
}
"""Columns added since the first schema (SQL declarations): added to an older file when
it is opened."""

_MAX_PAGE = 1000


@dataclass(frozen=True)
class Progress:
    """Cells finished, in all, and failed."""

    done: int = 0
    total: int = 0
    failed: int = 0


@dataclass(frozen=True)
class SweepRecord:
    """One sweep as the registry knows it.

    Attributes
    ----------
    id : uuid.UUID
    name : str or None
    status : str
        One of ``STATUSES``.
    progress : Progress
    created_at, started_at, finished_at : datetime or None
        UTC; ``started_at`` is set when the sweep first runs, ``finished_at`` when it
        reaches a terminal status.
    errors : list
        JSON-compatible entries, oldest first.
    sweep : dict
        The sweep file as submitted.
    runs : int
        Times a coordinator took the sweep up (``claim``): 1 for a sweep that ran
        through, one more per resume after a restart, a takeover or a retry.
    runner : str or None
        The coordinator writing to the sweep's store now; None once it stopped.
    """

    id: uuid.UUID
    name: str | None
    status: str
    progress: Progress
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    errors: list = field(default_factory=list)
    sweep: dict = field(default_factory=dict)
    runs: int = 0
    runner: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """A JSON-compatible dict (ids and times as strings)."""
        return {
            "id": str(self.id),
            "name": self.name,
            "status": self.status,
            "progress": {"done": self.progress.done, "total": self.progress.total,
                         "failed": self.progress.failed},
            "created_at": self.created_at.isoformat(),
            "started_at": self.started_at and self.started_at.isoformat(),
            "finished_at": self.finished_at and self.finished_at.isoformat(),
            "errors": self.errors,
            "sweep": self.sweep,
        }


def _now() -> str:
    return datetime.now(timezone.utc).isoformat()


def _time(text: str | None) -> datetime | None:
    return None if text is None else datetime.fromisoformat(text)


def _check_status(status: str) -> str:
    if status not in STATUSES:
        raise RegistryError(f"status: must be one of {STATUSES}, got {status!r}")
    return status


class Registry:
    """The persistent list of sweeps.

    Parameters
    ----------
    path : str or pathlib.Path
        The SQLite file; created with its table if missing.
    timeout : float
        Seconds to wait for another writer's lock before giving up.
    """

    def __init__(self, path: str | Path, *, timeout: float = 10.0):
        self.path = Path(path)
        self.timeout = timeout
        self._kept = threading.local()  # a read connection per thread, for ``stamp``
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self._connection() as connection:
            # WAL is a property of the file: set once, kept across connections
            connection.execute("PRAGMA journal_mode=WAL")
            connection.executescript(_SCHEMA)
        with self._transaction() as connection:  # one process adds them, the others see them
            have = {row["name"] for row in connection.execute("PRAGMA table_info(sweeps)")}
            for name, declaration in _ADDED_COLUMNS.items():
                if name not in have:
                    connection.execute(f"ALTER TABLE sweeps ADD COLUMN {name} {declaration}")

    def __repr__(self) -> str:
        return f"Registry({str(self.path)!r})"

    @contextmanager
    def _connection(self) -> Iterator[sqlite3.Connection]:
        connection = sqlite3.connect(self.path, timeout=self.timeout, isolation_level=None)
        try:
            connection.row_factory = sqlite3.Row
            # NORMAL is durable across process crashes in WAL mode (only a power loss
            # can drop the last commits) and spares an fsync per progress update.
            connection.execute("PRAGMA synchronous=NORMAL")
            yield connection
        finally:
            connection.close()

    @contextmanager
    def _transaction(self) -> Iterator[sqlite3.Connection]:
        with self._connection() as connection:
            connection.execute("BEGIN IMMEDIATE")
            try:
                yield connection
            except BaseException:
                connection.execute("ROLLBACK")
                raise
            connection.execute("COMMIT")

    @staticmethod
    def _record(row: sqlite3.Row) -> SweepRecord:
        return SweepRecord(
            id=uuid.UUID(row["id"]),
            name=row["name"],
            status=row["status"],
            progress=Progress(row["done"], row["total"], row["failed"]),
            created_at=_time(row["created_at"]),
            started_at=_time(row["started_at"]),
            finished_at=_time(row["finished_at"]),
            errors=json.loads(row["errors"]),
            sweep=json.loads(row["sweep"]),
            runs=row["runs"],
            runner=row["runner"],
        )

    def _row(self, connection: sqlite3.Connection, sweep_id: uuid.UUID) -> sqlite3.Row:
        row = connection.execute("SELECT * FROM sweeps WHERE id = ?", (str(sweep_id),)).fetchone()
        if row is None:
            raise SweepNotFound(str(sweep_id))
        return row

    def add(self, sweep: Mapping[str, Any], *, name: str | None = None, total: int = 0,
            sweep_id: uuid.UUID | str | None = None) -> SweepRecord:
        """Register a new sweep, queued.

        Parameters
        ----------
        sweep : mapping
            The sweep file as submitted (JSON-compatible).
        name : str, optional
            Defaults to the sweep file's ``name``.
        total : int
            Number of cells.
        sweep_id : uuid.UUID or str, optional
            A new random UUID by default.
        """
        sweep_id = uuid.uuid4() if sweep_id is None else parse_sweep_id(sweep_id)
        if name is None:
            name = sweep.get("name")
        with self._transaction() as connection:
            connection.execute(
                "INSERT INTO sweeps (id, name, status, total, created_at, sweep) "
                "VALUES (?, ?, 'queued', ?, ?, ?)",
                (str(sweep_id), name, int(total), _now(), json.dumps(dict(sweep))),
            )
            return self._record(self._row(connection, sweep_id))

    def get(self, sweep_id: uuid.UUID | str) -> SweepRecord:
        """The sweep's record; ``SweepNotFound`` if there is none."""
        with self._connection() as connection:
            return self._record(self._row(connection, parse_sweep_id(sweep_id)))

    def stamp(self, sweep_id: uuid.UUID) -> tuple:
        """What changes whenever the sweep's record changes, read in some microseconds.

        Every column that changes after ``add`` (status, progress, times, the length of
        the errors' text, the runs and the runner), on a connection kept per thread: a
        read in WAL mode sees every commit of any process, and waits for none.

        Raises
        ------
        SweepNotFound
        """
        connection = getattr(self._kept, "connection", None)
        if connection is None:
            connection = self._kept.connection = sqlite3.connect(
                self.path, timeout=self.timeout, isolation_level=None)
        row = connection.execute(
            "SELECT status, done, total, failed, started_at, finished_at, length(errors), runs, "
            "runner FROM sweeps WHERE id = ?", (str(sweep_id),)).fetchone()
        if row is None:
            raise SweepNotFound(str(sweep_id))
        return row

    def list(self, *, status: str | None = None, limit: int = 50,
             offset: int = 0) -> list[SweepRecord]:
        """Sweeps, newest first.

        Parameters
        ----------
        status : str, optional
            Only sweeps with this status.
        limit : int
            Page size, 1..1000.
        offset : int
            Number of sweeps to skip.
        """
        if not 1 <= limit <= _MAX_PAGE:
            raise RegistryError(f"limit: must be between 1 and {_MAX_PAGE}, got {limit}")
        if offset < 0:
            raise RegistryError(f"offset: must be >= 0, got {offset}")
        where, parameters = ("WHERE status = ?", [_check_status(status)]) if status else ("", [])
        with self._connection() as connection:
            rows = connection.execute(
                f"SELECT * FROM sweeps {where} ORDER BY seq DESC LIMIT ? OFFSET ?",
                (*parameters, limit, offset),
            ).fetchall()
        return [self._record(row) for row in rows]

    def count(self, *, status: str | None = None) -> int:
        """Number of sweeps, with ``status`` if given."""
        where, parameters = ("WHERE status = ?", [_check_status(status)]) if status else ("", [])
        with self._connection() as connection:
            row = connection.execute(f"SELECT COUNT(*) FROM sweeps {where}", parameters).fetchone()
        return row[0]

    def set_status(self, sweep_id: uuid.UUID | str, status: str, *,
                   expected: str | None = None) -> SweepRecord:
        """Move the sweep to ``status``, stamping started_at / finished_at.

        Parameters
        ----------
        expected : str, optional
            Move it only from this status (a run ends its sweep only if no one else,
            in any process, has cancelled or queued it again meanwhile).

        Raises
        ------
        InvalidTransition
            If ``status`` cannot follow the current one (nothing leaves a terminal
            status), or the current one is not ``expected``.
        """
        sweep_id = parse_sweep_id(sweep_id)
        _check_status(status)
        with self._transaction() as connection:
            current = self._row(connection, sweep_id)["status"]
            if status not in _TRANSITIONS[current] or expected not in (None, current):
                raise InvalidTransition(f"sweep {sweep_id}: cannot go from {current} to {status}")
            now = _now()
            connection.execute(
                "UPDATE sweeps SET status = ?, "
                "started_at = CASE WHEN ? = 'running' THEN COALESCE(started_at, ?) "
                "ELSE started_at END, "
                "finished_at = CASE WHEN ? THEN ? ELSE finished_at END WHERE id = ?",
                (status, status, now, status in TERMINAL, now, str(sweep_id)),
            )
            return self._record(self._row(connection, sweep_id))

    def claim(self, sweep_id: uuid.UUID | str, runner: str) -> SweepRecord | None:
        """Take a queued sweep up for ``runner``: running, one more run; None unless it
        was queued (cancelled, purged or taken up meanwhile).

        Parameters
        ----------
        runner : str
            Who runs it, until ``release``: the coordinating process.
        """
        sweep_id = parse_sweep_id(sweep_id)
        with self._transaction() as connection:
            taken = connection.execute(
                "UPDATE sweeps SET status = 'running', started_at = COALESCE(started_at, ?), "
                "runs = runs + 1, runner = ? WHERE id = ? AND status = 'queued'",
                (_now(), runner, str(sweep_id))).rowcount
            return self._record(self._row(connection, sweep_id)) if taken else None

    def release(self, sweep_id: uuid.UUID | str, runner: str) -> None:
        """``runner`` has stopped writing to the sweep's store (nothing if it is gone)."""
        with self._connection() as connection:
            connection.execute("UPDATE sweeps SET runner = NULL WHERE id = ? AND runner = ?",
                               (str(parse_sweep_id(sweep_id)), runner))

    def release_all(self) -> None:
        """Forget every runner: a new coordinator knows that no other is alive."""
        with self._connection() as connection:
            connection.execute("UPDATE sweeps SET runner = NULL WHERE runner IS NOT NULL")

    def requeue(self, sweep_id: uuid.UUID | str) -> SweepRecord:
        """Queue a failed or cancelled sweep again, to resume from its store.

        The one way out of a terminal status: finished_at, the failed count and the
        errors of the earlier attempt are cleared; started_at is kept.

        Raises
        ------
        InvalidTransition
            If the sweep is queued, running or has succeeded.
        """
        sweep_id = parse_sweep_id(sweep_id)
        with self._transaction() as connection:
            current = self._row(connection, sweep_id)["status"]
            if current not in ("failed", "cancelled"):
                raise InvalidTransition(f"sweep {sweep_id}: only a failed or cancelled sweep can "
                                        f"be retried, this one is {current}")
            connection.execute(
                "UPDATE sweeps SET status = 'queued', finished_at = NULL, failed = 0, "
                "errors = '[]' WHERE id = ?", (str(sweep_id),))
            return self._record(self._row(connection, sweep_id))

    def set_progress(self, sweep_id: uuid.UUID | str, *, done: int | None = None,
                     total: int | None = None, failed: int | None = None) -> None:
        """Set any of the progress counts; counts left as None keep their value."""
        sweep_id = parse_sweep_id(sweep_id)
        with self._connection() as connection:
            changed = connection.execute(
                "UPDATE sweeps SET done = COALESCE(?, done), total = COALESCE(?, total), "
                "failed = COALESCE(?, failed) WHERE id = ?",
                (done, total, failed, str(sweep_id)),
            ).rowcount
        if not changed:
            raise SweepNotFound(str(sweep_id))

    def add_error(self, sweep_id: uuid.UUID | str, error: Any) -> None:
        """Append a JSON-compatible entry (a message, or a dict naming the cell)."""
        sweep_id = parse_sweep_id(sweep_id)
        with self._transaction() as connection:
            errors = json.loads(self._row(connection, sweep_id)["errors"])
            errors.append(error)
            connection.execute("UPDATE sweeps SET errors = ? WHERE id = ?",
                               (json.dumps(errors), str(sweep_id)))

    def delete(self, sweep_id: uuid.UUID | str) -> None:
        """Forget the sweep (its files are ``DataRoot.purge``'s business)."""
        sweep_id = parse_sweep_id(sweep_id)
        with self._connection() as connection:
            if not connection.execute("DELETE FROM sweeps WHERE id = ?", (str(sweep_id),)).rowcount:
                raise SweepNotFound(str(sweep_id))

    def queue(self) -> list[tuple[uuid.UUID, str]]:
        """(id, status) of the queued and running sweeps, oldest first: what the
        coordinator polls for (the records without their sweep files)."""
        with self._connection() as connection:
            rows = connection.execute(
                "SELECT id, status FROM sweeps WHERE status IN ('queued', 'running') ORDER BY seq"
            ).fetchall()
        return [(uuid.UUID(row["id"]), row["status"]) for row in rows]

    def unfinished(self) -> list[SweepRecord]:
        """Queued and running sweeps, oldest first: what a restarted service takes up."""
        with self._connection() as connection:
            rows = connection.execute(
                "SELECT * FROM sweeps WHERE status IN ('queued', 'running') ORDER BY seq"
            ).fetchall()
        return [self._record(row) for row in rows]

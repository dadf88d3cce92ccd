"""The job store: one SQLite database (WAL) in the data directory.

It holds what a job is and which state it is in; which shards exist is the job directory's
manifest's business. WAL lets the status endpoints read while a job thread writes, and every
state change is a single `UPDATE ... WHERE state IN (allowed sources)`, so two threads racing
(a cancel and a finishing job) cannot both win.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
import uuid
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .states import JobState, sources

DB_NAME = "tcgen.db"
SCHEMA_VERSION = 1
_SCHEMA = f"""
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY,
    state TEXT NOT NULL CHECK (state IN ({", ".join(repr(s.value) for s in JobState)})),
    n INTEGER NOT NULL,
    shard_size INTEGER NOT NULL,
    seed INTEGER NOT NULL,
    config TEXT NOT NULL,
    generator TEXT NOT NULL,
    schema_version INTEGER NOT NULL,
    created REAL NOT NULL,
    started REAL,
    finished REAL,
    done INTEGER NOT NULL DEFAULT 0,
    shards_done INTEGER NOT NULL DEFAULT 0,
    cancel_requested INTEGER NOT NULL DEFAULT 0,
    error TEXT
);
CREATE INDEX IF NOT EXISTS jobs_by_state ON jobs (state);
PRAGMA user_version = {SCHEMA_VERSION};
"""


class StoreError(RuntimeError):
    """The database cannot be opened or is of another version."""


@dataclass(frozen=True)
class Job:
    """One row of the store."""

    id: str
    state: JobState
    n: int
    shard_size: int
    seed: int
    config: dict[str, Any]
    generator: str
    schema_version: int
    created: float
    started: float | None
    finished: float | None
    done: int
    shards_done: int
    cancel_requested: bool
    error: str | None

    @property
    def shards_total(self) -> int:
        return -(-self.n // self.shard_size)

    @classmethod
    def from_row(cls, row: sqlite3.Row) -> Job:
        d = dict(row)
        d["state"] = JobState(d["state"])
        d["config"] = json.loads(d["config"])
        d["cancel_requested"] = bool(d["cancel_requested"])
        return cls(**d)


class JobStore:
    """Thread-safe access to the jobs table (one connection per thread)."""

    def __init__(self, data_dir: str | Path) -> None:
        self.path = Path(data_dir) / DB_NAME
        self._local = threading.local()
        self._all: list[sqlite3.Connection] = []
        self._lock = threading.Lock()
        db = self._db()
        version = db.execute("PRAGMA user_version").fetchone()[0]
        if version not in (0, SCHEMA_VERSION):
            raise StoreError(f"{self.path} is job store version {version}, not {SCHEMA_VERSION}")
        db.executescript(_SCHEMA)

    def _db(self) -> sqlite3.Connection:
        db: sqlite3.Connection | None = getattr(self._local, "db", None)
        if db is None:
            try:
                # used by its own thread only; another may close it at shutdown
                db = sqlite3.connect(
                    self.path, timeout=10, isolation_level=None, check_same_thread=False
                )
                db.row_factory = sqlite3.Row
                db.execute("PRAGMA journal_mode=WAL")
                db.execute("PRAGMA synchronous=FULL")  # a state change survives power loss too
            except sqlite3.Error as e:
                raise StoreError(f"cannot open the job store {self.path}: {e}") from e
            self._local.db = db
            with self._lock:
                self._all.append(db)
        return db

    def close(self) -> None:
        with self._lock:
            for db in self._all:
                db.close()
            self._all.clear()
        self._local = threading.local()

    def create(
        self, n: int, shard_size: int, seed: int, config: dict[str, Any], generator: str,
        schema_version: int,
    ) -> Job:  # fmt: skip
        job_id = uuid.uuid4().hex[:12]
        self._db().execute(
            "INSERT INTO jobs (id, state, n, shard_size, seed, config, generator, "
            "schema_version, created) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (job_id, JobState.QUEUED.value, n, shard_size, seed, json.dumps(config), generator,
             schema_version, time.time()),
        )  # fmt: skip
        job = self.get(job_id)
        assert job is not None
        return job

    def get(self, job_id: str) -> Job | None:
        row = self._db().execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone()
        return Job.from_row(row) if row else None

    def jobs(self, state: JobState | None = None) -> list[Job]:
        """Jobs in creation order (the queue's order), optionally of one state."""
        if state is None:
            rows = self._db().execute("SELECT * FROM jobs ORDER BY rowid").fetchall()
        else:
            rows = (
                self._db()
                .execute("SELECT * FROM jobs WHERE state = ? ORDER BY rowid", (state.value,))
                .fetchall()
            )
        return [Job.from_row(r) for r in rows]

    def counts(self) -> dict[JobState, int]:
        rows = self._db().execute("SELECT state, COUNT(*) FROM jobs GROUP BY state").fetchall()
        got = {JobState(s): c for s, c in rows}
        return {s: got.get(s, 0) for s in JobState}

    def move(
        self,
        job_id: str,
        to: JobState,
        *,
        only_from: Iterable[JobState] | None = None,
        **fields: Any,
    ) -> Job | None:
        """Change the state if the transition is allowed from where the job is now (and it is
        in `only_from`, if given); returns the updated job, or None when it is not."""
        narrow = None if only_from is None else set(only_from)
        allowed = [s.value for s in sources(to) if narrow is None or s in narrow]
        sets = ["state = ?"] + [f"{k} = ?" for k in fields]
        cur = self._db().execute(
            f"UPDATE jobs SET {', '.join(sets)} WHERE id = ? "
            f"AND state IN ({', '.join('?' * len(allowed))})",
            (to.value, *fields.values(), job_id, *allowed),
        )
        return self.get(job_id) if cur.rowcount else None

    def request_cancel(self, job_id: str) -> None:
        """Mark a job's cancel as asked for, durably: a restart then cancels instead of resuming."""
        self._db().execute(
            "UPDATE jobs SET cancel_requested = 1 WHERE id = ? AND state IN (?, ?)",
            (job_id, JobState.QUEUED.value, JobState.RUNNING.value),
        )

    def set_progress(self, job_id: str, done: int, shards_done: int) -> None:
        self._db().execute(
            "UPDATE jobs SET done = ?, shards_done = ? WHERE id = ?", (done, shards_done, job_id)
        )

    def recover(self) -> list[Job]:
        """After a restart: jobs left running go back to the queue (or to cancelled, if that
        was asked for). Returns the jobs it moved."""
        moved = []
        for job in self.jobs(JobState.RUNNING):
            if job.cancel_requested:
                got = self.move(job.id, JobState.CANCELLED, finished=time.time())
            else:
                got = self.move(job.id, JobState.QUEUED)
            if got:
                moved.append(got)
        return moved

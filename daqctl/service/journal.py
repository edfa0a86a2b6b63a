"""The job journal: SQLite in WAL mode with ``synchronous=FULL``, in the service's state directory.

Every state change is committed before it is announced; the journal also keeps the facts that
must outlive the process (a clean shutdown, the e-stop latch, the corners). The e-stop's writes
have a connection and lock of their own (:mod:`daqctl.service.estop`). Why these settings:
docs/internals/service.md (The journal).
"""

from __future__ import annotations

import json
import sqlite3
import threading
import uuid
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from daqctl.service.errors import IdempotencyConflict
from daqctl.service.models import ErrorInfo, Job, JobState

SCHEMA_VERSION = 2

_SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    id TEXT NOT NULL UNIQUE,
    state TEXT NOT NULL,
    name TEXT,
    sequence TEXT NOT NULL,
    body_sha256 TEXT NOT NULL,
    idempotency_key TEXT,
    submitted_by TEXT,
    created_at TEXT NOT NULL,
    started_at TEXT,
    finished_at TEXT,
    summary TEXT,
    error TEXT,
    -- an Idempotency-Key is the submitter's own: two principals may use the same one
    UNIQUE (submitted_by, idempotency_key)
);
CREATE INDEX IF NOT EXISTS jobs_state ON jobs(state);
CREATE TABLE IF NOT EXISTS kv (key TEXT PRIMARY KEY, value TEXT NOT NULL);
"""

_COLUMNS = (
    "id, state, name, sequence, idempotency_key, submitted_by, created_at, started_at, finished_at, summary, error"
)


#: How long an ordinary write waits for another writer (another process on the file), s.
BUSY_TIMEOUT_S = 10.0

#: The journal's file name in the service's state directory.
JOURNAL_FILE = "journal.sqlite3"

#: Bytes the WAL file is cut back to after a checkpoint (it otherwise keeps its largest size).
WAL_SIZE_LIMIT = 16 * 1024 * 1024


def _connect(path: Path) -> sqlite3.Connection:
    # isolation_level=None: explicit BEGIN/COMMIT, so each method is one transaction.
    db = sqlite3.connect(str(path), isolation_level=None, check_same_thread=False, timeout=BUSY_TIMEOUT_S)
    # Before WAL, which writes the file's header: a new journal hands the pages that retention
    # frees back to the file system (daqctl.service.retention); an existing one is unchanged.
    db.execute("PRAGMA auto_vacuum=INCREMENTAL")
    db.execute("PRAGMA journal_mode=WAL")
    db.execute(f"PRAGMA journal_size_limit={WAL_SIZE_LIMIT}")
    db.execute("PRAGMA synchronous=FULL")
    db.execute("PRAGMA foreign_keys=ON")
    return db


def connect(path: Path) -> sqlite3.Connection:
    """A connection set up as the journal's own (WAL, ``synchronous=FULL``, 10 s busy timeout), for helpers.

    :mod:`daqctl.service.retention` prunes on one of its own, so that it never holds the
    journal's locks (the loop's or the e-stop's) while it works.
    """
    return _connect(path)


def utc_now() -> str:
    """Now, ISO 8601 UTC with milliseconds (sortable as text)."""
    return datetime.now(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


@dataclass(frozen=True)
class Recovery:
    """What :meth:`Journal.recover` found from the previous run."""

    unclean: bool
    interrupted: list[str]
    queued: list[str]
    estop_reason: str | None
    corners: dict[str, str] | None


class Journal:
    """Durable record of every job and of the service's safety state.

    Args:
        path: The SQLite file (its directory is created).
    """

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._lock = threading.Lock()
        self._db = _connect(path)
        version = int(self._db.execute("PRAGMA user_version").fetchone()[0])
        if version > SCHEMA_VERSION:
            raise RuntimeError(f"{path}: journal schema {version} is newer than this daqctl ({SCHEMA_VERSION})")
        if version == 1:
            self._migrate_from_1()
        self._db.executescript(_SCHEMA)
        self._db.execute(f"PRAGMA user_version={SCHEMA_VERSION}")
        self._estop_lock = threading.Lock()
        self._estop_db = _connect(path)
        #: The ``seq`` of the last job committed by :meth:`add_job` (or found on opening): read
        #: without a lock by the e-stop, whose latch fails the jobs queued up to it.
        self.last_job_seq = int(self._db.execute("SELECT COALESCE(MAX(seq), 0) FROM jobs").fetchone()[0])

    def _migrate_from_1(self) -> None:
        """Schema 1 → 2: idempotency keys unique per submitter, not across the service (one transaction)."""
        columns = (
            "seq, id, state, name, sequence, body_sha256, idempotency_key, submitted_by, created_at, "
            "started_at, finished_at, summary, error"
        )
        with self._tx():
            self._db.execute("ALTER TABLE jobs RENAME TO jobs_v1")
            self._db.execute("DROP INDEX IF EXISTS jobs_state")
            for statement in _SCHEMA.split(";"):
                if "CREATE TABLE IF NOT EXISTS jobs" in statement:
                    self._db.execute(statement)
            self._db.execute(f"INSERT INTO jobs({columns}) SELECT {columns} FROM jobs_v1")
            self._db.execute("DROP TABLE jobs_v1")
            self._db.execute("PRAGMA user_version=2")

    @contextmanager
    def _tx(self, *, estop: bool = False) -> Iterator[None]:
        """One write transaction under the lock: BEGIN IMMEDIATE … COMMIT (ROLLBACK on error).

        ``estop``: on the e-stop's own connection and lock (see the module docstring).
        """
        lock, db = (self._estop_lock, self._estop_db) if estop else (self._lock, self._db)
        with lock:
            db.execute("BEGIN IMMEDIATE")
            try:
                yield
            except BaseException:
                db.execute("ROLLBACK")
                raise
            db.execute("COMMIT")

    def close(self) -> None:
        """Checkpoint and close (the WAL is folded back into the database file)."""
        with self._estop_lock:
            self._estop_db.close()
        with self._lock:
            try:
                self._db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
            finally:
                self._db.close()

    # ---- facts ------------------------------------------------------------------------

    def _get(self, key: str) -> str | None:
        row = self._db.execute("SELECT value FROM kv WHERE key = ?", (key,)).fetchone()
        return None if row is None else str(row[0])

    def _put(self, key: str, value: str | None, *, db: sqlite3.Connection | None = None) -> None:
        db = db or self._db
        if value is None:
            db.execute("DELETE FROM kv WHERE key = ?", (key,))
        else:
            db.execute(
                "INSERT INTO kv(key, value) VALUES(?, ?) ON CONFLICT(key) DO UPDATE SET value = excluded.value",
                (key, value),
            )

    def set_estop(self, reason: str | None) -> None:
        """Persist the e-stop latch (``None``: cleared), so a restart cannot clear it silently.

        On the e-stop's own connection: callable from any thread, never behind the loop's writes.
        Waits as long as any write for another writer (the service's start; the e-stop itself
        uses :meth:`commit_latch`, bounded).
        """
        with self._estop_lock:
            self._estop_db.execute(f"PRAGMA busy_timeout = {int(BUSY_TIMEOUT_S * 1000)}")
        with self._tx(estop=True):
            self._put("estop_reason", reason, db=self._estop_db)

    def event_ids_reserved(self) -> int:
        """The highest event id a run has reserved (0 before any): the next run starts after it."""
        with self._lock:
            value = self._get("event_ids_reserved")
        return int(value) if value is not None else 0

    def reserve_event_ids(self, up_to: int) -> None:
        """Make "event ids up to ``up_to`` are taken" durable (before any of them is used)."""
        with self._tx():
            self._put("event_ids_reserved", str(up_to))

    def estop_reason(self) -> str | None:
        """The latch as committed (``None``: not latched)."""
        with self._lock:
            return self._get("estop_reason")

    def set_corners(self, corners: dict[str, str]) -> None:
        """Persist the MPMs' tracked corners (the compiler starts the next sequence from them)."""
        with self._tx():
            self._put("corners", json.dumps(corners, sort_keys=True))

    def nidaqmx_owner(self, device_key: str) -> str | None:
        """The owner id the service held the card under on ``device_key`` (NI driver), if any."""
        with self._lock:
            return self._get(f"nidaqmx_owner:{device_key}")

    def set_nidaqmx_owner(self, device_key: str, owner_id: str | None) -> None:
        """Persist (``None``: forget) the owner id of the card on ``device_key``, before the card is written."""
        with self._tx():
            self._put(f"nidaqmx_owner:{device_key}", owner_id)

    def mark_clean_shutdown(self) -> None:
        """Record that the service stopped on purpose with its outputs at 0 V."""
        with self._tx():
            self._put("shutdown", "clean")

    def recover(self) -> Recovery:
        """Start a run: mark jobs left ``running`` as ``interrupted`` and report the previous run's state.

        A previous run that did not record a clean shutdown (crash, ``kill -9``, power cut)
        is reported as ``unclean``; the caller latches the e-stop. From here on the run is
        "unclean" until :meth:`mark_clean_shutdown`.
        """
        now = utc_now()
        with self._tx():
            shutdown = self._get("shutdown")
            has_jobs = self._db.execute("SELECT 1 FROM jobs LIMIT 1").fetchone() is not None
            unclean = shutdown == "running" or (shutdown is None and has_jobs)
            rows = self._db.execute("SELECT id FROM jobs WHERE state = 'running' ORDER BY seq").fetchall()
            interrupted = [str(r[0]) for r in rows]
            err = ErrorInfo(
                code="service.interrupted",
                message="the service stopped while this job was playing; outputs were zeroed on restart",
            )
            for job_id in interrupted:
                self._db.execute(
                    "UPDATE jobs SET state = 'interrupted', finished_at = ?, error = ? WHERE id = ?",
                    (now, err.model_dump_json(), job_id),
                )
            queued = [
                str(r[0])
                for r in self._db.execute("SELECT id FROM jobs WHERE state = 'queued' ORDER BY seq").fetchall()
            ]
            estop = self._get("estop_reason")
            corners_text = self._get("corners")
            self._put("shutdown", "running")
        corners = json.loads(corners_text) if corners_text else None
        return Recovery(
            unclean=unclean,
            interrupted=interrupted,
            queued=queued,
            estop_reason=estop,
            corners=corners if isinstance(corners, dict) else None,
        )

    # ---- jobs ---------------------------------------------------------------------------

    def add_job(
        self,
        *,
        sequence_text: str,
        body_sha256: str,
        name: str | None,
        idempotency_key: str | None,
        submitted_by: str | None,
    ) -> tuple[Job, bool]:
        """Commit a new queued job, or return the one already submitted under ``idempotency_key``.

        ``sequence_text`` is the canonical document (:func:`daqctl.service.checks.canonical`).

        Returns:
            The job, and whether it was created now.

        Raises:
            IdempotencyConflict: the key was used with a different body.
        """
        with self._tx():
            if idempotency_key is not None:
                row = self._db.execute(
                    "SELECT id, body_sha256 FROM jobs WHERE idempotency_key = ? AND submitted_by IS ?",
                    (idempotency_key, submitted_by),
                ).fetchone()
                if row is not None:  # a concurrent twin committed first
                    if row[1] != body_sha256:
                        raise IdempotencyConflict(
                            f"Idempotency-Key {idempotency_key!r} was already used for job {row[0]} with a "
                            "different body",
                            code="idempotency.conflict",
                        )
                    job = self._job(str(row[0]))
                    assert job is not None
                    return job, False
            job_id = uuid.uuid4().hex
            cur = self._db.execute(
                "INSERT INTO jobs(id, state, name, sequence, body_sha256, idempotency_key, submitted_by, created_at)"
                " VALUES(?, 'queued', ?, ?, ?, ?, ?, ?)",
                (
                    job_id,
                    name,
                    sequence_text,
                    body_sha256,
                    idempotency_key,
                    submitted_by,
                    utc_now(),
                ),
            )
            job = self._job(job_id)
            assert job is not None
            seq = int(cur.lastrowid or 0)
        self.last_job_seq = max(self.last_job_seq, seq)  # committed: an e-stop from now on fails it
        return job, True

    def find_by_key(self, idempotency_key: str, body_sha256: str, *, submitted_by: str) -> Job | None:
        """The job ``submitted_by`` submitted under ``idempotency_key``, if any (keys are per principal).

        Raises:
            IdempotencyConflict: it was submitted with a different body.
        """
        with self._lock:
            row = self._db.execute(
                "SELECT id, body_sha256 FROM jobs WHERE idempotency_key = ? AND submitted_by IS ?",
                (idempotency_key, submitted_by),
            ).fetchone()
            if row is None:
                return None
            if row[1] != body_sha256:
                raise IdempotencyConflict(
                    f"Idempotency-Key {idempotency_key!r} was already used for job {row[0]} with a different body",
                    code="idempotency.conflict",
                )
            return self._job(str(row[0]))

    def requeue(self, job_id: str) -> Job | None:
        """``running`` → ``queued`` for a job stopped before it touched the hardware."""
        with self._tx():
            cur = self._db.execute(
                "UPDATE jobs SET state = 'queued', started_at = NULL WHERE id = ? AND state = 'running'", (job_id,)
            )
            return self._job(job_id) if cur.rowcount == 1 else None

    def get(self, job_id: str, *, with_sequence: bool = False) -> Job | None:
        """One job, or ``None``."""
        with self._lock:
            return self._job(job_id, with_sequence=with_sequence)

    def list_jobs(self, *, state: JobState | None = None, limit: int = 100, offset: int = 0) -> tuple[list[Job], int]:
        """Jobs newest first, and how many match."""
        where, args = ("WHERE state = ?", [state]) if state else ("", [])
        with self._lock:
            total = int(self._db.execute(f"SELECT COUNT(*) FROM jobs {where}", args).fetchone()[0])
            rows = self._db.execute(
                f"SELECT {_COLUMNS} FROM jobs {where} ORDER BY seq DESC LIMIT ? OFFSET ?", [*args, limit, offset]
            ).fetchall()
        return [_row_job(r, with_sequence=False) for r in rows], total

    def count_by_state(self) -> dict[str, int]:
        """Jobs per state (the ``/metrics`` gauge)."""
        with self._lock:
            rows = self._db.execute("SELECT state, COUNT(*) FROM jobs GROUP BY state").fetchall()
        return {str(s): int(n) for s, n in rows}

    def mark_running(self, job_id: str) -> Job | None:
        """``queued`` → ``running``; ``None`` if the job is no longer queued (cancelled meanwhile)."""
        with self._tx():
            cur = self._db.execute(
                "UPDATE jobs SET state = 'running', started_at = ? WHERE id = ? AND state = 'queued'",
                (utc_now(), job_id),
            )
            return self._job(job_id) if cur.rowcount == 1 else None

    def finish(
        self,
        job_id: str,
        state: JobState,
        *,
        summary_json: str | None = None,
        error: ErrorInfo | None = None,
        from_states: Iterable[JobState] = ("queued", "running"),
    ) -> Job | None:
        """Move a job to a terminal state; ``None`` if it was not in one of ``from_states``."""
        froms = list(from_states)
        marks = ", ".join("?" for _ in froms)
        with self._tx():
            cur = self._db.execute(
                f"UPDATE jobs SET state = ?, finished_at = ?, summary = COALESCE(?, summary), error = ? "
                f"WHERE id = ? AND state IN ({marks})",
                (state, utc_now(), summary_json, error.model_dump_json() if error else None, job_id, *froms),
            )
            return self._job(job_id) if cur.rowcount == 1 else None

    def commit_latch(self, reason: str | None, *, fail_up_to_seq: int, error: ErrorInfo, timeout_s: float) -> list[Job]:
        """The e-stop's durable part: persist the latch (``None``: cleared) and fail the jobs queued before it.

        One transaction on the e-stop's own connection, waiting at most ``timeout_s`` for another
        writer (another process may hold the file): the caller, the e-stop's committer thread,
        tries again in the background. Once committed nothing queued up to ``fail_up_to_seq``
        can start, and a restart comes up latched.

        Returns:
            The jobs failed now, in submission order.

        Raises:
            sqlite3.Error: the file stayed locked for ``timeout_s``, or could not be written.
        """
        with self._estop_lock:
            db = self._estop_db
            db.execute(f"PRAGMA busy_timeout = {max(1, int(timeout_s * 1000))}")
            db.execute("BEGIN IMMEDIATE")
            try:
                self._put("estop_reason", reason, db=db)
                failed = self._fail_queued(db, error, fail_up_to_seq) if fail_up_to_seq > 0 else []
            except BaseException:
                db.execute("ROLLBACK")
                raise
            try:
                db.execute("COMMIT")
            except BaseException:
                if db.in_transaction:
                    db.execute("ROLLBACK")
                raise
            return failed

    def fail_if_queued_up_to(self, job_id: str, up_to_seq: int, error: ErrorInfo) -> Job | None:
        """Fail ``job_id`` if it is still queued and was committed at or before ``up_to_seq``.

        The worker asks this before it plays a job: an e-stop fails the jobs queued before it
        even while its own commit is still being retried (the latch holds in memory).
        """
        with self._tx():
            row = self._db.execute(
                "UPDATE jobs SET state = 'failed', finished_at = ?, error = ? "
                "WHERE id = ? AND state = 'queued' AND seq <= ? RETURNING id",
                (utc_now(), error.model_dump_json(), job_id, up_to_seq),
            ).fetchone()
            return self._job(job_id) if row is not None else None

    @staticmethod
    def _fail_queued(db: sqlite3.Connection, error: ErrorInfo, up_to_seq: int) -> list[Job]:
        """Inside a transaction on ``db``: every job queued up to ``up_to_seq`` to ``failed``, in submission order.

        One statement (``RETURNING``). Jobs committed after the e-stop (a higher ``seq``) are
        not failed: they wait for the reset.
        """
        rows = db.execute(
            f"UPDATE jobs SET state = 'failed', finished_at = ?, error = ? WHERE state = 'queued' AND seq <= ? "
            f"RETURNING seq, {_COLUMNS}",
            (utc_now(), error.model_dump_json(), up_to_seq),
        ).fetchall()
        return [_row_job(tuple(r[1:]), with_sequence=False) for r in sorted(rows, key=lambda r: int(r[0]))]

    def queued_ids(self) -> list[str]:
        """Ids of queued jobs in submission order."""
        with self._lock:
            return [
                str(r[0])
                for r in self._db.execute("SELECT id FROM jobs WHERE state = 'queued' ORDER BY seq").fetchall()
            ]

    def _job(self, job_id: str, *, with_sequence: bool = False) -> Job | None:
        row = self._db.execute(f"SELECT {_COLUMNS} FROM jobs WHERE id = ?", (job_id,)).fetchone()
        return None if row is None else _row_job(row, with_sequence=with_sequence)

    def sequence_of(self, job_id: str) -> dict[str, Any] | None:
        """The stored sequence document of a job."""
        with self._lock:
            row = self._db.execute("SELECT sequence FROM jobs WHERE id = ?", (job_id,)).fetchone()
        if row is None:
            return None
        doc: dict[str, Any] = json.loads(row[0])
        return doc


def _document(doc: dict[str, Any] | None) -> dict[str, Any]:
    """The stored document as the job's ``sequence`` or, for a trajectory job, its ``trajectory``."""
    if doc is not None and set(doc) == {"trajectory"}:
        return {"sequence": None, "trajectory": doc["trajectory"]}
    return {"sequence": doc}


def _row_job(row: tuple[Any, ...], *, with_sequence: bool) -> Job:
    (job_id, state, name, sequence, key, by, created, started, finished, summary, error) = row
    return Job.model_validate(
        {
            "id": job_id,
            "state": state,
            "name": name,
            "idempotency_key": key,
            "submitted_by": by,
            "created_at": created,
            "started_at": started,
            "finished_at": finished,
            "summary": json.loads(summary) if summary else None,
            "error": json.loads(error) if error else None,
            **_document(json.loads(sequence) if with_sequence else None),
        }
    )


class JournalHeatStore:
    """The coils' heat (:class:`daqctl.safety.heat.HeatStore`) in the journal's kv table, committed like every fact.

    The service and the CLI's ``--state-dir`` share it through the same SQLite file.
    """

    KEY = "heat"

    def __init__(self, journal: Journal) -> None:
        self._journal = journal

    def load(self) -> dict[str, Any] | None:
        """The stored document (``{"unreadable": …}`` if it is not JSON: taken as hot), or ``None``."""
        j = self._journal
        with j._lock:
            text = j._get(self.KEY)
        if text is None:
            return None
        try:
            value = json.loads(text)
        except ValueError:
            return {"unreadable": text[:80]}
        return value if isinstance(value, dict) else {"unreadable": text[:80]}

    def save(self, document: dict[str, Any]) -> None:
        """Commit ``document`` (fsync'd: ``synchronous=FULL``)."""
        text = json.dumps(document, sort_keys=True, allow_nan=False)
        j = self._journal
        with j._tx():
            j._put(self.KEY, text)

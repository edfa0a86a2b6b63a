"""Journal retention: finished jobs dropped by age and by count, their pages handed back, in short transactions.

Only terminal jobs are deleted (the state checked inside each transaction), never the ``kv`` facts
(latch, heat, corners, event ids). Each batch commits on a connection of its own, so the e-stop's
latch and the scheduler's commits wait at most one batch for SQLite's writer lock. Why, and the
steps of a prune: docs/internals/service.md (Journal retention).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import sqlite3
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

from daqctl.service.journal import JOURNAL_FILE, connect
from daqctl.service.models import TERMINAL_STATES

log = logging.getLogger("daqctl.service.retention")

_TERMINAL = tuple(sorted(TERMINAL_STATES))
_IN_TERMINAL = f"state IN ({', '.join('?' for _ in _TERMINAL)})"


@dataclass(frozen=True)
class RetentionPolicy:
    """What the journal keeps of finished jobs (``None``: no limit of that kind).

    Args:
        keep_days: Finished jobs that finished longer ago than this are deleted.
        keep_jobs: Beyond the newest ``keep_jobs`` finished jobs, older finished ones are deleted.
        batch_rows: Rows deleted per transaction (how long another writer may wait).
        vacuum_pages: Pages handed back to the file system per transaction.
    """

    keep_days: float | None = 90.0
    keep_jobs: int | None = 100_000
    batch_rows: int = 50
    vacuum_pages: int = 64

    def __post_init__(self) -> None:
        if self.keep_days is not None and not self.keep_days > 0:
            raise ValueError(f"keep_days must be > 0 (or None), not {self.keep_days}")
        if self.keep_jobs is not None and self.keep_jobs < 1:
            raise ValueError(f"keep_jobs must be >= 1 (or None), not {self.keep_jobs}")
        if self.batch_rows < 1 or self.vacuum_pages < 1:
            raise ValueError("batch_rows and vacuum_pages must be >= 1")


@dataclass(frozen=True)
class PruneReport:
    """What one prune did."""

    deleted_jobs: int
    kept_jobs: int
    freed_pages: int
    transactions: int
    longest_transaction_s: float
    file_bytes: int
    duration_s: float


def _iso(t: datetime) -> str:
    """The journal's timestamp format (:func:`daqctl.service.journal.utc_now`), sortable as text."""
    return t.astimezone(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def _file_bytes(path: Path) -> int:
    return sum(p.stat().st_size for p in (path, Path(f"{path}-wal")) if p.exists())


class _Transactions:
    """How many transactions a prune took and how long the longest held the writer lock."""

    def __init__(self) -> None:
        self.count = 0
        self.longest_s = 0.0

    @contextlib.contextmanager
    def timed(self) -> Iterator[None]:
        """Count one transaction and time it."""
        t0 = time.perf_counter()
        yield
        self.count += 1
        self.longest_s = max(self.longest_s, time.perf_counter() - t0)


def prune(
    path: Path,
    policy: RetentionPolicy,
    *,
    now: datetime | None = None,
    should_stop: Callable[[], bool] | None = None,
    vacuum: bool = True,
) -> PruneReport:
    """Delete the finished jobs ``policy`` does not keep, batch by batch, then hand freed pages back.

    Args:
        path: The journal's SQLite file.
        policy: What to keep.
        now: The present (tests); default the wall clock.
        should_stop: Asked between transactions; ``True`` ends the prune there (shutdown).
        vacuum: Hand the freed pages back (``auto_vacuum=INCREMENTAL`` journals only).
    """
    t_start = time.perf_counter()
    now = now or datetime.now(UTC)
    cutoff = _iso(now - timedelta(days=policy.keep_days)) if policy.keep_days is not None else ""
    stop = should_stop or (lambda: False)
    tx = _Transactions()
    freed = 0
    db = connect(path)
    try:
        deleted = _delete_finished(db, policy, cutoff, _count_cut(db, policy.keep_jobs), stop, tx)
        if vacuum and int(db.execute("PRAGMA auto_vacuum").fetchone()[0]) == 2:
            freed = _hand_back_pages(db, policy.vacuum_pages, stop, tx)
        db.execute("PRAGMA wal_checkpoint(PASSIVE)")  # never waits for a reader or a writer
        kept = int(db.execute("SELECT COUNT(*) FROM jobs").fetchone()[0])
    finally:
        db.close()
    report = PruneReport(
        deleted_jobs=deleted,
        kept_jobs=kept,
        freed_pages=freed,
        transactions=tx.count,
        longest_transaction_s=round(tx.longest_s, 6),
        file_bytes=_file_bytes(path),
        duration_s=round(time.perf_counter() - t_start, 6),
    )
    if deleted or freed:
        log.info(
            "journal pruned: %d finished job(s) deleted, %d page(s) freed",
            deleted,
            freed,
            extra={"event": "journal.pruned", **asdict(report)},
        )
    return report


def _count_cut(db: sqlite3.Connection, keep_jobs: int | None) -> int:
    """The ``seq`` below which finished jobs are beyond the newest ``keep_jobs`` (0: none are)."""
    if keep_jobs is None:
        return 0
    row = db.execute(
        f"SELECT seq FROM jobs WHERE {_IN_TERMINAL} ORDER BY seq DESC LIMIT 1 OFFSET ?",
        (*_TERMINAL, keep_jobs - 1),
    ).fetchone()
    return int(row[0]) if row is not None else 0


def _delete_finished(
    db: sqlite3.Connection,
    policy: RetentionPolicy,
    cutoff: str,
    count_cut: int,
    stop: Callable[[], bool],
    tx: _Transactions,
) -> int:
    """Delete finished jobs older than ``cutoff`` or below ``count_cut``, ``batch_rows`` per transaction."""
    deleted = 0
    while not stop():
        with tx.timed():
            db.execute("BEGIN IMMEDIATE")
            try:
                # The state is checked in the same transaction as the delete: a job that is
                # queued or running now is never in the batch, whatever it was before.
                cur = db.execute(
                    f"DELETE FROM jobs WHERE seq IN (SELECT seq FROM jobs WHERE {_IN_TERMINAL} "
                    "AND (finished_at < ? OR seq < ?) ORDER BY seq LIMIT ?)",
                    (*_TERMINAL, cutoff, count_cut, policy.batch_rows),
                )
            except BaseException:
                db.execute("ROLLBACK")
                raise
            db.execute("COMMIT")
        deleted += cur.rowcount
        if cur.rowcount < policy.batch_rows:
            break
    return deleted


def _hand_back_pages(db: sqlite3.Connection, vacuum_pages: int, stop: Callable[[], bool], tx: _Transactions) -> int:
    """Hand the free pages back to the file system, ``vacuum_pages`` per transaction; how many went."""
    freed = 0
    free = int(db.execute("PRAGMA freelist_count").fetchone()[0])
    # Bounded: each round hands back up to vacuum_pages of what was free at the start.
    for _ in range(free // vacuum_pages + 1):
        if free == 0 or stop():
            break
        with tx.timed():
            # executescript steps the pragma to its end (execute would free one page).
            db.executescript(f"PRAGMA incremental_vacuum({int(vacuum_pages)})")
        left = int(db.execute("PRAGMA freelist_count").fetchone()[0])
        freed += free - left
        free = left
    return freed


def vacuum_full(path: Path) -> int:
    """Rewrite the journal with ``auto_vacuum=INCREMENTAL`` (service stopped): the file's new size in bytes.

    A full ``VACUUM`` holds SQLite's writer lock while it copies the whole file: never while the
    service runs (an e-stop's latch would wait behind it).
    """
    db = connect(path)
    try:
        db.execute("PRAGMA auto_vacuum=INCREMENTAL")
        db.execute("VACUUM")
        db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    finally:
        db.close()
    return _file_bytes(path)


class RetentionTask:
    """Runs :func:`prune` every ``every_s`` on a thread of its own, first soon after the service starts.

    Args:
        path: The journal's SQLite file.
        policy: What to keep.
        every_s: Seconds between prunes.
        first_after_s: Seconds after :meth:`start` before the first prune.
    """

    def __init__(self, path: Path, policy: RetentionPolicy, *, every_s: float, first_after_s: float = 60.0) -> None:
        self.path = path
        self.policy = policy
        self.every_s = every_s
        self.first_after_s = first_after_s
        self.last: PruneReport | None = None
        self._stop = threading.Event()
        self._task: asyncio.Task[None] | None = None

    def start(self) -> None:
        """Schedule the prunes on the running event loop (the work itself runs on a thread)."""
        self._task = asyncio.get_running_loop().create_task(self._run(), name="daqctl-retention")

    async def _run(self) -> None:
        delay = self.first_after_s
        while not self._stop.is_set():
            await asyncio.sleep(delay)
            delay = self.every_s
            try:
                self.last = await asyncio.to_thread(prune, self.path, self.policy, should_stop=self._stop.is_set)
            except sqlite3.Error:  # a busy or broken journal: try again next time, never stop the service
                log.exception("journal prune failed", extra={"event": "journal.prune_failed"})

    async def stop(self) -> None:
        """End the prunes: a running one stops after its current transaction."""
        self._stop.set()
        task = self._task
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task


def add_parser(sub: Any, command: Callable[[Any, str, str], argparse.ArgumentParser]) -> None:
    """``daqctl journal prune``: the service's retention by hand, with its defaults.

    ``command`` adds a subcommand the CLI's way (its ``--help`` ends with its examples).
    """
    j = command(sub, "journal", "the service's journal: prune finished jobs, hand back space")
    jsub = j.add_subparsers(dest="journal_command", required=True)
    p = jsub.add_parser(
        "prune",
        help="delete finished jobs beyond --keep-days / --keep-jobs (queued and running jobs, the e-stop "
        "latch and the heat are kept); safe while the service runs, except --vacuum",
    )
    p.add_argument("--state-dir", type=Path, default=Path("state"), help="the service's state directory")
    defaults = RetentionPolicy()
    p.add_argument("--keep-days", type=float, default=defaults.keep_days, help="default %(default)s")
    p.add_argument("--keep-jobs", type=int, default=defaults.keep_jobs, help="default %(default)s")
    p.add_argument(
        "--vacuum",
        action="store_true",
        help="then rewrite the file (VACUUM) so it shrinks and later prunes hand space back; service stopped",
    )
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=cmd_journal_prune)


def cmd_journal_prune(args: argparse.Namespace) -> int:
    """Prune the journal in ``--state-dir``; exit 2 when there is none."""
    path = args.state_dir / JOURNAL_FILE
    if not path.is_file():
        print(f"error: {path}: no journal there", file=sys.stderr)
        return 2
    try:
        policy = RetentionPolicy(keep_days=args.keep_days, keep_jobs=args.keep_jobs)
    except ValueError as e:
        print(f"error: --keep-days/--keep-jobs: {e}", file=sys.stderr)
        return 2
    report = prune(path, policy)
    out = asdict(report)
    if args.vacuum:
        out["file_bytes"] = vacuum_full(path)
    if args.json:
        print(json.dumps(out, sort_keys=True))
    else:
        print(
            f"{report.deleted_jobs} finished job(s) deleted, {report.kept_jobs} kept; "
            f"journal {out['file_bytes'] / 1e6:.2f} MB"
        )
    return 0

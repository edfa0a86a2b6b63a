"""The job queue and the one DAQ worker: jobs play one at a time, in the order the journal committed them.

:meth:`RigController.run` runs on a single-thread executor, the DAQ thread, so the event loop
keeps answering while a sequence plays. The queue is held while the e-stop is latched (the
latch holds and releases it). A job is checked again on the DAQ thread right before it plays
(the coils' heat and the corners may have changed since it was queued).
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, TypeVar

from daqctl.control import RigController
from daqctl.errors import EStopLatched, InterlockTripped
from daqctl.models import SequenceSummary
from daqctl.sequences import parse_sequence
from daqctl.service._announcer import Announcer
from daqctl.service._limits import SchedulerLimits, SchedulerStats
from daqctl.service._trajectory_jobs import TrajectoryJobs, is_trajectory_job
from daqctl.service._verdict import Circumstances, NotStarted, verdict
from daqctl.service.estop import EStopLatch, queued_error
from daqctl.service.journal import Journal
from daqctl.service.models import TERMINAL_STATES, Job

log = logging.getLogger("daqctl.service")

_T = TypeVar("_T")


@dataclass(frozen=True)
class _Before:
    """What the interlocks and the latch were as a job started (compared with what they are as it ends)."""

    latches: int
    latched: bool
    trips: int


class JobRunner:
    """Runs the queued jobs one at a time on the DAQ thread, and aborts the running one when asked.

    Args:
        controller: The rig's controller (played on the DAQ thread only).
        journal: Every state change of a job is committed here before it is announced.
        announcer: Where jobs' states are announced.
        latch: The e-stop (its cut-off fails the jobs queued before it; a fault latches it).
        trajectory_jobs: Plays trajectory jobs and checks the motion of sequence jobs.
        limits: The longest sequence (how long an abort is retried while a job compiles).
        stats: Where a job that an interlock failed at run time is counted.
    """

    def __init__(
        self,
        controller: RigController,
        journal: Journal,
        announcer: Announcer,
        latch: EStopLatch,
        trajectory_jobs: TrajectoryJobs,
        *,
        limits: SchedulerLimits,
        stats: SchedulerStats,
    ) -> None:
        self._controller = controller
        self._journal = journal
        self._announcer = announcer
        self._latch = latch
        self._trajectory_jobs = trajectory_jobs
        self._limits = limits
        self._stats = stats
        self._daq = ThreadPoolExecutor(max_workers=1, thread_name_prefix="daqctl-daq")
        self._queue: asyncio.Queue[str] = asyncio.Queue()
        self._clear = asyncio.Event()  # set: the queue may go on; cleared while the e-stop is latched
        self._worker: asyncio.Task[None] | None = None
        self._run_done = asyncio.Event()
        self._aborters: set[asyncio.Task[None]] = set()
        #: The job playing now (marked running in the journal, on the DAQ thread).
        self.running_id: str | None = None
        #: Jobs a cancel was asked for while they ran (or were about to).
        self.cancel_requested: set[str] = set()
        #: The service is shutting down: no job starts from here on.
        self.stopping = False

    # ---- the DAQ thread, the queue ------------------------------------------------------

    def run_on_daq(self, fn: Callable[..., _T], *args: Any) -> asyncio.Future[_T]:
        """Run ``fn`` on the DAQ thread (behind the job playing, if any)."""
        return asyncio.get_running_loop().run_in_executor(self._daq, fn, *args)

    def enqueue(self, job_id: str) -> None:
        """Queue a job the journal holds as ``queued``."""
        self._queue.put_nowait(job_id)

    @property
    def queued(self) -> int:
        """Jobs in the queue, the one the worker holds while the e-stop is latched excepted."""
        return self._queue.qsize()

    def start(self, *, held: bool) -> None:
        """Start the worker (``held``: the e-stop is latched; it waits for :meth:`release`)."""
        if not held:
            self._clear.set()
        self._worker = asyncio.create_task(self._work(), name="daqctl-scheduler")

    def hold(self) -> None:
        """Hold the queue: no job starts until :meth:`release` (main loop)."""
        self._clear.clear()

    def release(self) -> None:
        """Let the queue go on (after an e-stop reset), unless the service is stopping (main loop)."""
        if not self.stopping:
            self._clear.set()

    def begin_shutdown(self) -> None:
        """No job starts from here on; the running one is aborted (outputs to 0 V at once)."""
        self.stopping = True
        self._clear.set()  # wake a worker held by the latch so it can see it must stop
        if self.running_id is not None:
            self.abort_running(self.running_id)

    async def join(self, timeout_s: float) -> None:
        """Wait at most ``timeout_s`` for the worker to end (after :meth:`begin_shutdown`); stop retrying aborts."""
        worker = self._worker
        if worker is not None:
            if self.running_id is None:
                worker.cancel()
            try:
                await asyncio.wait_for(asyncio.shield(worker), timeout=timeout_s)
            except (TimeoutError, asyncio.CancelledError):
                worker.cancel()
        for task in list(self._aborters):
            task.cancel()

    def close(self) -> None:
        """Let the DAQ thread go (what is still queued on it is dropped)."""
        self._daq.shutdown(wait=False, cancel_futures=True)

    # ---- cancel, abort --------------------------------------------------------------------

    def request_cancel(self, job_id: str, *, by: str) -> None:
        """Stop ``job_id`` before it plays, or abort it if it plays now (outputs to 0 V)."""
        self.cancel_requested.add(job_id)
        log.info("cancel requested", extra={"event": "job.cancel", "job_id": job_id, "by": by})
        if self.running_id == job_id:
            self.abort_running(job_id)

    async def wait_ended(self, job_id: str, timeout_s: float) -> None:
        """Wait at most ``timeout_s`` for the journal to hold ``job_id`` in a final state."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            current = self._journal.get(job_id)
            if current is None or current.state in TERMINAL_STATES:
                return
            try:
                await asyncio.wait_for(self._run_done.wait(), timeout=max(0.0, deadline - time.monotonic()))
            except TimeoutError:
                return

    def abort_running(self, job_id: str) -> None:
        """Abort the running sequence; retry while it is still compiling (no generation to abort yet)."""
        if self._controller.cancel():
            return
        task = asyncio.get_running_loop().create_task(self._abort_until_stopped(job_id))
        self._aborters.add(task)
        task.add_done_callback(self._aborters.discard)

    async def _abort_until_stopped(self, job_id: str) -> None:
        # Bounded: the longest accepted sequence plus its compile time.
        deadline = time.monotonic() + self._limits.max_sequence_s + 120.0
        while self.running_id == job_id and time.monotonic() < deadline:
            if self._controller.cancel():
                return
            await asyncio.sleep(0.01)

    # ---- the worker -------------------------------------------------------------------

    async def _work(self) -> None:
        while not self.stopping:
            job_id = await self._queue.get()
            await self._clear.wait()  # held while the e-stop is latched
            if self.stopping:
                return
            try:
                await self._run_one(job_id)
            except Exception:  # a journal or bookkeeping fault must not kill the only worker
                log.exception("scheduler failed around a job", extra={"event": "job.scheduler_error", "job_id": job_id})

    async def _run_one(self, job_id: str) -> None:
        job = self._take(job_id)
        if job is None:
            return
        self.running_id = job_id
        self._run_done.clear()
        self._announcer.job(job)
        interlocks = self._controller.interlocks
        before = _Before(self._latch.count, interlocks.estop_latched, interlocks.trips)
        summary: SequenceSummary | None = None
        error: BaseException | None = None
        try:
            summary = await self.run_on_daq(self._play, job_id)
        except Exception as e:  # classified by its verdict; nothing escapes the worker
            error = e
        finally:
            self.running_id = None
        if isinstance(error, NotStarted) and self.stopping and job_id not in self.cancel_requested:
            self._requeue(job_id)
        else:
            self._finish(job_id, summary, error, before)

    def _take(self, job_id: str) -> Job | None:
        """The job marked running; ``None`` if it must not play (queued before an e-stop, cancelled, failed)."""
        cutoff = self._latch.fail_up_to_seq
        if cutoff:  # queued when an e-stop latched, even one the journal does not hold yet: never played
            failed = self._journal.fail_if_queued_up_to(job_id, cutoff, queued_error(self._latch.reason_of_failures))
            if failed is not None:
                self._announcer.job(failed, by="e-stop")
                return None
        return self._journal.mark_running(job_id)

    def _requeue(self, job_id: str) -> None:
        """Shut down before it touched the hardware: it goes back to the queue, not lost."""
        requeued = self._journal.requeue(job_id)
        if requeued is not None:
            self._announcer.job(requeued)
        self._run_done.set()

    def _finish(
        self, job_id: str, summary: SequenceSummary | None, error: BaseException | None, before: _Before
    ) -> None:
        """Commit the job's final state (and the corners), announce it, and count an interlock it tripped."""
        interlocks = self._controller.interlocks
        estop_changed = self._latch.count != before.latches  # counted when latched, not when its zero wait ended
        if not before.latched and interlocks.estop_latched and not estop_changed:
            self._latch.by_fault()
        around = Circumstances(
            cancelled=job_id in self.cancel_requested,
            stopping=self.stopping,
            estop_changed=estop_changed,
            estop_reason=interlocks.estop_reason,
        )
        state, info = verdict(job_id, summary, error, around)
        try:
            self._journal.set_corners(self._controller.corners)
        finally:
            final = self._journal.finish(
                job_id,
                state,
                error=info,
                summary_json=summary.model_dump_json() if summary is not None else None,
                from_states=("running",),
            )
            self.cancel_requested.discard(job_id)
            self._run_done.set()
        if final is not None:
            self._announcer.job(final)
        tripped = isinstance(error, InterlockTripped) and not isinstance(error, EStopLatched)
        if tripped and interlocks.trips != before.trips:
            self._stats.runtime_interlock_trips += 1
            assert info is not None
            self._announcer.interlock("run", job_id, info)

    def _not_to_start(self, job_id: str) -> bool:
        return job_id in self.cancel_requested or self.stopping

    def _play(self, job_id: str) -> SequenceSummary:
        """DAQ thread: read the journaled document, re-validate (thermal state and corners may have changed), play.

        Read here, not on the event loop: a large document takes pydantic a while, and the
        outputs are at rest meanwhile (the previous job ended at 0 V; this one has not started).
        """
        if self._not_to_start(job_id):
            raise NotStarted("stopped before the hardware was touched", code="job.not_started")
        doc = self._journal.sequence_of(job_id) or {}
        if is_trajectory_job(doc):
            return self._trajectory_jobs.play(job_id, doc["trajectory"], should_stop=lambda: self._not_to_start(job_id))
        sequence = parse_sequence(doc, f"job {job_id}")
        if self._not_to_start(job_id):
            raise NotStarted("stopped before the hardware was touched", code="job.not_started")
        return self._trajectory_jobs.play_sequence(self._controller, sequence)

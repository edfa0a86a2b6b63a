"""The e-stop latch: in memory at once, the outputs zeroed on a thread of their own, made durable beside them.

The latch in memory refuses every start from the moment it is set; the zero runs on the
controller's e-stop thread; the journal and (a real card) the card's state file commit it on
committer threads of their own, with bounded tries retried in the background, never before the
zero. Nothing here waits on the disk, the main loop or a lock held across I/O. Why it is built
this way: docs/internals/service.md (The e-stop latch).
"""

from __future__ import annotations

import asyncio
import logging
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from daqctl.control import EStopOutcome, RigController
from daqctl.drivers.card_state import CardState
from daqctl.service.journal import Journal
from daqctl.service.models import ErrorInfo, EStopResult, Job

log = logging.getLogger("daqctl.service")

#: How long one try to commit the latch may wait for another writer of the same file, s.
TRY_TIMEOUT_S = 0.05
#: How long the e-stop's answer waits for the journal's commit beyond the zero, s (the
#: answer's ``journaled`` says whether it came; the commit goes on in the background).
COMMIT_WAIT_S = 0.02
#: How long a reset waits for the journal to hold it, s (it goes on in the background).
RESET_COMMIT_WAIT_S = 2.0
#: First and longest pause between two tries of a commit that failed, s.
RETRY_FIRST_S = 0.02
RETRY_MAX_S = 0.5

_V = TypeVar("_V")
_R = TypeVar("_R")


class Committer(Generic[_V, _R]):
    """Commits the latest value asked for to one store, on a thread of its own, until it commits.

    :meth:`want` never blocks: it hands the value to the thread and returns a future that
    completes once that value (or a later one, which supersedes it) is committed. Each try
    is bounded by ``try_timeout_s``; a try that fails is logged once per failing streak and
    tried again after a pause that doubles up to :data:`RETRY_MAX_S`.

    Args:
        name: What is committed where (thread name and log lines).
        write: Commits a value within the given bound (s); raises when it could not.
        try_timeout_s: The bound passed to ``write``.
        on_commit: Called on the committer thread with the value and ``write``'s result.
    """

    def __init__(
        self,
        name: str,
        write: Callable[[_V, float], _R],
        *,
        try_timeout_s: float = TRY_TIMEOUT_S,
        on_commit: Callable[[_V, _R], None] | None = None,
    ) -> None:
        self.name = name
        self._write = write
        self._try_timeout_s = try_timeout_s
        self._on_commit = on_commit
        self._queue: queue.SimpleQueue[tuple[int, _V, Future[_R]] | None] = queue.SimpleQueue()
        self._books = threading.Lock()  # guards the two counters only, never held across I/O
        self._asked = 0
        self._committed = 0
        self._last: Future[_R] | None = None
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"daqctl-commit-{name}", daemon=True)
        self._thread.start()

    def want(self, value: _V) -> Future[_R]:
        """Commit ``value`` (superseding any value not yet committed); never blocks."""
        fut: Future[_R] = Future()
        with self._books:
            self._asked += 1
            number = self._asked
            self._last = fut
        self._queue.put((number, value, fut))
        return fut

    @property
    def pending(self) -> bool:
        """Whether a value asked for is not committed yet."""
        with self._books:
            return self._asked > self._committed

    def last(self) -> Future[_R] | None:
        """The future of the last value asked for (``None`` before any)."""
        with self._books:
            return self._last

    def close(self) -> None:
        """Stop trying (what is not committed by now stays uncommitted); bounded."""
        self._closed.set()
        self._queue.put(None)
        self._thread.join(timeout=2.0)

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            batch = [item]
            stop = self._drain(batch)
            number, value, _ = batch[-1]
            failures = 0
            pause = RETRY_FIRST_S
            while True:
                try:
                    result = self._write(value, self._try_timeout_s)
                    break
                except Exception as e:  # retried in the background; reported once per streak
                    failures += 1
                    if failures == 1:
                        log.warning(
                            "could not commit the e-stop latch to the %s (%s: %s); trying again in the background",
                            self.name,
                            type(e).__name__,
                            e,
                            extra={"event": "estop.commit_retry", "store": self.name},
                        )
                    if self._closed.wait(pause):
                        for _, _, fut in batch:
                            fut.set_exception(RuntimeError(f"the {self.name} was closed before the latch committed"))
                        return
                    pause = min(2 * pause, RETRY_MAX_S)
                    stop = self._drain(batch) or stop
                    number, value, _ = batch[-1]
            if failures:
                log.warning(
                    "e-stop latch committed to the %s after %d failed tries",
                    self.name,
                    failures,
                    extra={"event": "estop.committed", "store": self.name, "failed_tries": failures},
                )
            with self._books:
                self._committed = max(self._committed, number)
            if self._on_commit is not None:
                try:
                    self._on_commit(value, result)
                except Exception:  # the commit holds; its announcement is the caller's
                    log.exception("e-stop commit callback failed", extra={"event": "estop.commit_callback"})
            for _, _, fut in batch:
                fut.set_result(result)
            if stop:
                return

    def _drain(self, batch: list[tuple[int, _V, Future[_R]]]) -> bool:
        """Move whatever else is queued into ``batch`` (the last one wins); whether a stop was queued."""
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return False
            if item is None:
                return True
            batch.append(item)


@dataclass(frozen=True)
class Latch:
    """What the stores are asked to hold.

    Attributes:
        reason: The latched reason (``None``: reset).
        fail_up_to_seq: The jobs queued up to this journal ``seq`` are failed (those committed
            before the latest e-stop; 0: none).
        fail_reason: The reason the failed jobs' error names.
        number: Which latch (1, 2, …) this state follows.
        by: Who latched it (a principal, ``fault``) or reset it.
    """

    reason: str | None
    fail_up_to_seq: int
    fail_reason: str
    number: int
    by: str


def queued_error(reason: str) -> ErrorInfo:
    """The error of a job failed because an e-stop latched while it was queued."""
    return ErrorInfo(code="interlock.estop", message=f"emergency stop latched before this job ran ({reason})")


class EStopLatch:
    """The service's e-stop: latch, zero, make durable, announce, reset.

    Args:
        controller: The rig's controller (the latch in memory, the zero thread).
        journal: The service's journal (its e-stop connection).
        zero_wait_s: Longest wait for the abort and 0 V write before answering ``unknown``.
        card: The card's state file (a real card), mirrored like the journal; ``None``: none.
        on_loop: Runs a callable on the main loop, from any thread.
        publish: The event bus's ``publish`` (main loop only).
        announce_job: Announces a job's new state (main loop only).
        hold_queue: Holds the worker while the latch is set (main loop only).
        release_queue: Lets the worker go on after a reset (main loop only).
        commit_wait_s: How long an answer waits for the journal beyond the zero.
        try_timeout_s: The bound of each try to commit.
    """

    def __init__(
        self,
        controller: RigController,
        journal: Journal,
        *,
        zero_wait_s: float,
        card: CardState | None,
        on_loop: Callable[..., None],
        publish: Callable[[str, dict[str, Any]], object],
        announce_job: Callable[[Job, str | None], None],
        hold_queue: Callable[[], None],
        release_queue: Callable[[], None],
        commit_wait_s: float = COMMIT_WAIT_S,
        try_timeout_s: float = TRY_TIMEOUT_S,
    ) -> None:
        self.controller = controller
        self.journal = journal
        self.zero_wait_s = zero_wait_s
        self.commit_wait_s = commit_wait_s
        self._on_loop = on_loop
        self._publish = publish
        self._announce_job = announce_job
        self._hold_queue = hold_queue
        self._release_queue = release_queue
        #: Latches set since start (a user's e-stop or a fault), each counted once, when set.
        self.count = 0
        #: Jobs queued up to this journal ``seq`` were queued when an e-stop latched: they never play.
        self.fail_up_to_seq = 0
        self._fail_reason = "e-stop"
        self._announced = 0  # the last latch whose ``estop`` event is out (main loop)
        self._failed_waiting: list[tuple[int, list[Job], str]] = []  # failed jobs committed before it (main loop)
        self._journal: Committer[Latch, list[Job]] = Committer(
            "journal", self._commit_journal, try_timeout_s=try_timeout_s, on_commit=self._committed
        )
        self.card = card
        self._card: Committer[Latch, None] | None = None
        if card is not None:
            self._card = Committer(
                f"card state {card.key}",
                lambda latch, timeout_s: card.set_estop(latch.reason, timeout_s=timeout_s),
                try_timeout_s=try_timeout_s,
            )

    # ---- latch ------------------------------------------------------------------------

    async def press(self, reason: str, *, by: str, aborted: str | None) -> EStopResult:
        """Latch in memory, then zero and commit side by side; answer once both are done or their waits end.

        Callable from any event loop (the e-stop listener's own); never refused.
        """
        t0 = time.perf_counter()
        committed = self._latch(reason, by=by)
        zero = self.controller.request_zero()
        if not zero.done():
            await asyncio.wait([asyncio.wrap_future(zero)], timeout=self.zero_wait_s)
        outcome = self.controller.zero_outcome(zero, t0, wait_s=self.zero_wait_s)
        left = t0 + self.zero_wait_s if not zero.done() else time.perf_counter() + self.commit_wait_s
        if not committed.done() and left > time.perf_counter():
            await asyncio.wait([asyncio.wrap_future(committed)], timeout=left - time.perf_counter())
        return self._answer(outcome, committed, by=by, aborted=aborted)

    def by_fault(self) -> None:
        """A job's fault latched the controller (device lost, converter fault, failed zero): count, commit, announce.

        On the main loop, after the job returned; the zero already happened on the DAQ thread.
        """
        reason = self.controller.interlocks.estop_reason or "fault"
        committed = self._latch(reason, by="fault")
        state = self.controller.outputs
        outcome = EStopOutcome(
            "zero" if state == "zero" else "unknown",
            None,
            None if state == "zero" else "the zero after the fault failed",
        )
        self._answer(outcome, committed, by="fault", aborted=None)

    def _latch(self, reason: str, *, by: str) -> Future[list[Job]]:
        """The latch in memory (nothing starts from here on), the queue's cut-off, the commits asked for."""
        self.controller.latch_estop(reason)
        self.count += 1
        latched = self.controller.interlocks.estop_reason or reason
        self.fail_up_to_seq = max(self.fail_up_to_seq, self.journal.last_job_seq)
        self._fail_reason = latched
        return self._want(Latch(latched, self.fail_up_to_seq, latched, self.count, by))

    def _want(self, latch: Latch) -> Future[list[Job]]:
        if self._card is not None:
            self._card.want(latch)
        return self._journal.want(latch)

    def _commit_journal(self, latch: Latch, timeout_s: float) -> list[Job]:
        return self.journal.commit_latch(
            latch.reason,
            fail_up_to_seq=latch.fail_up_to_seq,
            error=queued_error(latch.fail_reason),
            timeout_s=timeout_s,
        )

    def _answer(
        self, outcome: EStopOutcome, committed: Future[list[Job]], *, by: str, aborted: str | None
    ) -> EStopResult:
        """Log, hand the announcement to the main loop, and say what is known now."""
        journaled = committed.done() and committed.exception() is None
        failed = committed.result() if journaled else []
        reason = self.controller.interlocks.estop_reason or self._fail_reason
        number = self.count
        log.warning(
            "e-stop latched",
            extra={
                "event": "estop",
                "by": by,
                "reason": reason,
                "outputs": outcome.outputs,
                "outputs_zeroed_s": outcome.zeroed_s,
                "zero_error": outcome.zero_error,
                "job_id": aborted,
                "journaled": journaled,
                "failed_jobs": [j.id for j in failed],
            },
        )
        data: dict[str, Any] = {
            "latched": True,
            "reason": reason,
            "outputs": outcome.outputs,
            "outputs_zeroed_s": outcome.zeroed_s,
            "aborted_job": aborted,
            "by": by,
            "journaled": journaled,
        }
        if outcome.zero_error is not None:
            data["zero_error"] = outcome.zero_error
        self._on_loop(self._announce_estop, data, number)
        return EStopResult(
            latched=True,
            reason=reason,
            outputs=outcome.outputs,
            outputs_zeroed_s=outcome.zeroed_s,
            zero_error=outcome.zero_error,
            aborted_job=aborted,
            failed_jobs=[j.id for j in failed],
            journaled=journaled,
        )

    # ---- announcements (main loop) ------------------------------------------------------

    def _committed(self, latch: Latch, failed: list[Job]) -> None:
        """Committer thread: the jobs the commit failed are announced on the main loop, after their e-stop."""
        if failed:
            self._on_loop(self._announce_failed, latch.number, failed, latch.by)

    def _announce_estop(self, data: dict[str, Any], number: int) -> None:
        # A reset that came in between must not be undone by a late hold.
        if self.controller.interlocks.estop_latched:
            self._hold_queue()
        self._publish("estop", data)
        self._announced = max(self._announced, number)
        waiting, self._failed_waiting = self._failed_waiting, []
        for n, jobs, by in waiting:
            self._announce_failed(n, jobs, by)

    def _announce_failed(self, number: int, failed: list[Job], by: str) -> None:
        if number > self._announced:  # committed before its e-stop was announced: after it
            self._failed_waiting.append((number, failed, by))
            return
        for job in failed:
            self._announce_job(job, by)

    # ---- reset, stop ----------------------------------------------------------------------

    async def reset(self, *, by: str) -> str | None:
        """Clear the latch once a zero succeeds; returns the reason it had (main loop).

        Raises:
            OutputsUnknown: the zero tried first failed or did not return; the e-stop stays latched.
        """
        c = self.controller
        was = c.interlocks.estop_reason
        t0 = time.perf_counter()
        zero = c.request_zero()
        if not zero.done():
            await asyncio.wait([asyncio.wrap_future(zero)], timeout=self.zero_wait_s)
        outcome = c.zero_outcome(zero, t0, wait_s=self.zero_wait_s)
        if outcome.outputs != "zero":
            log.error(
                "e-stop reset refused: outputs not confirmed at 0 V",
                extra={"event": "estop.reset_refused", "by": by, "zero_error": outcome.zero_error},
            )
        c.reset_estop()  # raises OutputsUnknown unless the outputs are zero
        committed = self._want(Latch(None, self.fail_up_to_seq, self._fail_reason, self.count, by))
        await asyncio.wait([asyncio.wrap_future(committed)], timeout=RESET_COMMIT_WAIT_S)
        log.warning(
            "e-stop reset",
            extra={"event": "estop.reset", "by": by, "reason": was, "journaled": committed.done()},
        )
        self._publish("estop_reset", {"latched": False, "previous_reason": was, "by": by})
        self._release_queue()
        return was

    def mirror(self) -> None:
        """The service starts latched: the card's state file is asked to hold it too (never cleared here)."""
        reason = self.controller.interlocks.estop_reason
        if self._card is not None and reason is not None:
            self._card.want(Latch(reason, 0, reason, self.count, "start"))

    @property
    def reason_of_failures(self) -> str:
        """The reason the jobs failed by the latest e-stop are failed with."""
        return self._fail_reason

    @property
    def uncommitted(self) -> bool:
        """Whether the journal does not yet hold the latch as it is in memory."""
        return self._journal.pending

    async def flushed(self, timeout_s: float) -> bool:
        """Wait at most ``timeout_s`` for every store to hold the latch; whether the journal does."""
        futures = [f for f in (self._journal.last(), self._card.last() if self._card else None) if f is not None]
        pending = [asyncio.wrap_future(f) for f in futures if not f.done()]
        if pending:
            await asyncio.wait(pending, timeout=timeout_s)
        return not self._journal.pending

    def close(self) -> None:
        """Stop the committers (before the journal closes)."""
        self._journal.close()
        if self._card is not None:
            self._card.close()

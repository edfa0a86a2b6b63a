"""The scheduler: the one owner of the rig controller, running jobs one at a time in submission order.

Jobs come off one ``asyncio.Queue`` in the order they were committed to the journal (every state
change is committed before it is announced); :meth:`RigController.run` runs on a single-thread
executor, the DAQ thread, so the event loop keeps answering while a sequence plays. Bodies are
checked in worker processes (:mod:`daqctl.service.checks`) and a job again on the DAQ thread right
before it plays; the e-stop is its own part (:mod:`daqctl.service.estop`); while it is latched the
queue is held. The data path and who owns what: docs/architecture.md.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import logging
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, TypeVar

from daqctl.control.controller import RigController
from daqctl.control.player import Outputs
from daqctl.drivers.card_state import CardState
from daqctl.errors import DaqctlError, DaqError, EStopLatched, InterlockTripped, PlanningError, SequenceError
from daqctl.execution.executor import StepEvent
from daqctl.models import SequenceSummary
from daqctl.planner.models import Plan, PlanGeometry
from daqctl.planner.trajectory import Trajectory
from daqctl.sequences.document import Sequence, parse_sequence
from daqctl.sequences.waveform import Waveform
from daqctl.service.auth import Principal
from daqctl.service.checks import CheckLanes, Kind, Lane, Limits, Outcome, outcome_error, snapshot
from daqctl.service.errors import JobNotCancellable, JobNotFound, NotReady, QueueFull, ServiceError
from daqctl.service.estop import EStopLatch, queued_error
from daqctl.service.events import EventBus
from daqctl.service.journal import Journal, JournalHeatStore, Recovery
from daqctl.service.models import TERMINAL_STATES, ErrorInfo, EStopResult, Job, JobState, ServiceStatus
from daqctl.service.trajectories import TrajectoryService, off_target_message

log = logging.getLogger("daqctl.service")

_T = TypeVar("_T")

RECOVERY_REASON = "recovered after unclean shutdown"


class _NotStarted(ServiceError):
    """The job was stopped (cancel or shutdown) before the hardware was touched."""


@dataclass
class SchedulerLimits:
    """What the scheduler accepts."""

    max_queue: int = 1000
    max_sequence_s: float = 3600.0
    max_segments: int = 1_000_000
    cancel_wait_s: float = 5.0
    stop_wait_s: float = 10.0
    #: Longest an e-stop (or a reset) waits for the abort and 0 V write before it answers
    #: with the outputs ``unknown`` (the zero goes on, and an ``outputs`` event follows it).
    estop_zero_wait_s: float = 0.5


@dataclass
class SchedulerStats:
    """Counters for ``/metrics`` (the service adds them to the controller's own; e-stops: ``Scheduler.latch.count``)."""

    submitted: int = 0
    runtime_interlock_trips: int = 0


class Scheduler:
    """Owns the controller: queue, run, cancel, e-stop, recovery.

    Args:
        controller: The rig's controller, built by :func:`daqctl.backends.build_controller`.
        journal: The durable job journal.
        bus: Where state changes are announced.
        backend: ``sim`` or ``nidaqmx`` (reported in ``/status``).
        limits: Queue and sequence limits.
        trajectories: Plans and plays trajectory jobs (``None``: only sequences are accepted).
        lanes: Where bodies are read and checked (default: a validation and a submission worker).
        card_state: A real card's state file: the e-stop latch is mirrored there too.
    """

    def __init__(
        self,
        controller: RigController,
        journal: Journal,
        bus: EventBus,
        *,
        backend: str,
        limits: SchedulerLimits | None = None,
        trajectories: TrajectoryService | None = None,
        lanes: CheckLanes | None = None,
        card_state: CardState | None = None,
    ) -> None:
        self.controller = controller
        self.trajectories = trajectories
        self.lanes = lanes or CheckLanes(controller.rig)
        # Planning needs the live position (the simulator's camera, posted positions): here, not in a worker.
        self._plan = ThreadPoolExecutor(max_workers=1, thread_name_prefix="daqctl-plan")
        self.journal = journal
        self.bus = bus
        self.backend = backend
        self.limits = limits or SchedulerLimits()
        self.stats = SchedulerStats()
        self.ready = False
        self.recovery: Recovery | None = None
        self._daq = ThreadPoolExecutor(max_workers=1, thread_name_prefix="daqctl-daq")
        self._queue: asyncio.Queue[str] = asyncio.Queue()
        self._clear = asyncio.Event()
        self._worker: asyncio.Task[None] | None = None
        self._running_id: str | None = None
        self._run_done = asyncio.Event()
        self._cancel_requested: set[str] = set()
        self._stopping = False
        self._aborters: set[asyncio.Task[None]] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._announced_outputs: Outputs | None = None
        self._shared_status: tuple[int, float, dict[str, Any]] | None = None  # (last event id, t, JSON)
        #: The e-stop: latch, zero, commit, announce, reset.
        self.latch = EStopLatch(
            controller,
            journal,
            zero_wait_s=self.limits.estop_zero_wait_s,
            card=card_state,
            on_loop=self._on_loop,
            publish=self.bus.publish,
            announce_job=lambda job, by: self._announce(job, by=by),
            hold_queue=self._clear.clear,
            release_queue=lambda: None if self._stopping else self._clear.set(),
        )

    # ---- lifecycle --------------------------------------------------------------------

    async def start(self, *, warm_up: Sequence | None = None) -> Recovery:
        """Zero the outputs, recover the journal, restore corners and the latch, start the worker.

        Args:
            warm_up: Simulator only: a 0 A sequence played once before anything else, so the
                physics' JIT compilation (seconds when the cache is cold) happens now, and the
                first job's simulated plate keeps pace with real time.
        """
        loop = asyncio.get_running_loop()
        self._loop = loop
        self.controller.on_outputs_change(lambda _state: self._on_loop(self._announce_outputs))
        lanes = asyncio.create_task(self.lanes.start())  # the check workers start meanwhile
        # Outputs first: open() writes 0 V on every channel before anything else happens.
        await loop.run_in_executor(self._daq, self.controller.open)
        # The coils' heat from before (cooled by the time since), before anything plays: on a real
        # card its own state (heat, latch, corners) beside its lock; on the simulator the journal's heat.
        await loop.run_in_executor(self._daq, self.controller.attach_state, JournalHeatStore(self.journal))
        if warm_up is not None:
            await self._warm_up(warm_up)
        await lanes
        rec = self.journal.recover()
        fault_reason = self.controller.interlocks.estop_reason  # a fault during the warm-up latched it
        self.recovery = rec
        if self.controller.card is not None:
            pass  # a real card: its own state file is the authority on the corners (attach_state read it)
        elif rec.corners is not None and self.controller.restore_corners(rec.corners):
            pass
        elif rec.corners is not None:
            log.warning(
                "journal corners %s do not match rig %s; using the rig's",
                sorted(rec.corners),
                self.controller.rig.name,
                extra={"event": "recovery.corners_ignored"},
            )
        if rec.estop_reason is not None:
            self.controller.interlocks.latch_estop(rec.estop_reason)
        if fault_reason is not None and rec.estop_reason is None:  # (or the card's own latch, read by open)
            self.journal.set_estop(self.controller.interlocks.estop_reason)
        if rec.unclean:
            # The MPMs may have moved since their corners were stored: a step waits for a home.
            self.controller.mark_corners_unknown()
            self.journal.set_corners(self.controller.corners)
            self.controller.interlocks.latch_estop(RECOVERY_REASON)
            self.journal.set_estop(self.controller.interlocks.estop_reason)
            log.warning(
                "unclean shutdown: e-stop latched, %d job(s) interrupted, %d queued kept",
                len(rec.interrupted),
                len(rec.queued),
                extra={"event": "recovery.unclean", "interrupted": rec.interrupted},
            )
        for job_id in rec.interrupted:
            log.warning(
                "job interrupted by the previous shutdown", extra={"event": "job.interrupted", "job_id": job_id}
            )
        for job_id in rec.queued:
            self._queue.put_nowait(job_id)
        if not self.controller.interlocks.estop_latched:
            self._clear.set()
        self.latch.mirror()  # the card's own state file holds the latch as the service starts with it
        self._worker = asyncio.create_task(self._work(), name="daqctl-scheduler")
        self.ready = True
        log.info(
            "scheduler started",
            extra={
                "event": "service.started",
                "queued": len(rec.queued),
                "estop_latched": self.controller.interlocks.estop_latched,
            },
        )
        return rec

    async def _warm_up(self, sequence: Sequence) -> None:
        loop = asyncio.get_running_loop()
        t0 = time.monotonic()
        try:
            await loop.run_in_executor(self._daq, self.controller.run, sequence)
        except DaqError as e:
            log.warning("warm-up failed: %s", e, extra={"event": "service.warm_up", "code": e.code})
        log.info("warm-up done in %.3f s", time.monotonic() - t0, extra={"event": "service.warm_up"})

    def begin_shutdown(self) -> None:
        """Stop taking jobs and abort the running one now (SIGTERM): outputs to 0 V at once."""
        if self._stopping:
            return
        self._stopping = True
        self.ready = False
        self._clear.set()  # wake a worker held by the latch so it can see it must stop
        if self._running_id is not None:
            self._abort_running(self._running_id)

    async def stop(self) -> None:
        """Shut down cleanly: the running job is ``interrupted``, the queue kept, outputs at 0 V."""
        self.begin_shutdown()
        worker = self._worker
        if worker is not None:
            if self._running_id is None:
                worker.cancel()
            try:
                await asyncio.wait_for(asyncio.shield(worker), timeout=self.limits.stop_wait_s)
            except (TimeoutError, asyncio.CancelledError):
                worker.cancel()
        for task in list(self._aborters):
            task.cancel()
        loop = asyncio.get_running_loop()
        clean = False
        try:
            await asyncio.wait_for(
                loop.run_in_executor(self._daq, self.controller.close), timeout=self.limits.stop_wait_s
            )
            clean = self._running_id is None
        except Exception:  # the close must not hide the shutdown; next start zeros again
            log.exception("could not close the controller cleanly", extra={"event": "service.close_failed"})
        self._daq.shutdown(wait=False, cancel_futures=True)
        self.lanes.close()
        self._plan.shutdown(wait=False, cancel_futures=True)
        # A latch the journal does not hold yet keeps the shutdown unclean: the restart comes up latched.
        if not await self.latch.flushed(self.limits.stop_wait_s):
            log.error(
                "the e-stop latch is not committed to the journal: the shutdown is not marked clean",
                extra={"event": "service.latch_uncommitted"},
            )
            clean = False
        self.latch.close()
        try:
            self.journal.set_corners(self.controller.corners)
            if clean:
                self.journal.mark_clean_shutdown()
        finally:
            self.journal.close()
        self.bus.close()
        log.info("scheduler stopped", extra={"event": "service.stopped", "clean": clean})

    # ---- validate / submit -------------------------------------------------------------

    async def validate(self, body: bytes, *, principal: Principal) -> SequenceSummary:
        """Read the body, compile and check every interlock from the present state; nothing is played.

        In the validation lane's worker process (see :mod:`daqctl.service.checks`). Answers
        while the e-stop is latched too (a pre-check during a stop).

        Raises:
            JsonInputError: the body does not read one way only (400).
            SequenceError, InterlockTripped: with every problem located.
            TooManyChecks: ``principal`` has too many requests in flight.
        """
        outcome = await self._check_body("validate", "validate", body, principal)
        self._raise_for(outcome, source="validate")
        assert outcome.answer_json is not None
        summary = SequenceSummary.model_validate_json(outcome.answer_json)
        plant = self.controller.plant
        if plant is not None:  # the worker has no plant: where the simulated MPMs are now, from here
            summary = summary.model_copy(update={"simulated_corners": plant.corners()})
        return summary

    async def validate_document(self, doc: dict[str, Any], *, principal: Principal) -> SequenceSummary:
        """:meth:`validate` of a sequence document built here (a planned trajectory's), not received."""
        return await self.validate(json.dumps({"sequence": doc}).encode(), principal=principal)

    async def waveform(self, body: bytes, *, principal: Principal) -> Waveform:
        """Read the body and compile it into each coil's current over time (validation lane); nothing is played."""
        outcome = await self._check_body("validate", "waveform", body, principal)
        self._raise_for(outcome, source="validate")
        assert outcome.answer_json is not None
        return Waveform.model_validate_json(outcome.answer_json)

    async def _check_body(self, lane: Lane, kind: Kind, body: bytes, principal: Principal) -> Outcome:
        limits = Limits(max_sequence_s=self.limits.max_sequence_s, max_segments=self.limits.max_segments)
        return await self.lanes.run(lane, principal.name, kind, body, snapshot(self.controller), limits)

    def _raise_for(self, outcome: Outcome, *, source: str) -> None:
        """Raise the worker's error, if any; an interlock that tripped counts and is announced."""
        err = outcome_error(outcome)
        if err is None:
            return
        if outcome.tripped and isinstance(err, InterlockTripped) and not isinstance(err, EStopLatched):
            self.controller.interlocks.trips += 1  # the worker counted it on its copy
            self.bus.publish(
                "interlock", {"source": source, "job_id": None, **ErrorInfo.from_error(err).model_dump(mode="json")}
            )
        raise err

    async def submit(
        self, body: bytes, *, principal: Principal, idempotency_key: str | None = None
    ) -> tuple[Job, bool]:
        """Read and check a body (submission lane) and commit it as a queued job before anyone is told.

        The body holds a sequence, or a trajectory: planned here (it needs the live position), its
        sequence then checked in the submission lane like any; a trajectory job is planned again
        when it runs, from where the object is then.

        Returns:
            The job and whether it was created by this call (``False``: the same key and body
            were submitted before, and that job is returned).

        Raises:
            JsonInputError: the body does not read one way only (400).
            SequenceError, InterlockTripped: the sequence can never run as it is.
            PlanningError: the trajectory cannot be planned (a target unreachable, ...).
            IdempotencyConflict: the key was used with another body.
            QueueFull, NotReady, TooManyChecks: not accepted now.
        """
        if not self.ready:
            raise NotReady("the service is starting or stopping; submit again shortly", code="service.not_ready")
        # Every limit is checked even while the e-stop is latched (the job is then held until reset).
        outcome = await self._check_body("submit", "submit", body, principal)
        if outcome.digest is None:  # the body could not be read: there is nothing a key could match
            self._raise_for(outcome, source="submit")
        assert outcome.digest is not None and outcome.doc_text is not None
        if idempotency_key is not None:
            # Before the check's verdict: the same key and body are the same job even if the
            # present state would refuse it now, and another body under the key is a 409.
            existing = self.journal.find_by_key(idempotency_key, outcome.digest, submitted_by=principal.name)
            if existing is not None:
                return existing, False
        self._raise_for(outcome, source="submit")
        if outcome.trajectory:
            planned = await self._planned(json.loads(outcome.doc_text)["trajectory"])
            if planned is not None:
                checked = await self._check_body(
                    "submit", "submit", json.dumps({"sequence": planned}).encode(), principal
                )
                self._raise_for(checked, source="submit")
        if self._queue.qsize() >= self.limits.max_queue:
            raise QueueFull(
                f"the queue already holds {self._queue.qsize()} jobs (max_queue {self.limits.max_queue})",
                code="service.queue_full",
            )
        job, created = self.journal.add_job(
            sequence_text=outcome.doc_text,
            body_sha256=outcome.digest,
            name=outcome.name,
            idempotency_key=idempotency_key,
            submitted_by=principal.name,
        )
        if created:
            self.stats.submitted += 1
            self._queue.put_nowait(job.id)
            self._announce(job, by=principal.name)
        return job, created

    async def plan(self, traj: Trajectory) -> Plan:
        """``traj`` planned from now (the live position and corners), on the planning thread.

        Raises:
            PlanningError: this service plans no trajectories, or a target is unreachable
                (located under ``trajectory``).
        """
        trajectories = self.trajectories
        if trajectories is None:
            raise PlanningError("this service plans no trajectories", code="trajectory.unsupported")
        loop = asyncio.get_running_loop()
        try:
            return await loop.run_in_executor(self._plan, trajectories.plan, traj)
        except PlanningError as e:
            raise e.within("trajectory") from None

    def geometry(self, traj: Trajectory) -> PlanGeometry:
        """What a plan of ``traj`` keeps to, without planning (cheap: no search; on the caller's thread).

        Raises:
            PlanningError: this service plans no trajectories, or the rig names no object (located
                under ``trajectory``).
        """
        if self.trajectories is None:
            raise PlanningError("this service plans no trajectories", code="trajectory.unsupported")
        try:
            return self.trajectories.geometry(traj)
        except PlanningError as e:
            raise e.within("trajectory") from None

    async def _planned(self, doc: dict[str, Any]) -> dict[str, Any] | None:
        """The sequence document a trajectory plans to now (``None``: no step needed)."""
        if self.trajectories is None:
            raise PlanningError("this service plans no trajectories", code="trajectory.unsupported")
        try:
            traj = self.trajectories.parse(doc, "trajectory")
        except PlanningError as e:
            raise e.within("trajectory") from None
        return (await self.plan(traj)).sequence

    # ---- queries ------------------------------------------------------------------------

    def get(self, job_id: str) -> Job:
        """One job with its sequence document.

        Raises:
            JobNotFound: no such job.
        """
        job = self.journal.get(job_id, with_sequence=True)
        if job is None:
            raise JobNotFound(f"no job {job_id!r}", code="job.not_found")
        return job

    def list_jobs(self, *, state: JobState | None, limit: int, offset: int) -> tuple[list[Job], int]:
        """Jobs newest first."""
        return self.journal.list_jobs(state=state, limit=limit, offset=offset)

    def shared_status(self, max_age_s: float) -> dict[str, Any]:
        """:meth:`status` as JSON, one snapshot for every caller within ``max_age_s`` of it.

        Why: each page open on the rig asks for a snapshot up to 4×/s (``GET /events?status_ms``),
        and taking one reads the controller, the journal and (simulator) the plant; ten pages
        should cost what one does. Never shared across an event: an event's effect must be seen at
        once, so a snapshot is good only while no event was published after it.
        """
        now = time.monotonic()
        shared = self._shared_status
        if shared is not None and shared[0] == self.bus.last_id and now - shared[1] < max_age_s:
            return shared[2]
        data = self.status().model_dump(mode="json", exclude_none=True)
        self._shared_status = (self.bus.last_id, now, data)
        return data

    def status(self) -> ServiceStatus:
        """Backend, rig, e-stop, running job, queue, I²t headroom, corners and (simulator) plate and outputs."""
        c = self.controller
        st = c.status()
        levels = getattr(c.driver, "output_levels", None)
        outputs = {k: float(v) for k, v in levels().items()} if callable(levels) else None
        playing = c.running
        progress: dict[str, float] = {}
        if playing is not None and playing.samples_per_channel:
            progress["running_progress"] = min(1.0, c.driver.samples_generated() / playing.samples_per_channel)
            progress["running_duration_s"] = playing.summary.duration_s
        return ServiceStatus.model_validate(
            {
                **st,
                "backend": self.backend,
                "ready": self.ready,
                "running_job": self._running_id,
                # From the journal: the job the worker holds while the e-stop is latched counts too.
                "queue_length": self.journal.count_by_state().get("queued", 0),
                "interlock_trips": c.interlocks.trips,
                "estops": self.latch.count,
                "last_estop_to_zero_s": c.last_estop_to_zero_s,
                "outputs_v": outputs,
                **progress,
            }
        )

    # ---- cancel ---------------------------------------------------------------------------

    async def cancel(self, job_id: str, *, principal: Principal) -> Job:
        """Drop a queued job, or abort the running one (outputs to 0 V) and wait for it to end.

        Raises:
            JobNotFound: no such job.
            JobNotCancellable: it has already finished.
        """
        job = self.journal.get(job_id)
        if job is None:
            raise JobNotFound(f"no job {job_id!r}", code="job.not_found")
        if job.state == "queued":
            done = self.journal.finish(
                job_id,
                "cancelled",
                from_states=("queued",),
                error=ErrorInfo(code="job.cancelled", message=f"cancelled by {principal.name} before it ran"),
            )
            if done is not None:
                self._announce(done, by=principal.name)
                return done
            job = self.journal.get(job_id)  # it started meanwhile
            assert job is not None
        if job.state == "running":
            self._cancel_requested.add(job_id)
            log.info("cancel requested", extra={"event": "job.cancel", "job_id": job_id, "by": principal.name})
            if self._running_id == job_id:
                self._abort_running(job_id)
            deadline = time.monotonic() + self.limits.cancel_wait_s
            while time.monotonic() < deadline:
                current = self.journal.get(job_id)
                if current is None or current.state in TERMINAL_STATES:
                    break
                try:
                    await asyncio.wait_for(self._run_done.wait(), timeout=max(0.0, deadline - time.monotonic()))
                except TimeoutError:
                    break
            final = self.journal.get(job_id)
            assert final is not None
            return final
        raise JobNotCancellable(f"job {job_id} has already finished ({job.state})", code="job.finished")

    def _abort_running(self, job_id: str) -> None:
        """Abort the running sequence; retry while it is still compiling (no generation to abort yet)."""
        if self.controller.cancel():
            return
        task = asyncio.get_running_loop().create_task(self._abort_until_stopped(job_id))
        self._aborters.add(task)
        task.add_done_callback(self._aborters.discard)

    async def _abort_until_stopped(self, job_id: str) -> None:
        # Bounded: the longest accepted sequence plus its compile time.
        deadline = time.monotonic() + self.limits.max_sequence_s + 120.0
        while self._running_id == job_id and time.monotonic() < deadline:
            if self.controller.cancel():
                return
            await asyncio.sleep(0.01)

    # ---- e-stop ---------------------------------------------------------------------------

    async def estop(self, reason: str | None, *, principal: Principal) -> EStopResult:
        """Latch the e-stop, abort and zero, fail the queue (:class:`EStopLatch`); never refused, never waits.

        Callable from any event loop; what belongs to the main loop is handed to it.
        """
        return await self.latch.press(
            reason or f"e-stop by {principal.name}", by=principal.name, aborted=self._running_id
        )

    def _on_loop(self, fn: Callable[..., object], *args: Any) -> None:
        """Run ``fn`` on the main loop (from any thread); dropped once the loop is gone (shutdown)."""
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        try:
            loop.call_soon_threadsafe(fn, *args)
        except RuntimeError:  # closed between the check and the call
            log.debug("main loop closed; announcement dropped")

    def _announce_outputs(self) -> None:
        """What the outputs are known to be changed (a job started or ended, a late zero returned).

        Reads the state now rather than trusting the order the changes were handed over in.
        """
        state = self.controller.outputs
        if state != self._announced_outputs:
            self._announced_outputs = state
            self.bus.publish("outputs", {"outputs": state})

    async def reset_estop(self, *, principal: Principal) -> ServiceStatus:
        """Clear the latch (an operator's explicit act) once a zero has succeeded; held jobs then run.

        Raises:
            OutputsUnknown: the zero tried first failed or did not return; the e-stop stays latched.
        """
        await self.latch.reset(by=principal.name)
        return self.status()

    # ---- the worker ---------------------------------------------------------------------

    async def _work(self) -> None:
        while not self._stopping:
            job_id = await self._queue.get()
            await self._clear.wait()  # held while the e-stop is latched
            if self._stopping:
                return
            try:
                await self._run_one(job_id)
            except Exception:  # a journal or bookkeeping fault must not kill the only worker
                log.exception("scheduler failed around a job", extra={"event": "job.scheduler_error", "job_id": job_id})

    async def _run_one(self, job_id: str) -> None:
        cutoff = self.latch.fail_up_to_seq
        if cutoff:  # queued when an e-stop latched, even one the journal does not hold yet: never played
            failed = self.journal.fail_if_queued_up_to(job_id, cutoff, queued_error(self.latch.reason_of_failures))
            if failed is not None:
                self._announce(failed, by="e-stop")
                return
        job = self.journal.mark_running(job_id)
        if job is None:
            return  # cancelled or failed while it waited
        self._running_id = job_id
        self._run_done.clear()
        self._announce(job)
        latches = self.latch.count
        latched_before = self.controller.interlocks.estop_latched
        trips = self.controller.interlocks.trips
        summary: SequenceSummary | None = None
        error: BaseException | None = None
        try:
            loop = asyncio.get_running_loop()
            summary = await loop.run_in_executor(self._daq, self._play, job_id)
        except Exception as e:  # classified below; nothing escapes the worker
            error = e
        finally:
            self._running_id = None
        if isinstance(error, _NotStarted) and self._stopping and job_id not in self._cancel_requested:
            # Shut down before it touched the hardware: it goes back to the queue, not lost.
            requeued = self.journal.requeue(job_id)
            if requeued is not None:
                self._announce(requeued)
            self._run_done.set()
            return
        estop_changed = self.latch.count != latches  # counted when latched, not when its zero wait ended
        if not latched_before and self.controller.interlocks.estop_latched and not estop_changed:
            self.latch.by_fault()
        state, info = self._classify(job_id, summary, error, estop_changed=estop_changed)
        try:
            self.journal.set_corners(self.controller.corners)
        finally:
            final = self.journal.finish(
                job_id,
                state,
                error=info,
                summary_json=summary.model_dump_json() if summary is not None else None,
                from_states=("running",),
            )
            self._cancel_requested.discard(job_id)
            self._run_done.set()
        if final is not None:
            self._announce(final)
        if (
            isinstance(error, InterlockTripped)
            and not isinstance(error, EStopLatched)
            and self.controller.interlocks.trips != trips
        ):
            self.stats.runtime_interlock_trips += 1
            assert info is not None
            self.bus.publish("interlock", {"source": "run", "job_id": job_id, **info.model_dump(mode="json")})

    def _play(self, job_id: str) -> SequenceSummary:
        """DAQ thread: read the journaled document, re-validate (thermal state and corners may have changed), play.

        Read here, not on the event loop: a large document takes pydantic a while, and the
        outputs are at rest meanwhile (the previous job ended at 0 V; this one has not started).
        """
        if job_id in self._cancel_requested or self._stopping:
            raise _NotStarted("stopped before the hardware was touched", code="job.not_started")
        doc = self.journal.sequence_of(job_id) or {}
        if set(doc) == {"trajectory"}:  # a sequence document never has that key (extra="forbid")
            return self._play_trajectory(job_id, doc["trajectory"])
        sequence = parse_sequence(doc, f"job {job_id}")
        if job_id in self._cancel_requested or self._stopping:
            raise _NotStarted("stopped before the hardware was touched", code="job.not_started")
        if self.trajectories is None:
            return self.controller.run(sequence)
        before = self.trajectories.position()
        return self.trajectories.check_motion(sequence, self.controller.run(sequence), before)

    def _play_trajectory(self, job_id: str, doc: dict[str, Any]) -> SequenceSummary:
        """DAQ thread: plan from where the object is now and play, step by step; each step announced."""
        if self.trajectories is None:
            raise PlanningError("this service plans no trajectories", code="trajectory.unsupported")
        traj = self.trajectories.parse(doc, f"job {job_id}")

        def on_step(ev: StepEvent) -> None:
            self._on_loop(self.bus.publish, "trajectory", {"job_id": job_id, **dataclasses.asdict(ev)})

        return self.trajectories.run(
            traj, on_step=on_step, should_stop=lambda: job_id in self._cancel_requested or self._stopping
        )

    def _classify(
        self, job_id: str, summary: SequenceSummary | None, error: BaseException | None, *, estop_changed: bool
    ) -> tuple[JobState, ErrorInfo | None]:
        cancelled = job_id in self._cancel_requested
        reason = self.controller.interlocks.estop_reason
        estop_info = ErrorInfo(code="interlock.estop", message=f"aborted by the emergency stop ({reason})")
        if error is None:
            assert summary is not None
            if summary.outcome == "completed":
                return "succeeded", None
            if summary.outcome == "off_target" and summary.trajectory is not None:
                return "failed", ErrorInfo(code="trajectory.off_target", message=off_target_message(summary.trajectory))
            if estop_changed:
                return "failed", estop_info
            if cancelled:
                return "cancelled", ErrorInfo(code="job.cancelled", message="cancelled while running; outputs zeroed")
            if self._stopping:
                return "interrupted", ErrorInfo(
                    code="service.interrupted", message="the service was stopped while this job played"
                )
            return "failed", ErrorInfo(code="job.aborted", message="the generation was aborted")
        if isinstance(error, _NotStarted):
            return "cancelled", ErrorInfo(code="job.cancelled", message="cancelled before it played")
        if estop_changed and isinstance(error, (EStopLatched, DaqError)):
            return "failed", estop_info
        if cancelled and isinstance(error, DaqError):
            # An abort that lands between the card's start and the wait surfaces as a DaqError
            # from the driver's state check; the outputs are zero either way.
            return "cancelled", ErrorInfo(code="job.cancelled", message="cancelled while running; outputs zeroed")
        if self._stopping and isinstance(error, DaqError):
            return "interrupted", ErrorInfo(
                code="service.interrupted", message="the service was stopped while this job played"
            )
        if isinstance(error, DaqctlError):
            if not isinstance(error, (SequenceError, InterlockTripped)):
                log.error(
                    "job failed: %s", error, extra={"event": "job.daq_error", "job_id": job_id, "code": error.code}
                )
            return "failed", ErrorInfo.from_error(error)
        log.error(
            "job failed with an internal error", exc_info=error, extra={"event": "job.internal_error", "job_id": job_id}
        )
        return "failed", ErrorInfo(code="service.internal", message=f"internal error: {type(error).__name__}")

    def _announce(self, job: Job, *, by: str | None = None) -> None:
        data: dict[str, Any] = {"id": job.id, "state": job.state}
        if job.error is not None:
            data["error"] = job.error.model_dump(mode="json")
        if job.summary is not None:
            data["outcome"] = job.summary.outcome
            data["pulses"] = job.summary.pulse_count
        log.info(
            "job %s",
            job.state,
            extra={
                "event": f"job.{job.state}",
                "job_id": job.id,
                **({"by": by} if by else {}),
                **({"code": job.error.code} if job.error else {}),
            },
        )
        self.bus.publish("job", data)

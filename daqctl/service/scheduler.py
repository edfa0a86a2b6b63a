"""The scheduler: the one owner of the rig controller, running jobs one at a time in submission order.

The entry the HTTP layer calls. It wires the parts that do the work, each in a module of its own:
the queue and the DAQ worker (``_runner``), the check lanes' use (``_checking``), trajectory plans
and jobs (``_trajectory_jobs``), cancel (``_cancel``), the status (``_status``), the e-stop
(:mod:`daqctl.service.estop`). How they fit, and why: docs/internals/service.md.
"""

from __future__ import annotations

import asyncio
import json
import logging
import time
from typing import Any

from daqctl.control import RigController
from daqctl.drivers.card_state import CardState
from daqctl.errors import DaqError
from daqctl.models import SequenceSummary
from daqctl.planner.models import Plan, PlanGeometry
from daqctl.planner.multi_models import MultiPlan
from daqctl.planner.trajectory import MultiTrajectory, Trajectory
from daqctl.sequences import Sequence, Waveform
from daqctl.service._announcer import Announcer
from daqctl.service._cancel import JobCancel
from daqctl.service._checking import BodyChecks
from daqctl.service._limits import SchedulerLimits, SchedulerStats
from daqctl.service._recovery import RECOVERY_REASON, restore
from daqctl.service._runner import JobRunner
from daqctl.service._status import StatusView
from daqctl.service._trajectory_jobs import TrajectoryJobs
from daqctl.service.auth import Principal
from daqctl.service.checks import CheckLanes, Limits
from daqctl.service.errors import JobNotFound, NotReady, QueueFull
from daqctl.service.estop import EStopLatch
from daqctl.service.events import EventBus
from daqctl.service.journal import Journal, JournalHeatStore, Recovery
from daqctl.service.models import EStopResult, Job, JobState, ServiceStatus
from daqctl.service.trajectories import TrajectoryService

__all__ = ["RECOVERY_REASON", "Scheduler", "SchedulerLimits", "SchedulerStats"]

log = logging.getLogger("daqctl.service")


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
        self.journal = journal
        self.bus = bus
        self.backend = backend
        self.limits = limits or SchedulerLimits()
        self.stats = SchedulerStats()
        self.ready = False
        self.recovery: Recovery | None = None
        self._announcer = Announcer(bus)
        self._checks = BodyChecks(
            self.lanes,
            controller,
            self._announcer,
            Limits(max_sequence_s=self.limits.max_sequence_s, max_segments=self.limits.max_segments),
        )
        self._trajectory_jobs = TrajectoryJobs(trajectories, self._announcer)
        #: The e-stop: latch, zero, commit, announce, reset.
        self.latch = EStopLatch(
            controller,
            journal,
            zero_wait_s=self.limits.estop_zero_wait_s,
            card=card_state,
            on_loop=self._announcer.on_loop,
            publish=self.bus.publish,
            announce_job=lambda job, by: self._announcer.job(job, by=by),
            # The runner needs the latch, so it is built after it: these look it up when called.
            hold_queue=lambda: self._runner.hold(),
            release_queue=lambda: self._runner.release(),
        )
        self._runner = JobRunner(
            controller,
            journal,
            self._announcer,
            self.latch,
            self._trajectory_jobs,
            limits=self.limits,
            stats=self.stats,
        )
        self._cancel = JobCancel(journal, self._runner, self._announcer, wait_s=self.limits.cancel_wait_s)
        self._status = StatusView(controller, journal, bus, self.latch, backend=backend)

    # ---- lifecycle --------------------------------------------------------------------

    async def start(self, *, warm_up: Sequence | None = None) -> Recovery:
        """Zero the outputs, recover the journal, restore corners and the latch, start the worker.

        Args:
            warm_up: Simulator only: a 0 A sequence played once before anything else, so the
                physics' JIT compilation (seconds when the cache is cold) happens now, and the
                first job's simulated plate keeps pace with real time.
        """
        self._announcer.bind(asyncio.get_running_loop())
        self._announcer.follow_outputs(self.controller)
        lanes = asyncio.create_task(self.lanes.start())  # the check workers start meanwhile
        # Outputs first: open() writes 0 V on every channel before anything else happens.
        await self._runner.run_on_daq(self.controller.open)
        # The coils' heat from before (cooled by the time since), before anything plays: on a real
        # card its own state (heat, latch, corners) beside its lock; on the simulator the journal's heat.
        await self._runner.run_on_daq(self.controller.attach_state, JournalHeatStore(self.journal))
        if warm_up is not None:
            await self._warm_up(warm_up)
        await lanes
        rec = self.journal.recover()
        fault_reason = self.controller.interlocks.estop_reason  # a fault during the warm-up latched it
        self.recovery = rec
        restore(self.controller, self.journal, rec, fault_reason=fault_reason)
        for job_id in rec.queued:
            self._runner.enqueue(job_id)
        self._runner.start(held=self.controller.interlocks.estop_latched)
        self.latch.mirror()  # the card's own state file holds the latch as the service starts with it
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
        t0 = time.monotonic()
        try:
            await self._runner.run_on_daq(self.controller.run, sequence)
        except DaqError as e:
            log.warning("warm-up failed: %s", e, extra={"event": "service.warm_up", "code": e.code})
        log.info("warm-up done in %.3f s", time.monotonic() - t0, extra={"event": "service.warm_up"})

    def begin_shutdown(self) -> None:
        """Stop taking jobs and abort the running one now (SIGTERM): outputs to 0 V at once."""
        if self._runner.stopping:
            return
        self.ready = False
        self._runner.begin_shutdown()

    async def stop(self) -> None:
        """Shut down cleanly: the running job is ``interrupted``, the queue kept, outputs at 0 V."""
        self.begin_shutdown()
        await self._runner.join(self.limits.stop_wait_s)
        clean = False
        try:
            await asyncio.wait_for(self._runner.run_on_daq(self.controller.close), timeout=self.limits.stop_wait_s)
            clean = self._runner.running_id is None
        except Exception:  # the close must not hide the shutdown; next start zeros again
            log.exception("could not close the controller cleanly", extra={"event": "service.close_failed"})
        self._runner.close()
        self.lanes.close()
        self._trajectory_jobs.close()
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
        return await self._checks.validate(body, principal.name)

    async def validate_document(self, doc: dict[str, Any], *, principal: Principal) -> SequenceSummary:
        """:meth:`validate` of a sequence document built here (a planned trajectory's), not received."""
        return await self.validate(json.dumps({"sequence": doc}).encode(), principal=principal)

    async def waveform(self, body: bytes, *, principal: Principal) -> Waveform:
        """Read the body and compile it into each coil's current over time (validation lane); nothing is played."""
        return await self._checks.waveform(body, principal.name)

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
        outcome = await self._checks.check("submit", "submit", body, principal.name)
        if outcome.digest is None:  # the body could not be read: there is nothing a key could match
            self._checks.raise_for(outcome, source="submit")
        assert outcome.digest is not None and outcome.doc_text is not None
        if idempotency_key is not None:
            # Before the check's verdict: the same key and body are the same job even if the
            # present state would refuse it now, and another body under the key is a 409.
            existing = self.journal.find_by_key(idempotency_key, outcome.digest, submitted_by=principal.name)
            if existing is not None:
                return existing, False
        self._checks.raise_for(outcome, source="submit")
        if outcome.trajectory:
            planned = await self._trajectory_jobs.planned_sequence(json.loads(outcome.doc_text)["trajectory"])
            if planned is not None:
                await self._checks.check_planned(planned, principal.name)
        if self._runner.queued >= self.limits.max_queue:
            raise QueueFull(
                f"the queue already holds {self._runner.queued} jobs (max_queue {self.limits.max_queue})",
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
            self._runner.enqueue(job.id)
            self._announcer.job(job, by=principal.name)
        return job, created

    async def plan(self, traj: Trajectory | MultiTrajectory) -> Plan | MultiPlan:
        """``traj`` planned from now (the live position and corners), on the planning thread.

        Raises:
            PlanningError: this service plans no trajectories, or a target is unreachable
                (located under ``trajectory``).
        """
        return await self._trajectory_jobs.plan(traj)

    def geometry(self, traj: Trajectory | MultiTrajectory) -> PlanGeometry:
        """What a plan of ``traj`` keeps to, without planning (cheap: no search; on the caller's thread).

        Raises:
            PlanningError: this service plans no trajectories, or the rig names no object (located
                under ``trajectory``).
        """
        return self._trajectory_jobs.geometry(traj)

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

        Never shared across an event: an event's effect must be seen at once (see :class:`StatusView`).
        """
        return self._status.shared(max_age_s, self.status)  # through status(): the one way a snapshot is taken

    def status(self) -> ServiceStatus:
        """Backend, rig, e-stop, running job, queue, I²t headroom, corners and (simulator) plate and outputs."""
        return self._status.status(ready=self.ready, running_job=self._runner.running_id)

    # ---- cancel, e-stop -------------------------------------------------------------------

    async def cancel(self, job_id: str, *, principal: Principal) -> Job:
        """Drop a queued job, or abort the running one (outputs to 0 V) and wait for it to end.

        Raises:
            JobNotFound: no such job.
            JobNotCancellable: it has already finished.
        """
        return await self._cancel.cancel(job_id, by=principal.name)

    async def estop(self, reason: str | None, *, principal: Principal) -> EStopResult:
        """Latch the e-stop, abort and zero, fail the queue (:class:`EStopLatch`); never refused, never waits.

        Callable from any event loop; what belongs to the main loop is handed to it.
        """
        return await self.latch.press(
            reason or f"e-stop by {principal.name}", by=principal.name, aborted=self._runner.running_id
        )

    async def reset_estop(self, *, principal: Principal) -> ServiceStatus:
        """Clear the latch (an operator's explicit act) once a zero has succeeded; held jobs then run.

        Raises:
            OutputsUnknown: the zero tried first failed or did not return; the e-stop stays latched.
        """
        await self.latch.reset(by=principal.name)
        return self.status()

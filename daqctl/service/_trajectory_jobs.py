"""The scheduler's side of trajectories: plans on a thread of their own, trajectory jobs on the DAQ thread.

Planning needs the live position (the simulator's camera, posted positions), so it runs in this
process, on the planning thread, never in a check worker. A service built without a
:class:`~daqctl.service.trajectories.TrajectoryService` plays sequences only, and says so.
"""

from __future__ import annotations

import asyncio
import dataclasses
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Any

from daqctl.control import RigController
from daqctl.errors import PlanningError
from daqctl.execution.executor import StepEvent
from daqctl.models import SequenceSummary
from daqctl.planner.models import Plan, PlanGeometry
from daqctl.planner.multi_models import MultiPlan
from daqctl.planner.trajectory import MultiTrajectory, Trajectory
from daqctl.sequences import Sequence
from daqctl.service._announcer import Announcer
from daqctl.service.trajectories import TrajectoryService

if TYPE_CHECKING:  # imported when a job of several objects runs (TrajectoryService.run)
    from daqctl.execution.multi import WindowEvent


def is_trajectory_job(doc: dict[str, Any]) -> bool:
    """Whether a journaled document is a trajectory's (a sequence document never has that key: extra="forbid")."""
    return set(doc) == {"trajectory"}


class TrajectoryJobs:
    """Plans trajectories for requests and submissions, and plays trajectory jobs.

    Args:
        trajectories: Plans and plays on this rig (``None``: only sequences are accepted).
        announcer: Where each step of a playing trajectory job is announced.
    """

    def __init__(self, trajectories: TrajectoryService | None, announcer: Announcer) -> None:
        self.trajectories = trajectories
        self.announcer = announcer
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="daqctl-plan")

    def _service(self) -> TrajectoryService:
        if self.trajectories is None:
            raise PlanningError("this service plans no trajectories", code="trajectory.unsupported")
        return self.trajectories

    async def plan(self, traj: Trajectory | MultiTrajectory) -> Plan | MultiPlan:
        """``traj`` planned from now (the live position and corners), on the planning thread.

        Raises:
            PlanningError: this service plans no trajectories, or a target is unreachable
                (located under ``trajectory``).
        """
        trajectories = self._service()
        loop = asyncio.get_running_loop()
        try:
            return await loop.run_in_executor(self._pool, trajectories.plan, traj)
        except PlanningError as e:
            raise e.within("trajectory") from None

    def geometry(self, traj: Trajectory | MultiTrajectory) -> PlanGeometry:
        """What a plan of ``traj`` keeps to, without planning (no search; on the caller's thread).

        Raises:
            PlanningError: this service plans no trajectories, or the rig names no object (located
                under ``trajectory``).
        """
        trajectories = self._service()
        try:
            return trajectories.geometry(traj)
        except PlanningError as e:
            raise e.within("trajectory") from None

    async def planned_sequence(self, doc: dict[str, Any]) -> dict[str, Any] | None:
        """The sequence document a submitted trajectory plans to now (``None``: no step needed)."""
        trajectories = self._service()
        try:
            traj = trajectories.parse(doc, "trajectory")
        except PlanningError as e:
            raise e.within("trajectory") from None
        return (await self.plan(traj)).sequence

    def play(self, job_id: str, doc: dict[str, Any], *, should_stop: Callable[[], bool]) -> SequenceSummary:
        """DAQ thread: plan from where the object is now and play, step by step; each step announced.

        Several objects: each played chunk of windows announced (``trajectory_windows``; a closed
        loop's chunk is ``replan_every_steps`` windows, an open loop is one chunk, announced at its end).
        """
        trajectories = self._service()
        traj = trajectories.parse(doc, f"job {job_id}")
        publish = self.announcer.bus.publish

        def on_step(ev: StepEvent) -> None:
            self.announcer.on_loop(publish, "trajectory", {"job_id": job_id, **dataclasses.asdict(ev)})

        def on_window(ev: WindowEvent) -> None:
            self.announcer.on_loop(publish, "trajectory_windows", {"job_id": job_id, **dataclasses.asdict(ev)})

        return trajectories.run(traj, on_step=on_step, on_window=on_window, should_stop=should_stop)

    def play_sequence(self, controller: RigController, sequence: Sequence) -> SequenceSummary:
        """DAQ thread: play a sequence job; with trajectories, its motion is checked against the step table."""
        if self.trajectories is None:
            return controller.run(sequence)
        before = self.trajectories.position()
        return self.trajectories.check_motion(sequence, controller.run(sequence), before)

    def close(self) -> None:
        """Stop the planning thread (a plan still running is dropped)."""
        self._pool.shutdown(wait=False, cancel_futures=True)

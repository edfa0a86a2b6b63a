"""Trajectories in the service: plans for ``POST /trajectories/plan``, trajectory jobs, posted positions.

Why a part of its own: the scheduler stays the one owner of the controller and of the job
lifecycle; this object only knows how to plan on this rig (its step table and planner) and
how to run a trajectory on the scheduler's DAQ thread (:class:`TrajectoryExecutor`), with
the position source the backend has: the simulator's camera, or the positions a camera
process posts (``POST /positions``).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from daqctl.control import RigController
from daqctl.errors import DaqctlError, PlanningError
from daqctl.execution.executor import StepEvent, TrajectoryExecutor, known_position, sim_camera
from daqctl.execution.motion import expected_motion_um, weak_move_warning
from daqctl.execution.positions import PositionBoard, PositionReading, PositionSource, PositionTimeout
from daqctl.models import MultiTrajectoryResult, SequenceSummary, TrajectoryResult
from daqctl.planner.geometry import Workspace, rig_object_um, workspace_for
from daqctl.planner.models import Plan, PlanGeometry
from daqctl.planner.multi import MultiPlanner
from daqctl.planner.multi_models import MultiPlan
from daqctl.planner.plan import Planner
from daqctl.planner.table import resolve_step_table
from daqctl.planner.trajectory import MultiTrajectory, Trajectory, parse_trajectory_document
from daqctl.sequences import Sequence

if TYPE_CHECKING:  # the executor of several objects is imported when one runs (as in run())
    from daqctl.execution.multi import WindowEvent

log = logging.getLogger("daqctl.service")


def off_target_message(result: TrajectoryResult) -> str:
    """Why a trajectory that played whole is not a success, and what to do about it."""
    e = result.final_error_um or [math.nan, math.nan]
    tol = result.tolerance_um if result.tolerance_um is not None else math.nan
    advice = (
        f"re-plan more often (replan_every_steps: {max(1, result.replan_every_steps // 2)})"
        if result.replan_every_steps is not None and result.replan_every_steps > 1
        else "run it closed loop: re-plan every few steps (replan_every_steps: 6)"
        if result.replan_every_steps is None
        else "check the camera and the step table (a closed loop re-planning after every step still missed)"
    )
    return (
        f"ended ({e[0]:.0f}, {e[1]:.0f}) µm from the last target, beyond its tolerance of {tol:g} µm "
        f"after {result.steps} steps: {advice}, or calibrate the step table again"
    )


def multi_off_target_message(result: MultiTrajectoryResult) -> str:
    """Which objects of several ended beyond the tolerance, by how much, and what to do about it."""
    missed = [o for o in result.objects if o.reached is False]
    each = "; ".join(
        f"{o.name} ({(o.final_error_um or [math.nan, math.nan])[0]:.0f}, "
        f"{(o.final_error_um or [math.nan, math.nan])[1]:.0f}) µm from its last target"
        for o in missed
    )
    advice = (
        f"re-plan more often (replan_every_steps: {max(1, result.replan_every_steps // 2)})"
        if result.replan_every_steps is not None and result.replan_every_steps > 1
        else "run it closed loop: re-plan every few windows (replan_every_steps: 8)"
        if result.replan_every_steps is None
        else "check the cameras and the step table"
    )
    return (
        f"{each}, beyond the tolerance of {result.tolerance_um:g} µm after {result.windows} windows: {advice}, "
        "or calibrate the step table again"
    )


class TrajectoryService:
    """Plans and runs trajectories on the service's controller.

    Args:
        controller: The scheduler's controller.
        planner: The rig's planner (``None``: no step table; planning is refused with why).
        missing: Why there is no planner (the message a plan request gets).
        position_timeout_s: How long a closed loop waits for a fresh posted position.
        posted: Use posted positions even on the simulator (to try a camera process on it).
    """

    def __init__(
        self,
        controller: RigController,
        planner: Planner | None,
        *,
        missing: str | None = None,
        position_timeout_s: float = 5.0,
        posted: bool = False,
    ) -> None:
        self.controller = controller
        self.planner = planner
        self.missing = missing
        self.board = PositionBoard()
        camera = None if posted else sim_camera(controller)
        #: The simulator's camera when there is one, else what a camera process posts.
        self.source: PositionSource = camera if camera is not None else self.board
        self.position_timeout_s = position_timeout_s
        self._multi_planner: MultiPlanner | None = None

    @classmethod
    def for_rig(
        cls,
        controller: RigController,
        rig_path: str | Path | None,
        *,
        step_table: str | Path | None = None,
        position_timeout_s: float = 5.0,
        posted: bool = False,
    ) -> TrajectoryService:
        """Load the step table (given, else the rig's); without one the service runs, and says why it cannot plan."""
        try:
            table = resolve_step_table(controller.rig, rig_path, step_table)
        except PlanningError as e:
            log.warning("no trajectory planning: %s", e.message, extra={"event": "trajectory.no_table"})
            return cls(controller, None, missing=e.message, position_timeout_s=position_timeout_s, posted=posted)
        planner = Planner(table, controller.rig)
        log.info(
            "step table loaded: %s (%d rows)",
            table.source(),
            len(table.rows),
            extra={"event": "trajectory.table", "sha256": table.digest},
        )
        return cls(controller, planner, position_timeout_s=position_timeout_s, posted=posted)

    def warm_up(self) -> threading.Thread | None:
        """Compile the search (numba) in the background, so the first plan answers at once."""
        planner = self.planner
        if planner is None:
            return None

        def work() -> None:
            try:
                start = self._start(Trajectory(targets_um=[(0.0, 0.0)]), required=False)
                if start is not None:
                    traj = Trajectory(start_um=start, targets_um=[start], safety_margin_um=0.0)
                    planner.plan(traj, corners=dict(self.controller.corners))
            except DaqctlError as e:  # a warm-up is an optimisation: say why, never fail the service
                log.info("planner warm-up skipped: %s", e.message, extra={"event": "trajectory.warm_up"})

        t = threading.Thread(target=work, name="daqctl-planner-warm-up", daemon=True)
        t.start()
        return t

    def _planner(self) -> Planner:
        if self.planner is None:
            raise PlanningError(self.missing or "no step table", code="step_table.missing")
        return self.planner

    def _start(self, traj: Trajectory, *, required: bool = True) -> tuple[float, float] | None:
        """Where a plan starts: the document's ``start_um`` (a plan plays nothing: "what if it were
        there" is a fair question), else the position the service knows. A trajectory *job* starts
        from the known position whatever its document says (``TrajectoryExecutor.start_of``)."""
        if traj.start_um is not None:
            return (float(traj.start_um[0]), float(traj.start_um[1]))
        known = known_position(self.source)
        if known is not None:
            return known
        r: PositionReading | None = self.source.latest()
        if r is None and required:
            raise PlanningError(
                "start_um: required (no position of the object is known: the camera has posted none)",
                code="trajectory.start",
            )
        return None if r is None else r.position_um

    def plan(self, traj: Trajectory | MultiTrajectory) -> Plan | MultiPlan:
        """Plan from the given start, else the latest measured position, and the tracked corners.

        Several objects: each from its given start, else (the simulator) where its plate is.
        """
        planner = self._planner()
        if isinstance(traj, MultiTrajectory):
            from daqctl.execution.multi import MultiExecutor

            ex = MultiExecutor(self.controller, self._multi(planner))
            starts = ex.starts(traj)
            given = {o.name: (float(o.start_um[0]), float(o.start_um[1])) for o in traj.objects if o.start_um}
            return ex.planner.plan(traj, starts={**starts, **given}, corners=dict(self.controller.corners))
        start = self._start(traj)
        return planner.plan(traj, start_um=start, corners=dict(self.controller.corners))

    def _multi(self, planner: Planner) -> MultiPlanner:
        """The planner of several objects on the same table and rig (built once)."""
        if self._multi_planner is None:
            self._multi_planner = MultiPlanner(planner.table, self.controller.rig, config=planner.config)
        return self._multi_planner

    def geometry(self, traj: Trajectory | MultiTrajectory) -> PlanGeometry:
        """The reachable area and the inflated obstacles a plan of ``traj`` keeps to (see :meth:`Planner.geometry`).

        Raises:
            PlanningError: a document of several objects (each object's plan carries its own).
        """
        if isinstance(traj, MultiTrajectory):
            raise PlanningError(
                "geometry: a document of several objects has one per object: plan it (each object's plan gives its "
                "boundary_um and inflated_obstacles)",
                code="trajectory.unsupported",
            )
        return self._planner().geometry(traj)

    def position(self) -> PositionReading | None:
        """The position the service knows now (the simulator's camera, else the last one posted)."""
        return self.source.latest()

    def workspace(self) -> Workspace | None:
        """The reachable area of the rig's conveyed object (``None``: the rig names none)."""
        obj = rig_object_um(self.controller.rig)
        return workspace_for(self.controller.rig, obj) if obj is not None else None

    def check_motion(
        self, sequence: Sequence, summary: SequenceSummary, before: PositionReading | None = None
    ) -> SequenceSummary:
        """The summary of a played sequence, with a weak-move warning when its plate moved far less
        than its steps expect (the step table).

        Measured by the simulated plate, unless the service reads posted positions (a real rig,
        or ``positions = "posted"``): then by the position posted before it (``before``) and the
        first one posted after it ended, waited for at most ``position_timeout_s`` (a camera
        posts every few tens of ms; the last one before the end may predate the last steps).
        Nothing posted before it, or none in time after: nothing is said (logged).
        """
        planner = self.planner
        if planner is None or summary.outcome != "completed":
            return summary
        expected, steps = expected_motion_um(sequence, planner.table)
        if summary.plate is not None and self.source is not self.board:
            moved = (summary.plate.displacement_um[0], summary.plate.displacement_um[1])
            by = "simulated plate"
        elif self.source is self.board and before is not None:
            ended_s = time.monotonic()
            try:
                after = self.board.read(after_s=ended_s, timeout_s=self.position_timeout_s)
            except PositionTimeout:
                log.info(
                    "the motion of the job is not checked: no position was posted within %g s after it",
                    self.position_timeout_s,
                    extra={"event": "job.motion_unchecked"},
                )
                return summary
            moved = (after.position_um[0] - before.position_um[0], after.position_um[1] - before.position_um[1])
            by = f"posted positions by {after.by}"
        else:
            return summary
        warning = weak_move_warning(expected, moved, steps, measured_by=by, workspace=self.workspace())
        if warning is None:
            return summary
        log.warning("%s", warning, extra={"event": "job.weak_move"})
        return summary.model_copy(update={"warnings": [*summary.warnings, warning]})

    def parse(self, doc: dict[str, object], source: str) -> Trajectory | MultiTrajectory:
        """A stored trajectory document, validated again (a journal row is input too)."""
        return parse_trajectory_document(doc, source)

    def run(
        self,
        traj: Trajectory | MultiTrajectory,
        *,
        on_step: Callable[[StepEvent], None] | None = None,
        should_stop: Callable[[], bool] | None = None,
        chunk_steps: int = 1,
        on_window: Callable[[WindowEvent], None] | None = None,
    ) -> SequenceSummary:
        """DAQ thread: play ``traj`` (open loop a step at a time, for live progress; closed loop as it asks).

        Several objects: their windows in one sequence open loop, or chunk by chunk closed loop
        (:class:`~daqctl.execution.multi.MultiExecutor`); no per-step events, ``on_window`` after
        each played chunk (open loop: once, at the end).
        """
        if isinstance(traj, MultiTrajectory):
            from daqctl.execution.multi import MultiExecutor

            summary, _result = MultiExecutor(self.controller, self._multi(self._planner())).run(
                traj, on_window=on_window, should_stop=should_stop
            )
            return summary
        executor = TrajectoryExecutor(
            self.controller, self._planner(), source=self.source, position_timeout_s=self.position_timeout_s
        )
        return executor.run(traj, chunk_steps=chunk_steps, on_step=on_step, should_stop=should_stop)

"""Run a trajectory on a rig: plan, compile to core sequences, play them, measure, re-plan.

Open loop, the plan's steps are played as planned, in chunks; closed loop, the rest is planned
again from a fresh position every N steps, and each target is measured and corrected a few
times. Every sample goes through the controller. The design: docs/internals/control.md.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from daqctl.control import RigController
from daqctl.errors import PlanningError, Problem
from daqctl.execution.cooling import run_cooled
from daqctl.execution.motion import weak_move_warning
from daqctl.execution.positions import CameraPlant, PositionReading, PositionSource, SimCamera
from daqctl.models import CameraReading, PlateMotion, SequenceSummary, TrajectoryResult
from daqctl.planner.geometry import plate_start_um, workspace_for
from daqctl.planner.models import Plan, PlannedStep
from daqctl.planner.plan import Planner, compile_steps
from daqctl.planner.trajectory import Trajectory
from daqctl.rig import Rig, known_corner
from daqctl.sequences import parse_sequence

Point = tuple[float, float]


@dataclass(frozen=True)
class StepEvent:
    """Progress after one played step (the service's ``trajectory`` event)."""

    step: int
    steps_total: int
    target: int
    predicted_um: list[float]
    measured_um: list[float] | None
    #: How many targets the trajectory visits (a page shows "target i of m").
    targets_total: int | None = None


def sim_camera(controller: RigController) -> SimCamera | None:
    """The simulator's camera in the array's frame, when the controller drives a simulated plant."""
    plant = controller.plant
    if isinstance(plant, CameraPlant):
        return SimCamera(plant, plate_start_um(controller.rig))
    return None


#: A posted position younger than this (s) is "where the object is" for a trajectory's start.
KNOWN_POSITION_S = 60.0


def known_position(source: PositionSource | None, max_age_s: float = KNOWN_POSITION_S) -> Point | None:
    """Where the object is now, if the source knows: the simulator's camera always, posts while fresh."""
    if source is None:
        return None
    r = source.latest()
    if r is None or (not isinstance(source, SimCamera) and time.monotonic() - r.t_s > max_age_s):
        return None
    return r.position_um


def sim_rig_starting_at(rig: Rig, start_um: tuple[float, float] | None) -> Rig:
    """The rig with its simulated plate starting at ``start_um`` (array frame): on the simulator the
    object is where the trajectory says it is."""
    if start_um is None or rig.physics is None:
        return rig
    plate = rig.physics.plate.model_copy(update={"start_center_mm": (start_um[0] / 1000.0, start_um[1] / 1000.0)})
    return rig.model_copy(update={"physics": rig.physics.model_copy(update={"plate": plate})})


def plate_now_um(controller: RigController) -> Point | None:
    """The simulated plate's true centre in the array's frame (``None`` on a real rig)."""
    if controller.plant is None:
        return None
    x, y, _turn = controller.plant.plate_pose()
    ox, oy = plate_start_um(controller.rig)
    return (ox + x, oy + y)


@dataclass
class _Progress:
    """What a trajectory's run has played and seen so far (its result is built from it)."""

    targets: list[Point]
    start: Point
    #: The plan's predicted position after each played step (the start first).
    predicted: list[list[float]]
    #: The simulated plate after each played step (the start first; ``None`` where not known).
    measured: list[list[float] | None]
    played: list[PlannedStep] = field(default_factory=list)
    camera: list[CameraReading] = field(default_factory=list)
    summaries: list[SequenceSummary] = field(default_factory=list)
    replans: int = 0
    cooling_s: float = 0.0

    @classmethod
    def starting(cls, traj: Trajectory, start: Point, plate_now: Point | None) -> _Progress:
        """Nothing played yet, from ``start`` (the simulated plate at ``plate_now``, if known)."""
        targets = [(float(t[0]), float(t[1])) for t in traj.targets_um]
        return cls(targets, start, [list(start)], [list(plate_now) if plate_now is not None else None])


class TrajectoryExecutor:
    """Plays trajectories through one controller.

    Args:
        controller: The rig's controller (open).
        planner: The planner (its step table and rig).
        source: Where positions come from (closed loop; the start when ``start_um`` is omitted).
        position_timeout_s: How long to wait for a fresh position.
        max_rounds: Measure-and-correct rounds at a target before moving on.
        max_cooling_s: Longest 0 V wait for the coils to cool before one chunk.
    """

    def __init__(
        self,
        controller: RigController,
        planner: Planner,
        *,
        source: PositionSource | None = None,
        position_timeout_s: float = 5.0,
        max_rounds: int = 4,
        max_cooling_s: float = 120.0,
    ) -> None:
        self.controller = controller
        self.planner = planner
        self.source = source
        self.position_timeout_s = position_timeout_s
        self.max_rounds = max_rounds
        self.max_cooling_s = max_cooling_s

    def start_of(self, traj: Trajectory) -> Point:
        """The trajectory's start: where the object is known to be, else as given, else a reading.

        Why the known position wins over ``start_um``: a document planned or written earlier
        carries where the object was then; after other jobs moved it, planning from there would
        drive it the wrong way (the simulator's camera, or a position posted within
        :data:`KNOWN_POSITION_S`, is where it is now).

        Raises:
            PlanningError: none of them is known.
        """
        known = known_position(self.source)
        if known is not None:
            return known
        if traj.start_um is not None:
            return (float(traj.start_um[0]), float(traj.start_um[1]))
        if self.source is not None:
            r = self.source.latest() or self.source.read(after_s=-math.inf, timeout_s=self.position_timeout_s)
            return r.position_um
        raise PlanningError(
            "start_um: required (no position of the object is known: no camera, none posted)",
            [Problem(loc="start_um", message="required: no position of the object is known")],
            code="trajectory.start",
        )

    def plan(self, traj: Trajectory) -> Plan:
        """Plan ``traj`` from its start and the controller's tracked corners."""
        return self.planner.plan(traj, start_um=self.start_of(traj), corners=dict(self.controller.corners))

    def run(
        self,
        traj: Trajectory,
        *,
        chunk_steps: int | None = None,
        on_step: Callable[[StepEvent], None] | None = None,
        should_stop: Callable[[], bool] | None = None,
    ) -> SequenceSummary:
        """Play ``traj``; block until done, stopped or failed.

        Args:
            traj: The trajectory.
            chunk_steps: Open loop: steps per played sequence (default: all in one).
            on_step: Called after each played step (from this thread).
            should_stop: Checked before each chunk; ``True`` ends the run (outcome ``aborted``).

        Raises:
            PlanningError: no plan (unreachable target, ...); nothing was played.
            PositionTimeout: closed loop without a fresh position; the steps before were played.
            DaqctlError: as :meth:`RigController.run`.
        """
        closed = traj.replan_every_steps is not None
        if closed and self.source is None:
            raise PlanningError(
                "replan_every_steps: a closed loop needs positions (the simulator's camera, or POST /api/v1/positions)",
                [Problem(loc="replan_every_steps", message="no position source on this backend")],
                code="trajectory.no_position",
            )
        start = self.start_of(traj)
        plan = self.planner.plan(traj, start_um=start, corners=dict(self.controller.corners))
        progress = _Progress.starting(traj, start, plate_now_um(self.controller))
        chunk = traj.replan_every_steps or chunk_steps or max(1, plan.step_count)
        outcome = self._play(traj, plan, progress, chunk=chunk, closed=closed, on_step=on_step, should_stop=should_stop)
        return self._outcome(traj, progress, outcome)

    def _play(
        self,
        traj: Trajectory,
        plan: Plan,
        progress: _Progress,
        *,
        chunk: int,
        closed: bool,
        on_step: Callable[[StepEvent], None] | None,
        should_stop: Callable[[], bool] | None,
    ) -> str:
        """Play the plan's steps chunk by chunk; closed loop, correct after each chunk. Returns the outcome.

        ``completed`` when every step played (or no target is left to correct toward), else the
        played chunk's outcome, or ``aborted`` when ``should_stop`` said so before a chunk.
        """
        remaining = list(plan.steps)
        plan_pred = plan.predicted_um
        idx = 0  # the first remaining step's index in the plan
        rounds: dict[int, int] = {}  # measure-and-correct rounds per target
        while remaining:
            if should_stop is not None and should_stop():
                return "aborted"
            part = remaining[:chunk]
            home = plan.home_corner if not progress.played else None  # corners unknown (a crash): home first
            summary, t_after = self._play_chunk(traj, part, home, progress)
            self._follow_steps(summary, part, plan_pred, idx, len(remaining), progress, on_step)
            if summary.outcome != "completed":
                return summary.outcome or "aborted"
            remaining = remaining[len(part) :]
            idx += len(part)
            if not closed:
                continue
            replanned = self._correct(traj, part, remaining, rounds, t_after, progress)
            if replanned is None:
                break
            plan = replanned
            remaining = list(plan.steps)
            plan_pred = plan.predicted_um
            idx = 0
        return "completed"

    def _play_chunk(
        self, traj: Trajectory, part: list[PlannedStep], home: str | None, progress: _Progress
    ) -> tuple[SequenceSummary, float]:
        """Compile ``part`` to a core sequence and play it (after the coils cooled, if need be).

        Returns:
            Its summary, and when it ended (``time.monotonic()``: a position after it is fresh).
        """
        doc = compile_steps(part, self.planner.table, name=traj.name, home=home)
        assert doc is not None
        summary, waited = run_cooled(
            self.controller, parse_sequence(doc, "the planned sequence"), max_wait_s=self.max_cooling_s
        )
        t_after = time.monotonic()
        progress.summaries.append(summary)
        progress.cooling_s += waited
        return summary, t_after

    def _follow_steps(
        self,
        summary: SequenceSummary,
        part: list[PlannedStep],
        plan_pred: list[list[float]],
        idx: int,
        n_remaining: int,
        progress: _Progress,
        on_step: Callable[[StepEvent], None] | None,
    ) -> None:
        """Record the steps of a played chunk (all, or those a stopped one played) and report each.

        ``plan_pred``: the plan's predicted positions, the chunk's first step at ``idx``.
        """
        ends = _step_ends(summary, self.controller)
        n_played = len(part) if summary.outcome == "completed" else min(len(part), len(ends or []))
        for i in range(n_played):
            progress.played.append(part[i])
            progress.predicted.append(list(plan_pred[idx + i + 1]))
            progress.measured.append(list(ends[i]) if ends is not None and i < len(ends) else None)
            if on_step is not None:
                on_step(
                    StepEvent(
                        step=len(progress.played),
                        steps_total=len(progress.played) + n_remaining - i - 1,
                        target=part[i].target,
                        predicted_um=progress.predicted[-1],
                        measured_um=progress.measured[-1],
                        targets_total=len(progress.targets),
                    )
                )

    def _correct(
        self,
        traj: Trajectory,
        part: list[PlannedStep],
        remaining: list[PlannedStep],
        rounds: dict[int, int],
        t_after: float,
        progress: _Progress,
    ) -> Plan | None:
        """Closed loop: measure after the chunk and plan the rest from there; ``None``: no target left.

        A target whose leg is done counts a measure-and-correct round; after ``max_rounds`` of
        them the plan moves on to the next target.

        Raises:
            PositionTimeout: no fresh position in time.
        """
        assert self.source is not None
        reading = self.source.read(after_s=t_after, timeout_s=self.position_timeout_s)
        progress.camera.append(
            CameraReading(after_step=len(progress.played), position_um=list(reading.position_um), by=reading.by)
        )
        k = part[-1].target
        if not remaining or remaining[0].target != k:  # leg k is done: count a measure-and-correct round
            rounds[k] = rounds.get(k, 0) + 1
        first = k + 1 if rounds.get(k, 0) > self.max_rounds else k
        if first >= len(progress.targets):
            return None
        plan = self.planner.plan(
            traj,
            start_um=reading.position_um,
            corners=dict(self.controller.corners),
            first_target=first,
            measured_start=True,
        )
        progress.replans += 1
        return plan

    def _outcome(self, traj: Trajectory, progress: _Progress, outcome: str) -> SequenceSummary:
        """The run's summary: every chunk merged, where it ended against the last target, a weak move warned of.

        A run that played whole but did not reach the last target within tolerance is ``off_target``.
        """
        targets, start, played = progress.targets, progress.start, progress.played
        final = self._final_position(progress.measured, progress.camera)
        error = [targets[-1][0] - final[0], targets[-1][1] - final[1]] if final is not None else None
        reached = None if error is None else bool(max(abs(error[0]), abs(error[1])) <= traj.tolerance_um)
        if outcome == "completed" and reached is False:
            outcome = "off_target"  # it played whole but did not get there: not a success
        result = TrajectoryResult(
            targets_um=[list(t) for t in targets],
            start_um=list(start),
            predicted_um=progress.predicted,
            measured_um=progress.measured,
            camera_um=progress.camera,
            final_position_um=list(final) if final is not None else None,
            final_error_um=error,
            step_end_rmse_um=_rmse(progress.predicted, progress.measured),
            steps=len(played),
            tolerance_um=traj.tolerance_um,
            reached=reached,
            replans=progress.replans,
            replan_every_steps=traj.replan_every_steps,
            energy_a2s=sum(s.energy_a2s for s in played),
            cooling_wait_s=progress.cooling_s,
        )
        merged = _merge(progress.summaries, self.controller, outcome, result)
        if final is not None and played:
            expected = (sum(st.expected_um[0] for st in played), sum(st.expected_um[1] for st in played))
            moved = (final[0] - start[0], final[1] - start[1])
            by = "simulated plate" if progress.measured[-1] is not None else "measured position"
            workspace = workspace_for(self.controller.rig, self.planner.object_um(traj))
            warning = weak_move_warning(expected, moved, len(played), measured_by=by, workspace=workspace)
            if warning is not None:
                merged = merged.model_copy(update={"warnings": [*merged.warnings, warning]})
        return merged

    def _final_position(self, measured: list[list[float] | None], camera: list[CameraReading]) -> Point | None:
        """The simulated plate if known, else a last camera reading (taken now when none is fresh)."""
        if measured and measured[-1] is not None:
            return (measured[-1][0], measured[-1][1])
        if camera:
            return (camera[-1].position_um[0], camera[-1].position_um[1])
        if self.source is not None:
            r: PositionReading = self.source.read(after_s=time.monotonic(), timeout_s=self.position_timeout_s)
            return r.position_um
        return None


def _step_ends(summary: SequenceSummary, controller: RigController) -> list[Point] | None:
    """The simulated plate after each step of a played chunk, array frame (``None``: no plate reported)."""
    plate = summary.plate
    if plate is None or plate.final_position_um is None:
        return None
    ox, oy = plate_start_um(controller.rig)
    steps = np.asarray(plate.steps_um, dtype=np.float64).reshape(-1, 2)
    end = np.asarray(plate.final_position_um, dtype=np.float64)
    first = end - np.asarray(plate.displacement_um, dtype=np.float64)
    pos = first + np.cumsum(steps, axis=0)
    return [(ox + float(p[0]), oy + float(p[1])) for p in pos]


def _rmse(predicted: list[list[float]], measured: list[list[float] | None]) -> list[float] | None:
    pairs = [(p, m) for p, m in zip(predicted[1:], measured[1:], strict=True) if m is not None]
    if not pairs:
        return None
    d = np.array([[m[0] - p[0], m[1] - p[1]] for p, m in pairs])
    return [float(np.sqrt(np.mean(d[:, 0] ** 2))), float(np.sqrt(np.mean(d[:, 1] ** 2)))]


def _merge(
    summaries: list[SequenceSummary], controller: RigController, outcome: str, result: TrajectoryResult
) -> SequenceSummary:
    """One summary for every chunk played: sums, worst headroom and duty, first and last corners."""
    rig = controller.rig
    if not summaries:
        corners = {a: known_corner(c) for a, c in controller.corners.items()}  # None: not known
        return SequenceSummary(
            duration_s=0.0,
            samples_per_channel=0,
            sample_rate_hz=rig.daq.sample_rate_hz,
            pulse_count=0,
            ramp_count=0,
            step_count=0,
            channels=list(rig.daq.channels),
            peak_current_a={},
            i2t_headroom={
                k: round(v, 6) for k, v in controller.interlocks.headroom(controller.driver.clock_s()).items()
            },
            duty_peak={},
            initial_corners=corners,
            final_corners=corners,
            outcome=outcome,
            trajectory=result,
        )
    first, last = summaries[0], summaries[-1]
    peak: dict[str, float] = {}
    head: dict[str, float] = {}
    duty: dict[str, float] = {}
    for s in summaries:
        for k, v in s.peak_current_a.items():
            peak[k] = max(peak.get(k, 0.0), v)
        for k, v in s.i2t_headroom.items():
            head[k] = min(head.get(k, 1.0), v)
        for k, v in s.duty_peak.items():
            duty[k] = max(duty.get(k, 0.0), v)
    plate = None
    plates = [s.plate for s in summaries if s.plate is not None]
    if plates and last.plate is not None:
        plate = PlateMotion(
            displacement_um=[sum(p.displacement_um[0] for p in plates), sum(p.displacement_um[1] for p in plates)],
            steps_um=[st for p in plates for st in p.steps_um],
            final_position_um=last.plate.final_position_um,
            camera_position_um=last.plate.camera_position_um,
            final_rotation_mrad=last.plate.final_rotation_mrad,
        )
    return SequenceSummary(
        duration_s=sum(s.duration_s for s in summaries),
        samples_per_channel=sum(s.samples_per_channel for s in summaries),
        sample_rate_hz=first.sample_rate_hz,
        pulse_count=sum(s.pulse_count for s in summaries),
        ramp_count=sum(s.ramp_count for s in summaries),
        step_count=sum(s.step_count for s in summaries),
        channels=first.channels,
        peak_current_a=peak,
        i2t_headroom=head,
        duty_peak=duty,
        initial_corners=first.initial_corners,
        final_corners=last.final_corners,
        outcome=outcome,
        plate=plate,
        simulated_corners=last.simulated_corners,
        trajectory=result,
    )

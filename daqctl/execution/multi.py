"""Several objects run together: the plan's windows played through the controller, each object measured and corrected.

Open loop the windows are played as planned. Closed loop (``replan_every_steps`` N), after every
N windows each object's position is read from its own camera (on the simulator, the camera of
the plate of that name) and the rest is planned again from there for every object; once every
window has played, each object is measured and corrected until its residual is within
:data:`FINE_UM` on both axes (a few rounds at most). Every sample goes through the controller.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

from daqctl.control import RigController
from daqctl.errors import PlanningError, Problem
from daqctl.execution.cooling import run_cooled
from daqctl.models import MultiTrajectoryResult, ObjectRunResult, SequenceSummary
from daqctl.planner.multi import MultiPlanner
from daqctl.planner.multi_models import MultiPlan
from daqctl.planner.trajectory import MultiTrajectory
from daqctl.rig import Rig
from daqctl.sequences import parse_sequence

Point = tuple[float, float]

#: How close (µm, each axis) the closed loop corrects every object to its target: well below the
#: 11 µm smallest step of daa-2x2's table (a residual under half of it is reached by overshooting and
#: coming back), and ten times the camera's 0.3 µm noise.
FINE_UM = 2.5


def sim_rig_with_starts(rig: Rig, starts: dict[str, tuple[float, float]]) -> Rig:
    """The rig with each simulated plate named in ``starts`` starting there (array frame, µm): on the
    simulator the objects are where the document says they are."""
    if not starts or rig.physics is None:
        return rig
    plates = tuple(
        p.model_copy(update={"start_center_mm": (starts[p.name][0] / 1000.0, starts[p.name][1] / 1000.0)})
        if p.name in starts
        else p
        for p in rig.physics.all_plates
    )
    update = {"plates": plates, "plate": plates[0]} if rig.physics.plates else {"plate": plates[0]}
    return rig.model_copy(update={"physics": rig.physics.model_copy(update=update)})


@runtime_checkable
class PlatesPlant(Protocol):
    """A simulated plant of several named plates (the simulator's ``ArrayPlant``)."""

    @property
    def plate_names(self) -> tuple[str, ...]:
        """Every plate's name."""
        ...

    def camera_position_um(self, plate: str | None = None) -> tuple[float, float]:
        """The camera's reading of a plate, µm from where it started."""
        ...

    def plate_centre_um(self, plate: str | None = None) -> tuple[float, float]:
        """A plate's true centre in the array's frame, µm."""
        ...


@dataclass(frozen=True)
class WindowEvent:
    """Progress after a played chunk of windows (the service's ``trajectory`` event)."""

    windows: int
    windows_total: int
    predicted_um: dict[str, list[float]]
    measured_um: dict[str, list[float] | None]


@dataclass
class _Track:
    """One object's path as planned and as measured, chunk by chunk."""

    name: str
    targets: list[Point]
    start: Point
    predicted: list[list[float]] = field(default_factory=list)
    measured: list[list[float] | None] = field(default_factory=list)
    camera: list[list[float]] = field(default_factory=list)
    steps: int = 0
    #: The target its next step heads to.
    target: int = 0


class MultiExecutor:
    """Plays plans of several objects through one controller.

    Args:
        controller: The rig's controller (open).
        planner: The multi-object planner (its table and rig).
        max_rounds: Measure-and-correct rounds once every window has played.
        max_cooling_s: Longest 0 V wait for the coils to cool before one chunk.
    """

    def __init__(
        self, controller: RigController, planner: MultiPlanner, *, max_rounds: int = 6, max_cooling_s: float = 120.0
    ) -> None:
        self.controller = controller
        self.planner = planner
        self.max_rounds = max_rounds
        self.max_cooling_s = max_cooling_s

    def plates(self) -> PlatesPlant | None:
        """The simulated plates, when the controller drives a simulated plant of named plates."""
        plant = self.controller.plant
        return plant if isinstance(plant, PlatesPlant) else None

    def starts(self, traj: MultiTrajectory) -> dict[str, Point]:
        """Where each object is: on the simulator its plate's camera (the plate of that name), else as given.

        Raises:
            PlanningError: an object with no camera and no ``start_um`` (a real rig: the rig's simulated
                plate starts say nothing of where the objects are).
        """
        plates = self.plates()
        out: dict[str, Point] = {}
        for k, spec in enumerate(traj.objects):
            if plates is not None and spec.name in plates.plate_names:
                out[spec.name] = self._camera(plates, spec.name)
            elif spec.start_um is not None:
                out[spec.name] = (float(spec.start_um[0]), float(spec.start_um[1]))
            else:
                raise PlanningError(
                    f"objects[{k}].start_um: required (no camera sees {spec.name!r} on this backend)",
                    [Problem(loc=f"objects[{k}].start_um", message="required: no position of the object is known")],
                    code="trajectory.start",
                )
        return out

    def plan(self, traj: MultiTrajectory) -> MultiPlan:
        """Plan ``traj`` from where the objects are and the controller's tracked corners."""
        return self.planner.plan(traj, starts=self.starts(traj), corners=dict(self.controller.corners))

    def run(
        self,
        traj: MultiTrajectory,
        *,
        on_window: Callable[[WindowEvent], None] | None = None,
        should_stop: Callable[[], bool] | None = None,
    ) -> tuple[SequenceSummary, MultiTrajectoryResult]:
        """Play ``traj``; block until done, stopped or failed.

        Raises:
            PlanningError: no plan, or a closed loop without a camera for every object; nothing played.
            DaqctlError: as :meth:`RigController.run`.
        """
        closed = traj.replan_every_steps is not None
        plates = self.plates()
        if closed and (plates is None or any(o.name not in plates.plate_names for o in traj.objects)):
            raise PlanningError(
                "replan_every_steps: a closed loop of several objects needs a camera per object (the simulator's "
                "plates, named as the objects)",
                [Problem(loc="replan_every_steps", message="no camera for every object on this backend")],
                code="trajectory.no_position",
            )
        starts = self.starts(traj)
        plan = self.planner.plan(traj, starts=starts, corners=dict(self.controller.corners))
        first_plan = plan
        tracks = {
            o.name: _Track(o.name, [(float(t[0]), float(t[1])) for t in o.targets_um], starts[o.name])
            for o in traj.objects
        }
        for tr in tracks.values():
            tr.predicted.append(list(tr.start))
            tr.measured.append(self._truth(plates, tr.name))
        summaries: list[SequenceSummary] = []
        played = 0
        replans = 0
        rounds = 0
        cooling = 0.0
        outcome = "completed"
        chunk = traj.replan_every_steps or max(1, plan.window_count)
        while True:
            done_windows = 0
            while done_windows < plan.window_count:
                if should_stop is not None and should_stop():
                    outcome = "aborted"
                    break
                n = min(chunk, plan.window_count - done_windows)
                summary, waited = self._play(plan, done_windows, n, played == 0 and done_windows == 0)
                summaries.append(summary)
                cooling += waited
                if summary.outcome != "completed":
                    outcome = summary.outcome or "aborted"
                    break
                self._follow(plan, done_windows, n, tracks, plates)
                done_windows += n
                played += n
                if on_window is not None:
                    on_window(
                        WindowEvent(
                            windows=played,
                            windows_total=played + plan.window_count - done_windows,
                            predicted_um={k: t.predicted[-1] for k, t in tracks.items()},
                            measured_um={k: t.measured[-1] for k, t in tracks.items()},
                        )
                    )
                if closed and done_windows < plan.window_count:
                    again = self._replan(traj, tracks, plates, fine=False)
                    if again is not None:
                        plan, done_windows, replans = again, 0, replans + 1
            if outcome != "completed" or not closed:
                break
            # every window played: measure each object, correct those not yet within FINE_UM
            assert plates is not None
            if all(self._within(tr, plates) for tr in tracks.values()) or rounds >= self.max_rounds:
                break
            again = self._replan(traj, tracks, plates, fine=True)
            rounds += 1
            if again is None or again.window_count == 0:
                break
            plan, replans = again, replans + 1
        return self._result(traj, first_plan, tracks, plates, summaries, played, replans, cooling, outcome)

    # ---- the parts -----------------------------------------------------------------------

    def _play(self, plan: MultiPlan, first: int, n: int, home_ok: bool) -> tuple[SequenceSummary, float]:
        """Windows ``first … first + n`` of ``plan`` as one core sequence through the controller."""
        assert plan.sequence is not None
        items = list(plan.sequence["items"])
        head = [items[0]] if plan.home_corner is not None and home_ok else []
        body = items[1:] if plan.home_corner is not None else items
        doc = {**plan.sequence, "items": head + body[first : first + n]}
        return run_cooled(self.controller, parse_sequence(doc, "the planned sequence"), max_wait_s=self.max_cooling_s)

    def _follow(
        self, plan: MultiPlan, first: int, n: int, tracks: dict[str, _Track], plates: PlatesPlant | None
    ) -> None:
        """Record each object's predicted and measured position after the played windows."""
        for op in plan.objects:
            tr = tracks[op.name]
            mine = [k for k, s in enumerate(op.steps) if first <= s.window < first + n]
            if not mine:
                continue
            tr.steps += len(mine)
            tr.predicted.append(list(op.predicted_um[mine[-1] + 1]))
            tr.measured.append(self._truth(plates, op.name))
            nxt = mine[-1] + 1
            base = op.first_target
            tr.target = base + (op.steps[nxt].target if nxt < len(op.steps) else max(0, len(op.targets_um) - 1))

    def _replan(
        self, traj: MultiTrajectory, tracks: dict[str, _Track], plates: PlatesPlant | None, *, fine: bool
    ) -> MultiPlan | None:
        """Every object planned again from its camera reading (``None``: no plan from there; go on as planned)."""
        assert plates is not None
        starts: dict[str, Point] = {}
        for name, tr in tracks.items():
            p = self._camera(plates, name)
            starts[name] = p
            tr.camera.append(list(p))
        first = {name: tr.target for name, tr in tracks.items()}
        try:
            return self.planner.plan(
                traj,
                starts=starts,
                corners=dict(self.controller.corners),
                first_targets=first,
                measured=True,
                fine_um=FINE_UM if fine else None,
            )
        except PlanningError:
            return None

    def _within(self, tr: _Track, plates: PlatesPlant) -> bool:
        p = self._camera(plates, tr.name)
        t = tr.targets[-1]
        return abs(t[0] - p[0]) <= FINE_UM and abs(t[1] - p[1]) <= FINE_UM

    def _camera(self, plates: PlatesPlant, name: str) -> Point:
        """The camera's reading of plate ``name`` in the array's frame."""
        dx, dy = plates.camera_position_um(name)
        ox, oy = self._origin(name)
        return (ox + dx, oy + dy)

    def _origin(self, name: str) -> Point:
        physics = self.controller.rig.physics
        assert physics is not None
        for p in physics.all_plates:
            if p.name == name and p.start_center_mm is not None:
                return (p.start_center_mm[0] * 1000.0, p.start_center_mm[1] * 1000.0)
        raise PlanningError(f"plate {name!r} has no start on the rig", code="trajectory.start")

    def _truth(self, plates: PlatesPlant | None, name: str) -> list[float] | None:
        if plates is None or name not in plates.plate_names:
            return None
        return list(plates.plate_centre_um(name))

    def _result(
        self,
        traj: MultiTrajectory,
        plan: MultiPlan,
        tracks: dict[str, _Track],
        plates: PlatesPlant | None,
        summaries: list[SequenceSummary],
        played: int,
        replans: int,
        cooling: float,
        outcome: str,
    ) -> tuple[SequenceSummary, MultiTrajectoryResult]:
        objects = []
        for name, tr in tracks.items():
            final = self._truth(plates, name)
            last = tr.targets[-1]
            err = [last[0] - final[0], last[1] - final[1]] if final is not None else None
            objects.append(
                ObjectRunResult(
                    name=name,
                    targets_um=[list(t) for t in tr.targets],
                    start_um=list(tr.start),
                    predicted_um=tr.predicted,
                    measured_um=tr.measured,
                    camera_um=tr.camera,
                    final_position_um=final,
                    final_error_um=err,
                    steps=tr.steps,
                    reached=None
                    if err is None
                    else bool(abs(err[0]) <= traj.tolerance_um and abs(err[1]) <= traj.tolerance_um),
                )
            )
        result = MultiTrajectoryResult(
            objects=objects,
            windows=played,
            planned_windows=plan.window_count,
            one_at_a_time_windows=plan.one_at_a_time_windows,
            replans=replans,
            replan_every_steps=traj.replan_every_steps,
            tolerance_um=traj.tolerance_um,
            cooling_wait_s=cooling,
            algorithm=plan.algorithm,
        )
        base = summaries[-1] if summaries else None
        if base is None:
            summary = self.controller.validate(parse_sequence({"items": [{"type": "wait", "ms": 1}]}))
        else:
            summary = base
        duration = sum(s.duration_s for s in summaries)
        reached = all(o.reached is not False for o in objects)
        final_outcome = outcome if outcome != "completed" or reached else "off_target"
        summary = summary.model_copy(
            update={"outcome": final_outcome, "duration_s": duration, "multi_trajectory": result}
        )
        return summary, result

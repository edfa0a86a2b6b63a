"""The planner: a trajectory document → displacement steps with their currents → a core sequence document.

:class:`Planner` checks the trajectory against the rig and builds one context per plan; the
leg search (``_search``), the corrections (``_corrections``), the assembly of the plan
(``_assembly``) and the compile to a sequence (``_compile``) each have their module. The
method, [DAA2x2] §4.2, is described in docs/internals/planner.md.
"""

from __future__ import annotations

import time

from daqctl.errors import PlanningError, Problem
from daqctl.planner._assembly import assemble, inflated_models
from daqctl.planner._compile import compile_steps
from daqctl.planner._context import PlanContext, Point
from daqctl.planner._search import LegSearch
from daqctl.planner._sides import HOME_CORNER, Sides
from daqctl.planner.geometry import Inflated, Workspace, inflate, rig_object_um, workspace_for
from daqctl.planner.inverse import StepModel, build_model
from daqctl.planner.models import Plan, PlanGeometry
from daqctl.planner.table import StepTable
from daqctl.planner.trajectory import Trajectory
from daqctl.rig import PlannerConfig, Rig

__all__ = ["HOME_CORNER", "Planner", "Sides", "compile_steps"]


class Planner:
    """Plans trajectories on one rig from one step table.

    Args:
        table: The step table the planner trusts (simulated or measured).
        rig: The rig: actuator count, coil limits, the default object and reachable area.
        config: Reliability rules (default: the rig's ``[planner]`` table).
    """

    def __init__(self, table: StepTable, rig: Rig, *, config: PlannerConfig | None = None) -> None:
        self.table = table
        self.rig = rig
        self.config = config or rig.planner or PlannerConfig()
        self._models: dict[float, StepModel] = {}

    def model(self, holding_a: float) -> StepModel:
        """The step model at ``holding_a`` (built once per holding current)."""
        m = self._models.get(holding_a)
        if m is None:
            m = build_model(self.table, self.rig, holding_a, config=self.config)
            self._models[holding_a] = m
        return m

    def object_um(self, traj: Trajectory) -> tuple[float, float]:
        """The trajectory's object, else the rig's conveyed object.

        Raises:
            PlanningError: neither says.
        """
        if traj.object_um is not None:
            return (float(traj.object_um[0]), float(traj.object_um[1]))
        obj = rig_object_um(self.rig)
        if obj is None:
            raise PlanningError(
                f"object_um: required (rig {self.rig.name!r} names no conveyed object: set [planner] object_mm)",
                [Problem(loc="object_um", message="required: the rig names no conveyed object")],
                code="trajectory.object",
            )
        return obj

    def plan(
        self,
        traj: Trajectory,
        *,
        start_um: Point | None = None,
        corners: dict[str, str] | None = None,
        workspace: Workspace | None = None,
        first_target: int = 0,
        measured_start: bool = False,
    ) -> Plan:
        """Plan every leg of ``traj``.

        Args:
            traj: The trajectory document.
            start_um: Where the object is (overrides ``traj.start_um``: the measured position).
            corners: The MPMs' corners now (default: the rig's initial corners).
            workspace: The reachable area (default: :func:`workspace_for` the rig and object).
            first_target: Skip the targets before this one (a re-plan part-way).
            measured_start: The start is a measurement (closed loop): it may lie a little outside
                the reachable area or inside a margin the plan had kept; the search starts from it.

        Raises:
            PlanningError: a target is out of reach, inside an inflated obstacle or walled off;
                the problem names the target and what blocks it.
        """
        t0 = time.perf_counter()
        start = start_um if start_um is not None else traj.start_um
        if start is None:
            raise PlanningError(
                "start_um: required (no position of the object is known here)",
                [Problem(loc="start_um", message="required: no position of the object is known")],
                code="trajectory.start",
            )
        start = (float(start[0]), float(start[1]))
        obj = self.object_um(traj)
        ctx = self._context(traj, start, obj, workspace or workspace_for(self.rig, obj), measured_start)
        targets = [(float(t[0]), float(t[1])) for t in traj.targets_um]
        for k in range(first_target, len(targets)):
            self._check_point(targets[k], f"targets_um[{k}]", f"target {k}", ctx)
        now = corners if corners is not None else self.rig.initial_corners()
        # After a crash nobody knows the corners ("x?y?"): the plan brings every MPM home first (a
        # core "home" item: each MPM alone, the plate stays) and goes on from there.
        home = HOME_CORNER if any("?" in c for c in now.values()) else None
        sides = Sides.from_corners({a: HOME_CORNER for a in now} if home else now)
        route = LegSearch(ctx).route(start, targets, first_target, sides)
        return assemble(self.rig.name, self.table, traj, ctx, obj, route, home, t0)

    def geometry(self, traj: Trajectory) -> PlanGeometry:
        """What a plan of ``traj`` keeps to (the reachable area, the inflated obstacles), without planning.

        Raises:
            PlanningError: the rig names no conveyed object and ``traj`` gives none.
        """
        obj = self.object_um(traj)
        ws = workspace_for(self.rig, obj)
        return PlanGeometry(
            object_um=list(obj),
            safety_margin_um=traj.safety_margin_um,
            boundary_um=list(ws.boundary_um),
            inflated_obstacles=inflated_models(inflate(list(traj.obstacles), obj, traj.safety_margin_um)),
        )

    def _context(
        self, traj: Trajectory, start: Point, obj: tuple[float, float], ws: Workspace, measured_start: bool
    ) -> PlanContext:
        """The plan's context; the start checked unless it is measured, whose margins are narrowed instead."""
        model = self.model(traj.holding_a)
        inflated = inflate(list(traj.obstacles), obj, traj.safety_margin_um)
        ctx = PlanContext.build(model, ws, inflated, traj.objective)
        if not measured_start:
            self._check_point(start, "start_um", "the start", ctx)
            return ctx
        grid = [g for g in model.grid_um.values() if g is not None]
        narrowed = _narrowed(inflated, start, traj.safety_margin_um, 0.5 * min(grid) if grid else 1.0)
        return PlanContext.build(model, ws, narrowed, traj.objective)

    def _check_point(self, p: Point, loc: str, what: str, ctx: PlanContext) -> None:
        ws = ctx.workspace
        if not ws.contains(p):
            x0, y0, x1, y1 = ws.boundary_um
            raise PlanningError(
                f"{loc}: {what} ({p[0]:g}, {p[1]:g}) µm is outside the reachable area "
                f"[{x0:g}, {y0:g}, {x1:g}, {y1:g}] µm of a {ws.object_um[0]:g} × {ws.object_um[1]:g} µm object "
                f"on rig {self.rig.name!r}",
                [
                    Problem(
                        loc=loc,
                        message=f"{what} ({p[0]:g}, {p[1]:g}) µm is outside the reachable area "
                        f"[{x0:g}, {y0:g}, {x1:g}, {y1:g}] µm",
                    )
                ],
                code="trajectory.unreachable",
            )
        for ob in ctx.inflated:
            if ob.contains(p):
                raise PlanningError(
                    f"{loc}: {what} ({p[0]:g}, {p[1]:g}) µm is unreachable: it lies inside {ob.describe()} "
                    f"inflated by the object's footprint and the safety margin",
                    [
                        Problem(
                            loc=loc,
                            message=f"{what} ({p[0]:g}, {p[1]:g}) µm lies inside {ob.describe()} "
                            "(inflated by the object's footprint and the safety margin)",
                            value=f"obstacles[{ob.index}]",
                        )
                    ],
                    code="trajectory.unreachable",
                )


def _narrowed(inflated: list[Inflated], p: Point, margin_um: float, room_um: float) -> list[Inflated]:
    """The obstacles, an object measured inside a safety margin (the closed loop: it drifted there)
    planned out of it: that margin narrowed to leave ``room_um`` between the object and the shape
    (room for the predicted straightness error), never below the obstacle itself (margin 0)."""
    out = []
    for ob in inflated:
        d = ob.distance_um(p)
        if d > ob.radius_um:
            out.append(ob)
            continue
        bare = ob.radius_um - margin_um  # the obstacle ⊕ the footprint, no margin
        out.append(Inflated(ob.index, ob.obstacle, ob.box_um, max(bare, d - room_um)))
    return out

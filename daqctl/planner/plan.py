"""The planner: a trajectory document → displacement steps with their currents → a core sequence document.

[DAA2x2] §4.2, leg by leg through the targets in order:

1. A grid anchored at the object's (predicted) position, its node spacing the largest
   reliable axial step per axis (:mod:`daqctl.planner.inverse`), limited to the reachable
   area (:class:`~daqctl.planner.geometry.Workspace`), every move blocked that would bring the
   object's centre into an obstacle inflated by its footprint and the safety margin.
2. A* (:mod:`daqctl.planner.astar`) from there to the grid nodes around the target (the
   paper snaps to the nearest; here the two nodes per axis around it compete, each with the
   cost of its correction), cost = energy (Σ I²·t, repositionings included), ties by steps.
3. Correction steps from the predicted end of the grid path to the target, each of the
   least-energy current the inverse model finds for its length.

Predicted positions add what the table says each step does, straightness error included,
and every predicted move is checked again against the inflated obstacles. The physics is
never called: the table is all the planner knows.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from daqctl.errors import PlanningError, Problem
from daqctl.planner.astar import astar_grid
from daqctl.planner.geometry import Inflated, Workspace, inflate, rig_object_um, workspace_for
from daqctl.planner.inverse import StepChoice, StepModel, build_model
from daqctl.planner.models import (
    InflatedObstacle,
    Plan,
    PlanEnergy,
    PlanGeometry,
    PlanLeg,
    PlannedStep,
    PlanTable,
)
from daqctl.planner.table import StepTable
from daqctl.planner.trajectory import Trajectory
from daqctl.rig.config import Rig
from daqctl.rig.planner import PlannerConfig
from daqctl.sequences.document import parse_sequence

Point = tuple[float, float]
#: Where a plan brings the MPMs when their corners are unknown: where a + step starts on both axes.
HOME_CORNER = "x-y-"
_DIR_INDEX = {("x", "+"): 0, ("x", "-"): 1, ("y", "+"): 2, ("y", "-"): 3}
_DIR_OF = {v: k for k, v in _DIR_INDEX.items()}
#: Residuals below this are what no step corrects: half the smallest step of that direction.
_EPS = 1e-6


@dataclass
class Sides:
    """Where the MPMs rest along each axis: how many on the − side and on the + side of their stroke.

    A + step starts from the − side (and its return phase brings each MPM back there); a − step
    from the + side. Any MPM on the other side is first repositioned ([DAA2x2] Fig. 3, Fig. 7).
    """

    x: tuple[int, int]
    y: tuple[int, int]

    @classmethod
    def from_corners(cls, corners: dict[str, str]) -> Sides:
        """Counts from corners such as ``{"A1": "x-y-"}``."""
        xm = sum(1 for c in corners.values() if c[1] == "-")
        ym = sum(1 for c in corners.values() if c[3] == "-")
        n = len(corners)
        return cls((xm, n - xm), (ym, n - ym))

    def wrong_for(self, axis: str, direction: str) -> int:
        """MPMs to reposition before a step along ``axis`` in ``direction``."""
        minus, plus = self.x if axis == "x" else self.y
        return plus if direction == "+" else minus

    def after(self, axis: str, direction: str) -> Sides:
        """The sides after a step (every MPM of that axis back on the side the step starts from)."""
        n = sum(self.x)
        on = (n, 0) if direction == "+" else (0, n)
        return Sides(on, self.y) if axis == "x" else Sides(self.x, on)

    def wall(self, axis: str) -> str:
        """The side of the *other* axis the MPMs rest on during a step along ``axis`` (majority if mixed)."""
        minus, plus = self.y if axis == "x" else self.x
        return "-" if minus >= plus else "+"

    def state(self) -> int:
        """The search's side state ``side_x*2 + side_y`` (a mixed axis counts as its majority)."""
        sx = 0 if self.x[0] >= self.x[1] else 1
        sy = 0 if self.y[0] >= self.y[1] else 1
        return sx * 2 + sy

    @classmethod
    def of_state(cls, state: int, n: int) -> Sides:
        """Uniform sides of a search state."""
        sx, sy = state // 2, state % 2
        return cls((n, 0) if sx == 0 else (0, n), (n, 0) if sy == 0 else (0, n))


@dataclass
class _Step:
    choice: StepChoice
    kind: str
    target: int
    repositioned: int
    start: Point
    end: Point
    #: A grid step's node on the lattice (the predicted end differs by the straightness error).
    node: Point | None = None


@dataclass
class _Leg:
    steps: list[_Step] = field(default_factory=list)
    node: Point | None = None
    expanded: int = 0


def _add(p: Point, d: tuple[float, float]) -> Point:
    return (p[0] + d[0], p[1] + d[1])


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
        ws = workspace or workspace_for(self.rig, obj)
        model = self.model(traj.holding_a)
        inflated = inflate(list(traj.obstacles), obj, traj.safety_margin_um)
        if not measured_start:
            self._check_point(start, "start_um", "the start", ws, inflated)
        else:
            grid = [g for g in model.grid_um.values() if g is not None]
            inflated = _narrowed(inflated, start, traj.safety_margin_um, 0.5 * min(grid) if grid else 1.0)
        targets = [(float(t[0]), float(t[1])) for t in traj.targets_um]
        for k in range(first_target, len(targets)):
            self._check_point(targets[k], f"targets_um[{k}]", f"target {k}", ws, inflated)
        now = corners if corners is not None else self.rig.initial_corners()
        # After a crash nobody knows the corners ("x?y?"): the plan brings every MPM home first (a
        # core "home" item: each MPM alone, the plate stays) and goes on from there.
        home = HOME_CORNER if any("?" in c for c in now.values()) else None
        sides = Sides.from_corners({a: HOME_CORNER for a in now} if home else now)
        pos = start
        steps: list[_Step] = []
        legs: list[PlanLeg] = []
        expanded = 0
        for k in range(first_target, len(targets)):
            leg = self._leg(k, pos, targets[k], sides, model, ws, inflated, traj.objective)
            expanded += leg.expanded
            end = leg.steps[-1].end if leg.steps else pos
            legs.append(
                PlanLeg(
                    target=k,
                    target_um=list(targets[k]),
                    first_step=len(steps),
                    step_count=len(leg.steps),
                    node_um=list(leg.node) if leg.node is not None else None,
                    predicted_end_um=list(end),
                    residual_um=[targets[k][0] - end[0], targets[k][1] - end[1]],
                )
            )
            for s in leg.steps:
                sides = sides.after(s.choice.axis, s.choice.direction)
            steps.extend(leg.steps)
            pos = end
        return self._assemble(traj, start, targets, obj, ws, inflated, model, steps, legs, expanded, t0, home)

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
            inflated_obstacles=_inflated_models(inflate(list(traj.obstacles), obj, traj.safety_margin_um)),
        )

    # ---- checks ---------------------------------------------------------------------------

    def _check_point(self, p: Point, loc: str, what: str, ws: Workspace, inflated: list[Inflated]) -> None:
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
        for ob in inflated:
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

    def _segment_hits(self, p: Point, q: Point, inflated: list[Inflated], ws: Workspace) -> str | None:
        for ob in inflated:
            if ob.segment_enters(p, q):
                return ob.describe()
        if not ws.contains(q, tol_um=1.0):
            return "the edge of the reachable area"
        return None

    # ---- one leg ----------------------------------------------------------------------------

    def _leg(
        self,
        k: int,
        pos: Point,
        target: Point,
        sides: Sides,
        model: StepModel,
        ws: Workspace,
        inflated: list[Inflated],
        objective: str,
    ) -> _Leg:
        """Grid path then corrections; if the table's straightness error makes a predicted
        move graze an obstacle, plan again with the obstacles grown by that much (twice at most)."""
        extra = 0.0
        for _attempt in range(3):
            grown = [Inflated(o.index, o.obstacle, o.box_um, o.radius_um + extra) for o in inflated]
            leg = self._search(k, pos, target, sides, model, ws, grown, objective)
            hit: str | None = None
            for s in leg.steps:
                hit = hit or self._segment_hits(s.start, s.end, inflated, ws)
            if hit is None:
                return leg
            # how far the predicted path strays from its lattice nodes: grow the obstacles by that
            drift = max(
                (math.hypot(s.end[0] - s.node[0], s.end[1] - s.node[1]) for s in leg.steps if s.node is not None),
                default=0.0,
            )
            extra = max(2 * extra, drift + 1.0)
        raise PlanningError(
            f"targets_um[{k}]: the predicted path to target {k} ({target[0]:g}, {target[1]:g}) µm drifts into {hit} "
            "(the step table's straightness error); move the target or lower the safety margin",
            [Problem(loc=f"targets_um[{k}]", message=f"the predicted path drifts into {hit}")],
            code="trajectory.unreachable",
        )

    def _lattice(self, pos: Point, ws: Workspace, model: StepModel) -> tuple[np.ndarray, np.ndarray, int, int]:
        """Node coordinates per axis (the start at index (si, sj)), within the reachable area."""
        x0, y0, x1, y1 = ws.boundary_um
        out = []
        for p, lo, hi, d in ((pos[0], x0, x1, model.grid_um["x"]), (pos[1], y0, y1, model.grid_um["y"])):
            if d is None:
                out.append((np.array([p]), 0))
                continue
            a = min(0, math.ceil((lo - p) / d - 1e-9))
            b = max(0, math.floor((hi - p) / d + 1e-9))
            out.append((p + np.arange(a, b + 1, dtype=np.float64) * d, -a))
        (xs, si), (ys, sj) = out
        return xs, ys, si, sj

    def _blocking(
        self,
        xs: np.ndarray,
        ys: np.ndarray,
        si: int,
        sj: int,
        ws: Workspace,
        inflated: list[Inflated],
        *,
        boundary: bool = True,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Blocked moves: into a node outside the reachable area, or touching an inflated obstacle on the way."""
        nx, ny = xs.size, ys.size
        x0, y0, x1, y1 = ws.boundary_um
        tol = 1e-6
        ok_x = (xs >= x0 - tol) & (xs <= x1 + tol)
        ok_y = (ys >= y0 - tol) & (ys <= y1 + tol)
        ok = ok_y[:, None] & ok_x[None, :]
        if not boundary:
            ok[:, :] = True
        ok[sj, si] = True  # a measured start just outside the area may still move back in
        block_h = ~(ok[:, :-1] & ok[:, 1:]) if nx > 1 else np.zeros((ny, 0), dtype=bool)
        block_v = ~(ok[:-1, :] & ok[1:, :]) if ny > 1 else np.zeros((0, nx), dtype=bool)
        for ob in inflated:
            ox0, oy0, ox1, oy1 = ob.outer_um
            # rows crossing the shape: a horizontal move i→i+1 is blocked if [x_i, x_i+1] meets its interval
            rows = np.nonzero((ys >= oy0) & (ys <= oy1))[0]
            if rows.size and nx > 1:
                lo, hi = ob.row_interval(ys[rows])
                hit = (xs[None, :-1] <= hi[:, None]) & (xs[None, 1:] >= lo[:, None])
                block_h[rows, :] |= hit
            cols = np.nonzero((xs >= ox0) & (xs <= ox1))[0]
            if cols.size and ny > 1:
                lo, hi = ob.column_interval(xs[cols])
                hit = (ys[:-1, None] <= hi[None, :]) & (ys[1:, None] >= lo[None, :])
                block_v[:, cols] |= hit
        return block_h.astype(np.uint8), block_v.astype(np.uint8)

    def _costs(self, model: StepModel, objective: str) -> tuple[np.ndarray, np.ndarray]:
        """Integer move costs (+x, -x, +y, -y) and the extra cost of each when it needs a repositioning."""
        # A move is costed alike on both walls (their grid currents differ by well under 1 %: the
        # mean), which lets the search drop dominated states; the plan's energy is then summed exactly.
        n = model.actuators
        cost = np.zeros((4, 2), dtype=np.int64)
        rep = np.zeros(4, dtype=np.int64)
        for (axis, direction), d in _DIR_INDEX.items():
            energies = [
                model.step_energy_a2s(ch.driving_a)
                for wall in ("-", "+")
                if (ch := model.grid_steps.get((axis, direction, wall))) is not None
            ]
            cost[d, :] = self._move_cost(sum(energies) / len(energies) if energies else 0.0, objective)
            rep[d] = self._rep_cost(n * model.reposition_a2s, objective)
        return cost, rep

    @staticmethod
    def _move_cost(energy_a2s: float, objective: str) -> int:
        # energy: 10 µA²·s units, ties by step count; steps: one step, ties by mA²·s.
        if objective == "steps":
            return (1 << 32) + round(energy_a2s * 1e3)
        return (round(energy_a2s * 1e5) << 22) + 1

    @staticmethod
    def _rep_cost(energy_a2s: float, objective: str) -> int:
        if objective == "steps":
            return round(energy_a2s * 1e3)
        return round(energy_a2s * 1e5) << 22

    def _search(
        self,
        k: int,
        pos: Point,
        target: Point,
        sides: Sides,
        model: StepModel,
        ws: Workspace,
        inflated: list[Inflated],
        objective: str,
    ) -> _Leg:
        xs, ys, si, sj = self._lattice(pos, ws, model)
        block_h, block_v = self._blocking(xs, ys, si, sj, ws, inflated)
        cost, rep = self._costs(model, objective)
        n = model.actuators
        # goal nodes: the two nodes per axis around the target, each costed with its corrections
        goals: list[tuple[int, int]] = []
        terminal: list[list[int]] = []
        corrections: dict[tuple[int, int, int], list[_Step]] = {}
        for i in _around(xs, target[0]):
            for j in _around(ys, target[1]):
                node = (float(xs[i]), float(ys[j]))
                row = []
                for state in range(4):
                    st_sides = sides if (i, j, state) == (si, sj, sides.state()) else Sides.of_state(state, n)
                    corr = self._corrections(k, node, target, st_sides, model, inflated, ws)
                    if corr is None:
                        row.append(-1)
                        continue
                    corrections[(i, j, state)] = corr
                    row.append(sum(self._step_cost(s, model, objective) for s in corr))
                if any(c >= 0 for c in row):
                    goals.append((i, j))
                    terminal.append(row)
        if not goals:
            raise self._unreachable(k, target, pos, inflated, None, xs, ys, ws, "no grid node near it can reach it")
        visited = np.zeros((ys.size, xs.size), dtype=np.uint8)
        moves, goal, expanded = astar_grid(
            xs.size,
            ys.size,
            block_h,
            block_v,
            si,
            sj,
            sides.state(),
            cost,
            rep,
            np.array(goals, dtype=np.int64),
            np.array(terminal, dtype=np.int64),
            visited,
        )
        if goal < 0:
            raise self._unreachable(k, target, pos, inflated, visited, xs, ys, ws, None, goals)
        leg = _Leg(expanded=int(expanded))
        p = pos
        cur = sides
        i, j = si, sj
        for mv in moves:
            axis, direction = _DIR_OF[int(mv)]
            ch = model.grid_steps[(axis, direction, cur.wall(axis))]
            q = _add(p, ch.expected_um)
            i += 1 if int(mv) == 0 else -1 if int(mv) == 1 else 0
            j += 1 if int(mv) == 2 else -1 if int(mv) == 3 else 0
            node = (float(xs[i]), float(ys[j]))
            leg.steps.append(_Step(ch, "grid", k, cur.wrong_for(axis, direction), p, q, node))
            cur = cur.after(axis, direction)
            p = q
        leg.node = (float(xs[i]), float(ys[j]))
        # corrections from the predicted end (the grid path's straightness error included)
        corr = self._corrections(k, p, target, cur, model, inflated, ws)
        if corr is None:
            corr = corrections.get((i, j, cur.state()))
            if corr is not None:  # the node's corrections, shifted to where the object is predicted to be
                corr = self._replay(corr, p, cur)
        if corr is None:
            raise self._unreachable(k, target, pos, inflated, None, xs, ys, ws, "its correction steps are blocked")
        leg.steps.extend(corr)
        return leg

    def _step_cost(self, s: _Step, model: StepModel, objective: str) -> int:
        e = model.step_energy_a2s(s.choice.driving_a)
        return self._move_cost(e, objective) + self._rep_cost(s.repositioned * model.reposition_a2s, objective)

    @staticmethod
    def _replay(steps: list[_Step], start: Point, sides: Sides) -> list[_Step]:
        out = []
        p = start
        cur = sides
        for s in steps:
            q = _add(p, s.choice.expected_um)
            out.append(_Step(s.choice, s.kind, s.target, cur.wrong_for(s.choice.axis, s.choice.direction), p, q))
            cur = cur.after(s.choice.axis, s.choice.direction)
            p = q
        return out

    # ---- corrections ------------------------------------------------------------------------

    def _corrections(
        self, k: int, p: Point, target: Point, sides: Sides, model: StepModel, inflated: list[Inflated], ws: Workspace
    ) -> list[_Step] | None:
        """The cheaper collision-free of x-then-y and y-then-x corrections from ``p`` to ``target``."""
        best: list[_Step] | None = None
        best_e = math.inf
        for order in (("x", "y"), ("y", "x")):
            steps: list[_Step] = []
            q = p
            cur = sides
            ok = True
            for axis in order:
                a = 0 if axis == "x" else 1
                choices = self._axis_correction(axis, target[a] - q[a], model, cur.wall(axis))
                if choices is None:
                    ok = False
                    break
                for ch in choices:
                    r = _add(q, ch.expected_um)
                    if self._segment_hits(q, r, inflated, ws) is not None:
                        ok = False
                        break
                    steps.append(_Step(ch, "correction", k, cur.wrong_for(axis, ch.direction), q, r))
                    cur = cur.after(axis, ch.direction)
                    q = r
                if not ok:
                    break
            if not ok:
                continue
            e = sum(model.step_energy_a2s(s.choice.driving_a) + s.repositioned * model.reposition_a2s for s in steps)
            if e < best_e - 1e-12:
                best, best_e = steps, e
        return best

    def _axis_correction(self, axis: str, r: float, model: StepModel, wall: str) -> list[StepChoice] | None:
        """Steps along ``axis`` that move the object by ``r`` µm, the MPMs on ``wall`` of the other
        axis (``None``: the table cannot)."""
        if model.grid_um[axis] is None:
            return [] if abs(r) < 1.0 else None
        direction = "+" if r > 0 else "-"
        other = "-" if direction == "+" else "+"
        smin, smax = model.correction_range_um(axis, direction, wall)
        if abs(r) < smin / 2:
            return []
        out: list[StepChoice] = []
        rem = abs(r)
        grid = model.grid_steps[(axis, direction, wall)]
        while rem > smax + _EPS:  # longer than one step (the straightness error of a long path adds up)
            out.append(grid)
            rem -= grid.step_um
        if rem < smin / 2:
            return out
        ch = model.choice(axis, direction, rem, wall) if rem >= smin - _EPS else None
        if ch is not None:
            return [*out, ch]
        # shorter than the smallest step: overshoot, then come back by the smallest step the other way
        omin, _ = model.correction_range_um(axis, other, wall)
        back = model.choice(axis, other, omin, wall)
        fwd = model.choice(axis, direction, rem + omin, wall)
        if back is None or fwd is None:
            return None
        return [*out, fwd, back]

    # ---- diagnosis --------------------------------------------------------------------------

    def _unreachable(
        self,
        k: int,
        target: Point,
        pos: Point,
        inflated: list[Inflated],
        visited: np.ndarray | None,
        xs: np.ndarray,
        ys: np.ndarray,
        ws: Workspace,
        why: str | None,
        goals: list[tuple[int, int]] | None = None,
    ) -> PlanningError:
        """Name the target and what walls it off: each obstacle that borders both the region the search
        exhausted and the region around the target, and the reachable area's edge if both reach it."""
        blockers: list[str] = []
        if visited is not None and goals:
            seen = visited.astype(bool)
            near = self._region_of(xs, ys, ws, inflated, goals)
            for ob in inflated:
                bh, bv = self._blocking(xs, ys, 0, 0, ws, [ob], boundary=False)
                h, v = bh.astype(bool), bv.astype(bool)
                touched = np.zeros_like(seen)  # nodes with a move blocked by this obstacle
                touched[:, :-1] |= h
                touched[:, 1:] |= h
                touched[:-1, :] |= v
                touched[1:, :] |= v
                if np.any(touched & seen) and np.any(touched & near):
                    blockers.append(ob.describe())

            def on_edge(m: np.ndarray) -> bool:
                return bool(m[0, :].any() or m[-1, :].any() or m[:, 0].any() or m[:, -1].any())

            if on_edge(seen) and on_edge(near):
                blockers.append("the edge of the reachable area")
        what = why or ("walled off by " + " and ".join(blockers) if blockers else "walled off")
        msg = (
            f"target {k} ({target[0]:g}, {target[1]:g}) µm is unreachable from ({pos[0]:.1f}, {pos[1]:.1f}) µm: {what}"
        )
        return PlanningError(
            f"targets_um[{k}]: {msg}",
            [Problem(loc=f"targets_um[{k}]", message=msg)],
            code="trajectory.unreachable",
        )

    def _region_of(
        self, xs: np.ndarray, ys: np.ndarray, ws: Workspace, inflated: list[Inflated], seeds: list[tuple[int, int]]
    ) -> np.ndarray:
        """Nodes connected to ``seeds`` by free moves (the target's side of whatever walls it off)."""
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        nx, ny = xs.size, ys.size
        bh, bv = self._blocking(xs, ys, seeds[0][0], seeds[0][1], ws, inflated)
        idx = np.arange(nx * ny).reshape(ny, nx)
        a = [idx[:, :-1][bh == 0], idx[:-1, :][bv == 0]]
        b = [idx[:, 1:][bh == 0], idx[1:, :][bv == 0]]
        rows, cols = np.concatenate(a), np.concatenate(b)
        graph = coo_matrix((np.ones(rows.size), (rows, cols)), shape=(nx * ny, nx * ny))
        _, labels = connected_components(graph, directed=False)
        mine = {int(labels[j * nx + i]) for i, j in seeds}
        return np.isin(labels, list(mine)).reshape(ny, nx)

    # ---- the result -------------------------------------------------------------------------

    def _assemble(
        self,
        traj: Trajectory,
        start: Point,
        targets: list[Point],
        obj: tuple[float, float],
        ws: Workspace,
        inflated: list[Inflated],
        model: StepModel,
        steps: list[_Step],
        legs: list[PlanLeg],
        expanded: int,
        t0: float,
        home: str | None,
    ) -> Plan:
        t = model.pulse_ms / 1000.0
        n = model.actuators
        planned: list[PlannedStep] = []
        drive = hold = ret = repo = 0.0
        duration = 0.0
        if home is not None:  # two return-current pulses per MPM, one per axis
            repo += 2 * n * model.reposition_a2s
            duration += 2 * n * (model.pulse_ms + model.settle_ms) / 1000.0
        for s in steps:
            ch = s.choice
            e = model.step_energy_a2s(ch.driving_a) + s.repositioned * model.reposition_a2s
            drive += t * n * ch.driving_a**2
            hold += t * n * model.holding_a**2
            ret += t * n * model.return_a**2
            repo += s.repositioned * model.reposition_a2s
            duration += model.step_duration_s(s.repositioned)
            planned.append(
                PlannedStep(
                    axis=ch.axis,  # type: ignore[arg-type]  # "x" | "y" from DIRS
                    direction=ch.direction,  # type: ignore[arg-type]  # "+" | "-" from DIRS
                    driving_a=round(ch.driving_a, 4),
                    holding_a=model.holding_a,
                    return_a=model.return_a,
                    expected_um=[ch.expected_um[0], ch.expected_um[1]],
                    kind=s.kind,  # type: ignore[arg-type]  # "grid" | "correction"
                    target=s.target,
                    repositioned=s.repositioned,
                    energy_a2s=e,
                )
            )
        predicted = [list(start)] + [list(s.end) for s in steps]
        end = steps[-1].end if steps else start
        last = targets[-1]
        # keyed "x+ on y-": a +x step with the MPMs resting on the y- side of their stroke
        grid_currents = {_curve_key(a, d, w): round(ch.driving_a, 4) for (a, d, w), ch in model.grid_steps.items()}
        ranges = {
            _curve_key(a, d, w): [c.min_step_um, c.max_step_um] for (a, d, w), c in model.curves.items() if c.usable
        }
        return Plan(
            rig=self.rig.name,
            name=traj.name,
            start_um=list(start),
            targets_um=[list(p) for p in targets],
            object_um=list(obj),
            safety_margin_um=traj.safety_margin_um,
            holding_a=traj.holding_a,
            objective=traj.objective,
            grid_um=[model.grid_um["x"], model.grid_um["y"]],
            boundary_um=list(ws.boundary_um),
            obstacles=list(traj.obstacles),
            inflated_obstacles=_inflated_models(inflated),
            steps=planned,
            predicted_um=predicted,
            legs=legs,
            energy=PlanEnergy(
                total_a2s=drive + hold + ret + repo,
                driving_a2s=drive,
                holding_a2s=hold,
                return_a2s=ret,
                reposition_a2s=repo,
            ),
            step_count=len(steps),
            duration_s=duration,
            predicted_final_error_um=[last[0] - end[0], last[1] - end[1]],
            table=PlanTable(
                source=self.table.source(),
                sha256=self.table.digest,
                return_a=self.table.return_a,
                pulse_ms=self.table.pulse_ms,
                grid_currents_a=grid_currents,
                correction_range_um=ranges,
            ),
            search={"expanded_states": float(expanded), "time_ms": (time.perf_counter() - t0) * 1000.0},
            home_corner=home,
            sequence=compile_steps(planned, self.table, name=traj.name, home=home),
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


def _curve_key(axis: str, direction: str, wall: str) -> str:
    return f"{axis}{direction} on {'y' if axis == 'x' else 'x'}{wall}"


def _around(nodes: np.ndarray, v: float) -> list[int]:
    """Indices of the nodes on both sides of ``v`` (one if it falls on a node or past the ends)."""
    if nodes.size == 1:
        return [0]
    d = float(nodes[1] - nodes[0])
    u = (v - float(nodes[0])) / d
    out = {min(max(math.floor(u), 0), nodes.size - 1), min(max(math.ceil(u), 0), nodes.size - 1)}
    return sorted(out)


def compile_steps(
    steps: list[PlannedStep], table: StepTable, *, name: str | None = None, home: str | None = None
) -> dict[str, object] | None:
    """The core sequence document of ``steps``: one ``step`` item per run of equal steps, after a
    ``home`` item to ``home`` when given (the corners were unknown).

    Returns ``None`` when there is nothing to play. The document is validated as any sequence; the
    compiler and the interlocks then check it against the rig like any other.
    """
    if not steps and home is None:
        return None
    items: list[dict[str, object]] = []
    if home is not None:
        items.append({"type": "home", "corner": home, "return_a": table.return_a})
    for s in steps:
        item: dict[str, object] = {
            "type": "step",
            "axis": s.axis,
            "direction": s.direction,
            "driving_a": s.driving_a,
            "holding_a": s.holding_a,
            "return_a": s.return_a,
            "repeat": 1,
        }
        last = items[-1] if items else None
        if (
            last is not None
            and last["type"] == "step"
            and all(last[f] == item[f] for f in ("axis", "direction", "driving_a", "holding_a"))
        ):
            repeat = last["repeat"]
            assert isinstance(repeat, int)
            last["repeat"] = repeat + 1
        else:
            items.append(item)
    doc: dict[str, object] = {
        "name": (name or "trajectory")[:200],
        "pulse_ms": table.pulse_ms,
        "settle_ms": table.settle_ms,
        "items": items,
    }
    parse_sequence(doc, "the planned sequence")  # what we hand on is a valid sequence document
    return doc


def _inflated_models(inflated: list[Inflated]) -> list[InflatedObstacle]:
    return [
        InflatedObstacle(
            obstacle=o.index,
            name=o.obstacle.name,
            outer_um=list(o.outer_um),
            corner_radius_um=o.radius_um,
            polygon_um=o.polygon_um(),
        )
        for o in inflated
    ]

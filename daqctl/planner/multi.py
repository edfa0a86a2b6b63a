"""Several objects planned together: prioritised planning with space-time reservations, windows as time.

Each object moves by the EDAs under its footprint (:mod:`daqctl.planner.support`), never where
fewer than three carry it; objects whose EDA sets are disjoint step in the same pulse window;
footprints keep the safety margin from each other and from every obstacle, checked over every
move (swept). The algorithm and why: docs/trajectories.md ("Several objects").
"""

from __future__ import annotations

import itertools
import math
import time

from daqctl.errors import PlanningError, Problem
from daqctl.planner._assembly import table_summary
from daqctl.planner._corrections import axis_correction
from daqctl.planner._mapf import (
    MACRO_STEPS,
    MOVES,
    UNBOUNDED,
    Goal,
    Lattice,
    Occupancy,
    SearchCache,
    Timeline,
    box_gap_um,
    box_of,
    build_lattice,
    conflicts,
    hull,
    search,
)
from daqctl.planner._multi_forward import ForwardPass, compiled
from daqctl.planner._multi_records import FineStep, Found, PlanObject
from daqctl.planner.geometry import Workspace, inflate, rig_object_um, workspace_for
from daqctl.planner.inverse import StepChoice, StepModel
from daqctl.planner.multi_models import MultiPlan
from daqctl.planner.plan import Planner
from daqctl.planner.support import ArrayTops
from daqctl.planner.table import StepTable
from daqctl.planner.trajectory import MultiTrajectory, ObjectSpec
from daqctl.rig import PlannerConfig, Rig

Point = tuple[float, float]

#: Room each footprint's box is grown by in the search (µm): the table's straightness error adds up
#: along a path (≤ 0.25 µm a step on daa-2x2's table), and the plan is checked again exactly after.
GROW_UM = 50.0
#: What a lattice move near a later object's start costs the object planned before it, windows (on top of
#: the move's own): four moves' worth, so a way round up to four times as long as the way past is taken.
START_PENALTY = 4 * MACRO_STEPS


class MultiPlanner:
    """Plans several objects on one rig from one step table.

    Args:
        table: The step table (as :class:`~daqctl.planner.plan.Planner`'s).
        rig: The rig: its EDAs (where each object's MPMs are), limits, plates.
        config: Reliability rules (default: the rig's ``[planner]``).
    """

    def __init__(self, table: StepTable, rig: Rig, *, config: PlannerConfig | None = None) -> None:
        self.table = table
        self.rig = rig
        self.single = Planner(table, rig, config=config)
        self.tops = ArrayTops.of(rig)
        self._fine_um: float | None = None
        self._lattices: dict[tuple[int, Point], Lattice] = {}
        self._cache = SearchCache()

    # ---- the objects -------------------------------------------------------------------

    def object_um(self, spec: ObjectSpec, k: int) -> tuple[float, float]:
        """The object's footprint: given, else the simulated plate of that name, else the rig's object."""
        if spec.object_um is not None:
            return (float(spec.object_um[0]), float(spec.object_um[1]))
        if self.rig.physics is not None:
            for p in self.rig.physics.all_plates:
                if p.name == spec.name:
                    return (p.size_mm[0] * 1000.0, p.size_mm[1] * 1000.0)
        obj = rig_object_um(self.rig)
        if obj is None:
            raise PlanningError(
                f"objects[{k}].object_um: required (no plate named {spec.name!r} and no conveyed object on the rig)",
                [Problem(loc=f"objects[{k}].object_um", message="required: the rig names no such object")],
                code="trajectory.object",
            )
        return obj

    def start_of(self, spec: ObjectSpec, k: int) -> Point:
        """The object's start: given, else where the simulated plate of that name starts."""
        if spec.start_um is not None:
            return (float(spec.start_um[0]), float(spec.start_um[1]))
        if self.rig.physics is not None:
            for p in self.rig.physics.all_plates:
                if p.name == spec.name and p.start_center_mm is not None:
                    return (p.start_center_mm[0] * 1000.0, p.start_center_mm[1] * 1000.0)
        raise PlanningError(
            f"objects[{k}].start_um: required (no position of {spec.name!r} is known here)",
            [Problem(loc=f"objects[{k}].start_um", message="required: no position of the object is known")],
            code="trajectory.start",
        )

    def model(self, holding_a: float) -> tuple[StepModel, tuple[float, float]]:
        """The step model and its grid step per axis (both axes needed: objects pass each other)."""
        model = self.single.model(holding_a)
        gx, gy = model.grid_um["x"], model.grid_um["y"]
        if gx is None or gy is None:
            raise PlanningError(
                "the step table has no reliable step on one axis: several objects need both to pass each other",
                [Problem(loc="holding_a", message="no reliable grid step on x or y", value=holding_a)],
                code="trajectory.no_steps",
            )
        return model, (gx, gy)

    # ---- planning ------------------------------------------------------------------------

    def plan(
        self,
        traj: MultiTrajectory,
        *,
        starts: dict[str, Point] | None = None,
        corners: dict[str, str] | None = None,
        first_targets: dict[str, int] | None = None,
        measured: bool = False,
        strategy: str = "auto",
        fine_um: float | None = None,
    ) -> MultiPlan:
        """Plan every object of ``traj`` together.

        Args:
            traj: The document.
            starts: Where each object is (by name; overrides ``start_um``: measured positions).
            corners: The MPMs' corners now (default: the rig's).
            first_targets: Per object, skip its targets before this one (a re-plan part-way).
            measured: The starts are measurements (closed loop): they are not refused for lying
                where the object would not be sent; the search leaves from them.
            strategy: ``auto`` (the fallback order in the docs), ``prioritised`` (given order, no
                start holds), ``one_at_a_time``.
            fine_um: Correct residuals down to this (µm, each axis; the closed loop), a residual
                shorter than half the smallest step by overshooting and coming back; default: half the
                smallest step, as one object's plan.

        Raises:
            PlanningError: an object's start or target is out of reach or too close to another's,
                or no attempt found a plan (the message names the object that failed).
        """
        t0 = time.perf_counter()
        self._fine_um = fine_um
        self._lattices = {}
        self._cache = SearchCache()
        model, grid = self.model(traj.holding_a)
        objs = self._objects(traj, starts or {}, first_targets or {}, measured)
        attempts = _attempts(objs, strategy, grid, traj.safety_margin_um)
        failures: list[str] = []
        expanded = 0
        for algorithm, order, held, serial, soft in attempts:
            found, why, n = self._attempt(
                objs, order, held, serial, soft, grid, model, traj.safety_margin_um, algorithm
            )
            expanded += n
            if found is not None:
                found.expanded = expanded
                return self._assemble(traj, objs, found, model, grid, corners, t0, len(failures) + 1)
            failures.append(f"{algorithm}: {why}")
        raise PlanningError(
            "no plan of the objects together was found (" + "; ".join(failures) + ")",
            [Problem(loc="objects", message=f) for f in failures],
            code="trajectory.unreachable",
        )

    def _assemble(
        self,
        traj: MultiTrajectory,
        objs: list[PlanObject],
        found: Found,
        model: StepModel,
        grid: tuple[float, float],
        corners: dict[str, str] | None,
        t0: float,
        attempts: int,
    ) -> MultiPlan:
        """The found plan played forward (:class:`ForwardPass`), checked, compiled, as the plan's model."""
        fw = ForwardPass(self.rig, self.tops, model, objs, found, self.table.return_a).run(
            corners if corners is not None else self.rig.initial_corners()
        )
        smallest = fw.smallest_gap_um
        if len(objs) > 1 and smallest < traj.safety_margin_um - 1e-6:
            raise PlanningError(
                f"the predicted paths come {smallest:.0f} µm close, under the {traj.safety_margin_um:g} µm margin "
                "(the table's straightness error over a long path): lower the margin or move the targets",
                [Problem(loc="safety_margin_um", message=f"predicted gap {smallest:.0f} µm")],
                code="trajectory.unreachable",
            )
        return MultiPlan(
            rig=self.rig.name,
            name=traj.name,
            safety_margin_um=traj.safety_margin_um,
            holding_a=traj.holding_a,
            grid_um=list(grid),
            macro_steps=MACRO_STEPS,
            algorithm=found.algorithm,
            order=[objs[k].spec.name for k in found.order],
            obstacles=list(traj.obstacles),
            objects=[fw.tallies[o.index].model(fw.ends[o.index]) for o in objs],
            windows=fw.windows,
            window_count=len(fw.windows),
            duration_s=sum(w.duration_s for w in fw.windows),
            one_at_a_time_windows=sum(len(w.moves) for w in fw.windows),
            one_at_a_time_s=fw.one_at_a_time_s,
            smallest_gap_um=smallest if len(objs) > 1 and math.isfinite(smallest) else None,
            table=table_summary(self.table, model),
            search={
                "expanded_states": float(found.expanded),
                "attempts": float(attempts),
                "time_ms": (time.perf_counter() - t0) * 1000.0,
            },
            home_corner=fw.home,
            sequence=compiled(traj.name, model, fw.items),
        )

    def independent(self, traj: MultiTrajectory) -> tuple[bool, int]:
        """The plain baseline: each object planned alone, ignoring the others (no reservations).

        Returns whether the paths happen to be free of conflicts, and their makespan in windows.
        """
        model, grid = self.model(traj.holding_a)
        self._lattices = {}
        self._cache = SearchCache()
        objs = self._objects(traj, {}, {}, False)
        lines: list[Timeline] = []
        for o in objs:
            tl, _steps, _n, _why = self._plan_object(o, [], [], 0, grid, model, traj.safety_margin_um)
            if tl is None:
                return False, 0
            lines.append(tl)
        ok = all(
            conflicts(s, [b], traj.safety_margin_um) is None
            for i, a in enumerate(lines)
            for b in lines[i + 1 :]
            for s in [*a.segments, *([a.parked] if a.parked else [])]
        )
        return ok, max(tl.end for tl in lines)

    def _objects(
        self, traj: MultiTrajectory, starts: dict[str, Point], first: dict[str, int], measured: bool
    ) -> list[PlanObject]:
        out: list[PlanObject] = []
        for k, spec in enumerate(traj.objects):
            obj = self.object_um(spec, k)
            start = starts.get(spec.name) or self.start_of(spec, k)
            ws = self._area(obj)
            inflated = inflate(list(traj.obstacles), obj, traj.safety_margin_um)
            skip = first.get(spec.name, 0)
            targets = [(float(t[0]), float(t[1])) for t in spec.targets_um][skip:]
            o = PlanObject(k, spec, obj, start, targets, ws.boundary_um, inflated, skip)
            if not measured:
                _check_point(self.tops, o, start, f"objects[{k}].start_um", "the start")
            for i, t in enumerate(targets):
                _check_point(self.tops, o, t, f"objects[{k}].targets_um[{i + skip}]", f"target {i + skip}")
            out.append(o)
        if not measured:
            for a in out:
                for b in out[a.index + 1 :]:
                    _check_apart(self.tops, a, b, a.start, b.start, "start_um", traj.safety_margin_um)
        for a in out:  # the final targets: both objects must be able to rest there together
            for b in out[a.index + 1 :]:
                if a.targets and b.targets:
                    _check_apart(self.tops, a, b, a.targets[-1], b.targets[-1], "targets_um", traj.safety_margin_um)
        return out

    def _area(self, obj: tuple[float, float]) -> Workspace:
        """Where an object's centre may go: ``[planner] boundary_mm``, else the cavity centres' extent.

        Not the one-object reachable area (every MPM under the object or the object on every
        MPM): here the support rule decides, and a centre outside the MPMs' centres has no
        supports around it.
        """
        if self.rig.planner is not None and self.rig.planner.boundary_mm is not None:
            return workspace_for(self.rig, obj)
        c = self.tops.centres_um
        return Workspace((float(c[:, 0].min()), float(c[:, 1].min()), float(c[:, 0].max()), float(c[:, 1].max())), obj)

    def _attempt(
        self,
        objs: list[PlanObject],
        order: list[int],
        hold: int | None,
        serial: bool,
        soft: bool,
        grid: tuple[float, float],
        model: StepModel,
        margin: float,
        algorithm: str,
    ) -> tuple[Found | None, str, int]:
        """One prioritised pass in ``order``; the objects not yet planned hold their starts until ``hold``
        (``None``: for ever, so the ones planned first go round them); with ``soft`` the ones planned
        first also pay :data:`START_PENALTY` windows a move near a later one's start, for ever."""
        found = Found(algorithm, order)
        planned: list[Timeline] = []
        expanded = 0
        not_before = 0
        for pos, k in enumerate(order):
            o = objs[k]
            later = order[pos + 1 :]
            waiting = [self._held_start(objs[q], hold, serial) for q in later if hold != 0]
            round_starts = [self._held_start(objs[q], None, True) for q in later] if soft else []
            tl, steps, n, why = self._plan_object(
                o, planned + waiting, round_starts, not_before if serial else 0, grid, model, margin
            )
            expanded += n
            if tl is None:
                return None, f"{o.spec.name!r}: {why}", expanded
            planned.append(tl)
            found.steps[k] = steps
            if serial:
                not_before = tl.end
        return found, "", expanded

    def _held_start(self, o: PlanObject, hold: int | None, serial: bool) -> Timeline:
        """An object not yet planned, at its start until ``hold`` (for ever when ``None`` or one at a time)."""
        box = box_of(o.start, o.obj, GROW_UM)
        mask = self.tops.mask(box_of(o.start, o.obj))
        tl = Timeline(o.spec.name)
        if hold is None or serial:
            tl.parked = Occupancy(0, UNBOUNDED, box, mask)
        else:
            tl.segments.append(Occupancy(0, max(1, hold), box, mask))
        return tl

    def _plan_object(
        self,
        o: PlanObject,
        others: list[Timeline],
        soft: list[Timeline],
        not_before: int,
        grid: tuple[float, float],
        model: StepModel,
        margin: float,
    ) -> tuple[Timeline | None, list[FineStep], int, str]:
        """One object's legs, target after target, among ``others``."""
        tl = Timeline(o.spec.name)
        steps: list[FineStep] = []
        pos = o.start
        t = 0
        expanded = 0
        for leg, target in enumerate(o.targets):
            lat = self._lattice(o, pos, grid)
            goals = self._goals(o, lat, target, model)
            if not goals:
                return None, [], expanded, f"no lattice node near target {leg} can reach it"
            last = leg == len(o.targets) - 1
            found, n, occ = search(
                lat,
                t,
                goals,
                o.obj,
                self.tops,
                others,
                margin,
                park=last,
                not_before=not_before,
                grow_um=GROW_UM,
                soft=soft,
                penalty=START_PENALTY,
                cache=self._cache,
            )
            expanded += n
            if found is None:
                return None, [], expanded, f"target {leg} ({target[0]:g}, {target[1]:g}) µm: no collision-free way"
            tl.segments.extend(occ)
            for tw, d in found.moves:
                if d < 0:
                    continue
                axis = "x" if d < 2 else "y"
                direction = "+" if d in (0, 2) else "-"
                for s in range(MACRO_STEPS):
                    steps.append(FineStep(tw + s, axis, direction, "grid", leg, grid[0 if axis == "x" else 1]))
            node = lat.node(found.goal.i, found.goal.j)
            approach = self._approach(node, target, model)
            assert approach is not None  # the goal was kept only with its approach
            for s, ch in enumerate(approach):
                steps.append(FineStep(found.arrive + s, ch.axis, ch.direction, "correction", leg, ch.step_um))
            pos = (node[0] + sum(c.expected_um[0] for c in approach), node[1] + sum(c.expected_um[1] for c in approach))
            t = found.arrive + len(approach)
        if not o.targets:
            tl.parked = Occupancy(0, UNBOUNDED, box_of(pos, o.obj, GROW_UM), self.tops.mask(box_of(pos, o.obj)))
        else:
            tl.parked = Occupancy(tl.end, UNBOUNDED, tl.segments[-1].box, tl.segments[-1].mask)
        return tl, steps, expanded, ""

    def _lattice(self, o: PlanObject, pos: Point, grid: tuple[float, float]) -> Lattice:
        """The object's lattice from ``pos`` (built once per plan: every attempt of the fallback order reuses it)."""
        key = (o.index, pos)
        lat = self._lattices.get(key)
        if lat is None:
            lat = self._lattices[key] = build_lattice(pos, o.boundary, grid, o.obj, self.tops, o.inflated)
        return lat

    def _approach(self, node: Point, target: Point, model: StepModel) -> list[StepChoice] | None:
        """The corrections from a lattice node to the target, x then y (``None``: the table cannot)."""
        out: list[StepChoice] = []
        for a, axis in enumerate(("x", "y")):
            r = target[a] - node[a]
            ch = axis_correction(axis, r, model, "-")
            if ch == [] and self._fine_um is not None and abs(r) > self._fine_um:
                ch = _overshoot(axis, r, model)
            if ch is None:
                return None
            out.extend(ch)
        return out

    def _goals(self, o: PlanObject, lat: Lattice, target: Point, model: StepModel) -> list[Goal]:
        """The lattice nodes around the target whose approach is carried and clear of the obstacles."""
        out: list[Goal] = []
        for i in _around(lat.xs, target[0]):
            for j in _around(lat.ys, target[1]):
                if not lat.node_ok[i, j]:
                    continue
                node = lat.node(i, j)
                approach = self._approach(node, target, model)
                if approach is None:
                    continue
                pts = [node]
                for ch in approach:
                    p = pts[-1]
                    pts.append((p[0] + ch.expected_um[0], p[1] + ch.expected_um[1]))
                if not all(self.tops.carried(p, o.obj) for p in pts):
                    continue
                if any(ob.segment_enters(p, q) for ob in o.inflated for p, q in itertools.pairwise(pts)):
                    continue
                box = box_of(pts[0], o.obj, GROW_UM)
                mask = 0
                for p in pts:
                    box = hull(box, box_of(p, o.obj, GROW_UM))
                    mask |= self.tops.mask(box_of(p, o.obj))
                out.append(Goal(i, j, len(approach), box, mask))
        return out

    # ---- the plan ------------------------------------------------------------------------


def _attempts(
    objs: list[PlanObject], strategy: str, grid: tuple[float, float], margin_um: float
) -> list[tuple[str, list[int], int | None, bool, bool]]:
    """The fallback order (docs/trajectories.md): (name, priority order, start hold, one at a time, soft starts)."""
    attempts: list[tuple[str, list[int], int | None, bool, bool]] = []
    given = list(range(len(objs)))
    # how long an object takes to move its own size and the margin out of another's way
    escape = max(math.ceil((max(o.obj) + margin_um) / min(grid)) for o in objs)
    if strategy == "auto":  # the attempt that most often succeeds first (bench/bench_multi.py)
        hold = escape * 5 // 4
        attempts.append((f"prioritised, later starts held {hold} windows", given, hold, False, False))
    if strategy in ("auto", "prioritised"):
        attempts.append(("prioritised", given, None, False, False))
    if strategy == "auto":
        lengths = {o.index: _manhattan_windows(o, grid) for o in objs}
        longest = sorted(given, key=lambda k: -lengths[k])
        hold = escape * 5 // 2
        attempts.append((f"prioritised, later starts held {hold} windows", given, hold, False, False))
        if longest != given:
            attempts.append(("prioritised, longest first", longest, None, False, False))
            attempts.append(
                (
                    f"prioritised, longest first, later starts held {escape * 5 // 4} windows",
                    longest,
                    escape * 5 // 4,
                    False,
                    False,
                )
            )
        for k in given[1:]:
            promoted = [k, *[q for q in given if q != k]]
            attempts.append(
                (
                    f"prioritised, {objs[k].spec.name} first, later starts held {escape * 5 // 4} windows",
                    promoted,
                    escape * 5 // 4,
                    False,
                    False,
                )
            )
        attempts.append(("prioritised, round the later starts", given, 0, False, True))
    if strategy in ("auto", "one_at_a_time"):
        attempts.append(("one at a time", given, None, True, False))
    return attempts


def _check_point(tops: ArrayTops, o: PlanObject, p: Point, loc: str, what: str) -> None:
    x0, y0, x1, y1 = o.boundary
    name = o.spec.name
    why: str | None = None
    if not (x0 - 1e-6 <= p[0] <= x1 + 1e-6 and y0 - 1e-6 <= p[1] <= y1 + 1e-6):
        why = f"is outside the reachable area [{x0:g}, {y0:g}, {x1:g}, {y1:g}] µm of {name!r}"
    elif not tops.carried(p, o.obj):
        n = len(tops.carriers(p, o.obj))
        why = (
            f"has {n} MPM(s) under {name!r} ({o.obj[0]:g} × {o.obj[1]:g} µm), or its centre is not inside "
            "them: at least 3 not in one line, the centre 0.5 mm inside them, carry a plate determinately"
        )
    else:
        for ob in o.inflated:
            if ob.contains(p):
                why = f"lies inside {ob.describe()} inflated by {name!r}'s footprint and the safety margin"
                break
    if why is not None:
        msg = f"{what} ({p[0]:g}, {p[1]:g}) µm {why}"
        raise PlanningError(f"{loc}: {msg}", [Problem(loc=loc, message=msg)], code="trajectory.unreachable")


def _check_apart(
    tops: ArrayTops, a: PlanObject, b: PlanObject, pa: Point, pb: Point, field_name: str, margin: float
) -> None:
    gap = box_gap_um(box_of(pa, a.obj), box_of(pb, b.obj))
    shared = tops.mask(box_of(pa, a.obj)) & tops.mask(box_of(pb, b.obj))
    if gap < margin or shared:
        why = f"{gap:.0f} µm apart, under the {margin:g} µm margin" if gap < margin else "over one MPM top"
        loc = f"objects[{b.index}].{field_name}"
        msg = f"{a.spec.name!r} and {b.spec.name!r} would be {why} at their {field_name}"
        raise PlanningError(f"{loc}: {msg}", [Problem(loc=loc, message=msg)], code="trajectory.unreachable")


def _overshoot(axis: str, r: float, model: StepModel) -> list[StepChoice] | None:
    """A residual shorter than half the smallest step: a step of ``|r|`` + the smallest the other way, then back."""
    direction = "+" if r > 0 else "-"
    other = "-" if direction == "+" else "+"
    back_min, _ = model.correction_range_um(axis, other, "-")
    fwd = model.choice(axis, direction, abs(r) + back_min, "-")
    back = model.choice(axis, other, back_min, "-")
    return None if fwd is None or back is None else [fwd, back]


def _manhattan_windows(o: PlanObject, grid: tuple[float, float]) -> int:
    """Windows the object needs alone, in a straight line through its targets (a priority heuristic)."""
    n = 0.0
    p = o.start
    for t in o.targets:
        n += abs(t[0] - p[0]) / grid[0] + abs(t[1] - p[1]) / grid[1]
        p = t
    return int(n)


def _around(nodes: object, v: float) -> list[int]:
    """Indices of the lattice nodes on both sides of ``v`` along one axis."""
    import numpy as np

    xs = np.asarray(nodes, dtype=np.float64)
    if xs.size == 1:
        return [0]
    d = float(xs[1] - xs[0])
    u = (v - float(xs[0])) / d
    return sorted({min(max(math.floor(u), 0), xs.size - 1), min(max(math.ceil(u), 0), xs.size - 1)})


__all__ = ["MOVES", "MultiPlanner"]

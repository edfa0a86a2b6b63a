"""Space-time A* for one object among others already planned (prioritised planning, windows as time).

Time is counted in pulse windows. An object moves on a coarse lattice anchored where it is,
one lattice move being :data:`MACRO_STEPS` grid steps (so one lattice move takes that many
windows), or waits as long; other objects' time lines are reservations it must keep clear of.
Two occupancies conflict when, over overlapping windows, the footprints they sweep come closer
than the safety margin, or touch one MPM top (an MPM under two objects cannot move one alone).
Swept: a move's occupancy is the box the footprint covers over the whole move, not its ends.
"""

from __future__ import annotations

import bisect
import heapq
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from daqctl.planner.geometry import Inflated
from daqctl.planner.support import ArrayTops

Box = tuple[float, float, float, float]
Point = tuple[float, float]

#: Grid steps per lattice move: one lattice move is this many windows. 8 steps of ~0.12 mm is ~1 mm,
#: fine enough for margins of 1 mm and coarse enough that an 8 × 8 array's lattice has ~2 500 nodes.
MACRO_STEPS = 8
#: A move along one axis with the centre farther than this (µm) from its carriers' centroid across the move
#: turns the plate: its weight rests more on the nearer MPMs, so the return pulses' friction on them is uneven
#: about the line of motion (on daa-2x2's EDAs: 1.45 mm off turns a 22 mm plate ~0.6 mrad a step, centred
#: ~0.05 mrad). The search makes such moves cost :data:`UNEVEN_PENALTY` more.
UNEVEN_UM = 1000.0
#: Extra windows a lattice move with the load uneven across it costs: three times a move, so a way that
#: keeps the load even is taken when it is up to three times as long.
UNEVEN_PENALTY = 2 * MACRO_STEPS
#: Moves of the search: +x, -x, +y, -y.
MOVES = ((1, 0), (-1, 0), (0, 1), (0, -1))
#: Longest a parked object is checked against the others' time lines, windows past their ends: none of
#: them moves after its own end, so checking up to the last end is checking forever.
UNBOUNDED = 1 << 60


def box_of(c: Point, obj: tuple[float, float], grow: float = 0.0) -> Box:
    """The footprint at centre ``c``, grown by ``grow`` on every side."""
    hw, hh = obj[0] / 2.0 + grow, obj[1] / 2.0 + grow
    return (c[0] - hw, c[1] - hh, c[0] + hw, c[1] + hh)


def hull(a: Box, b: Box) -> Box:
    """The smallest box holding both."""
    return (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))


def box_gap_um(a: Box, b: Box) -> float:
    """Distance between two boxes (0 when they touch or overlap)."""
    dx = max(a[0] - b[2], b[0] - a[2], 0.0)
    dy = max(a[1] - b[3], b[1] - a[3], 0.0)
    return math.hypot(dx, dy)


@dataclass(frozen=True)
class Occupancy:
    """Where an object's footprint may be over windows ``[t0, t1)``: a box and the MPM tops it touches."""

    t0: int
    t1: int
    box: Box
    mask: int


@dataclass
class Timeline:
    """An object's whole time line: contiguous occupancies from window 0, then parked from ``end`` on."""

    name: str
    segments: list[Occupancy] = field(default_factory=list)
    parked: Occupancy | None = None

    @property
    def end(self) -> int:
        """The window from which it no longer moves."""
        return self.segments[-1].t1 if self.segments else 0

    def overlapping(self, t0: int, t1: int) -> list[Occupancy]:
        """Its occupancies that overlap windows ``[t0, t1)`` (the parked one from ``end`` on)."""
        out: list[Occupancy] = []
        if self.segments:
            starts = [s.t0 for s in self.segments]
            k = max(0, bisect.bisect_right(starts, t0) - 1)
            while k < len(self.segments) and self.segments[k].t0 < t1:
                if self.segments[k].t1 > t0:
                    out.append(self.segments[k])
                k += 1
        if self.parked is not None and t1 > self.end:
            out.append(self.parked)
        return out


def conflicts(occ: Occupancy, others: list[Timeline], margin_um: float) -> str | None:
    """The first other object ``occ`` comes too close to (or shares an MPM with), ``None``: none."""
    for tl in others:
        for o in tl.overlapping(occ.t0, occ.t1):
            if occ.mask & o.mask or box_gap_um(occ.box, o.box) < margin_um:
                return tl.name
    return None


@dataclass(frozen=True)
class Lattice:
    """One object's search lattice: node centres per axis (µm), the start node, and what is allowed.

    Attributes:
        node_ok: ``(nx, ny)``: the object may rest there (carried, in the area, clear of obstacles).
        move_ok: ``(4, nx, ny)``: the move from that node in each of :data:`MOVES` is allowed at every
            grid step along it (carried all the way, clear of every inflated obstacle).
        uneven: ``(4, nx, ny)``: the move runs with the load uneven across it (:data:`UNEVEN_UM`).
    """

    xs: npt.NDArray[np.float64]
    ys: npt.NDArray[np.float64]
    si: int
    sj: int
    node_ok: npt.NDArray[np.bool_]
    move_ok: npt.NDArray[np.bool_]
    uneven: npt.NDArray[np.bool_]

    def node(self, i: int, j: int) -> Point:
        """Where node ``(i, j)`` is, µm."""
        return (float(self.xs[i]), float(self.ys[j]))


def build_lattice(
    start: Point,
    boundary: Box,
    grid_um: tuple[float, float],
    obj: tuple[float, float],
    tops: ArrayTops,
    inflated: list[Inflated],
    *,
    carried_ok: bool = True,
) -> Lattice:
    """The lattice anchored at ``start``, ``MACRO_STEPS`` grid steps apart, within ``boundary``.

    Every fine grid position along every lattice move is checked to be carried (``carried_ok``):
    the object is never sent where too few MPMs lie under it, even part-way.
    """
    axes = []
    for p, lo, hi, g in (
        (start[0], boundary[0], boundary[2], grid_um[0]),
        (start[1], boundary[1], boundary[3], grid_um[1]),
    ):
        d = g * MACRO_STEPS
        a = min(0, math.ceil((lo - p) / d - 1e-9))
        b = max(0, math.floor((hi - p) / d + 1e-9))
        axes.append((p + np.arange(a, b + 1, dtype=np.float64) * d, -a))
    (xs, si), (ys, sj) = axes
    nx, ny = xs.size, ys.size
    gx, gy = grid_um
    # fine positions: along x through every row, along y through every column
    fx = xs[0] + np.arange((nx - 1) * MACRO_STEPS + 1, dtype=np.float64) * gx
    fy = ys[0] + np.arange((ny - 1) * MACRO_STEPS + 1, dtype=np.float64) * gy
    row_ok = _allowed_grid(fx, ys, obj, tops, inflated, carried_ok)  # (len(fx), ny)
    col_ok = _allowed_grid(xs, fy, obj, tops, inflated, carried_ok)  # (nx, len(fy))
    node_ok = row_ok[::MACRO_STEPS, :].copy()
    node_ok[si, sj] = True  # where it is: it may always leave
    move_ok = np.zeros((4, nx, ny), dtype=np.bool_)
    off_x, off_y = carrier_offsets(np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2), obj, tops)
    uneven = np.zeros((4, nx, ny), dtype=np.bool_)
    uneven[0] = uneven[1] = (np.abs(off_y) > UNEVEN_UM).reshape(nx, ny)
    uneven[2] = uneven[3] = (np.abs(off_x) > UNEVEN_UM).reshape(nx, ny)
    m = MACRO_STEPS
    for i in range(nx - 1):
        seg = row_ok[i * m : (i + 1) * m + 1, :].all(axis=0)  # every fine position from node i to i+1
        seg &= _moves_clear(xs[i], xs[i + 1], ys, inflated, axis=0)
        move_ok[0, i, :] = seg
        move_ok[1, i + 1, :] = seg
    for j in range(ny - 1):
        seg = col_ok[:, j * m : (j + 1) * m + 1].all(axis=1)
        seg &= _moves_clear(ys[j], ys[j + 1], xs, inflated, axis=1)
        move_ok[2, :, j] = seg
        move_ok[3, :, j + 1] = seg
    # a measured start may lie where the object would not be sent (it drifted there): it may leave it
    # towards an allowed node when every grid position after the start on the way is allowed
    for d, (di, dj) in enumerate(MOVES):
        ti, tj = si + di, sj + dj
        if 0 <= ti < nx and 0 <= tj < ny and node_ok[ti, tj] and not move_ok[d, si, sj]:
            p0, p1 = lattice_point(xs, ys, si, sj), lattice_point(xs, ys, ti, tj)
            if any(ob.segment_enters(p0, p1) for ob in inflated):
                continue
            f = np.arange(1, m + 1, dtype=np.float64)[:, None] / m
            way = np.array([p0]) + f * (np.array([p1]) - np.array([p0]))
            move_ok[d, si, sj] = bool(_allowed(way, obj, tops, inflated, carried_ok).all())
    return Lattice(xs, ys, si, sj, node_ok, move_ok, uneven)


def carrier_offsets(
    pts: npt.NDArray[np.float64], obj: tuple[float, float], tops: ArrayTops
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Per centre: its carriers' centroid minus the centre, x and y (µm; 0 where none carry it)."""
    c, s = tops.centres_um, tops.half_stroke_um
    hw, hh = obj[0] / 2.0, obj[1] / 2.0
    under = (
        (c[None, :, 0] - s >= pts[:, None, 0] - hw)
        & (c[None, :, 0] + s <= pts[:, None, 0] + hw)
        & (c[None, :, 1] - s >= pts[:, None, 1] - hh)
        & (c[None, :, 1] + s <= pts[:, None, 1] + hh)
    ).astype(np.float64)
    n = np.maximum(under.sum(axis=1), 1.0)
    cx = (under @ c[:, 0]) / n
    cy = (under @ c[:, 1]) / n
    has = under.sum(axis=1) > 0
    return np.where(has, cx - pts[:, 0], 0.0), np.where(has, cy - pts[:, 1], 0.0)


def lattice_point(xs: npt.NDArray[np.float64], ys: npt.NDArray[np.float64], i: int, j: int) -> Point:
    """Node ``(i, j)`` of a lattice's axes."""
    return (float(xs[i]), float(ys[j]))


def _allowed(
    pts: npt.NDArray[np.float64], obj: tuple[float, float], tops: ArrayTops, inflated: list[Inflated], carried_ok: bool
) -> npt.NDArray[np.bool_]:
    """Per point: carried (when asked) and outside every inflated obstacle."""
    ok = np.ones(pts.shape[0], dtype=np.bool_)
    for ob in inflated:
        x0, y0, x1, y1 = ob.box_um
        dx = np.maximum(np.maximum(x0 - pts[:, 0], 0.0), pts[:, 0] - x1)
        dy = np.maximum(np.maximum(y0 - pts[:, 1], 0.0), pts[:, 1] - y1)
        ok &= np.hypot(dx, dy) > ob.radius_um
    if carried_ok:
        ok &= carried_many(pts, obj, tops)
    return ok


def _allowed_grid(
    gx: npt.NDArray[np.float64],
    gy: npt.NDArray[np.float64],
    obj: tuple[float, float],
    tops: ArrayTops,
    inflated: list[Inflated],
    carried_ok: bool,
) -> npt.NDArray[np.bool_]:
    """:func:`_allowed` of every centre of the grid ``gx`` × ``gy``, ``(len(gx), len(gy))``."""
    pts = np.stack(np.meshgrid(gx, gy, indexing="ij"), axis=-1).reshape(-1, 2)
    ok = _allowed(pts, obj, tops, inflated, False).reshape(gx.size, gy.size)
    if carried_ok:
        ok &= carried_grid(gx, gy, obj, tops)
    return ok


def carried_grid(
    gx: npt.NDArray[np.float64], gy: npt.NDArray[np.float64], obj: tuple[float, float], tops: ArrayTops
) -> npt.NDArray[np.bool_]:
    """:meth:`ArrayTops.carried` of every centre of the grid ``gx`` × ``gy``, ``(len(gx), len(gy))``.

    The same verdict as :func:`carried_many` (the same comparisons, the same hulls), found the fast
    way: an MPM carries a centre when it is inside the footprint along x and along y, so the carriers
    of a grid centre are those of its column and of its row, one integer each (at most 64 actuators).
    """
    from daqctl.planner.support import HULL_MARGIN_UM, MIN_SUPPORTS

    c, s = tops.centres_um, tops.half_stroke_um
    if c.shape[0] > 64:
        pts = np.stack(np.meshgrid(gx, gy, indexing="ij"), axis=-1).reshape(-1, 2)
        return carried_many(pts, obj, tops).reshape(gx.size, gy.size)
    hw, hh = obj[0] / 2.0, obj[1] / 2.0
    bits = np.left_shift(np.uint64(1), np.arange(c.shape[0], dtype=np.uint64))
    in_x = (c[None, :, 0] - s >= gx[:, None] - hw) & (c[None, :, 0] + s <= gx[:, None] + hw)
    in_y = (c[None, :, 1] - s >= gy[:, None] - hh) & (c[None, :, 1] + s <= gy[:, None] + hh)
    kx = np.bitwise_or.reduce(np.where(in_x, bits[None, :], np.uint64(0)), axis=1)
    ky = np.bitwise_or.reduce(np.where(in_y, bits[None, :], np.uint64(0)), axis=1)
    keys = (kx[:, None] & ky[None, :]).reshape(-1)
    out = np.zeros(keys.size, dtype=np.bool_)
    enough = np.flatnonzero(np.bitwise_count(keys) >= MIN_SUPPORTS)
    if enough.size == 0:
        return out.reshape(gx.size, gy.size)
    px = np.repeat(gx, gy.size)
    py = np.tile(gy, gx.size)
    order = np.argsort(keys[enough], kind="stable")  # one sort: the runs of one set of carriers
    sorted_keys = keys[enough][order]
    bounds = np.concatenate([[0], np.flatnonzero(sorted_keys[1:] != sorted_keys[:-1]) + 1, [order.size]])
    for g in range(bounds.size - 1):
        idx = enough[order[bounds[g] : bounds[g + 1]]]
        under = (sorted_keys[bounds[g]] & bits) != 0
        pts = np.stack([px[idx], py[idx]], axis=-1)
        out[idx] = tops.hull_depths_um(under, pts) >= HULL_MARGIN_UM
    return out.reshape(gx.size, gy.size)


def carried_many(pts: npt.NDArray[np.float64], obj: tuple[float, float], tops: ArrayTops) -> npt.NDArray[np.bool_]:
    """:meth:`ArrayTops.carried` of many centres at once (the hull is built once per set of carriers)."""
    from daqctl.planner.support import HULL_MARGIN_UM, MIN_SUPPORTS

    c, s = tops.centres_um, tops.half_stroke_um
    hw, hh = obj[0] / 2.0, obj[1] / 2.0
    under = (
        (c[None, :, 0] - s >= pts[:, None, 0] - hw)
        & (c[None, :, 0] + s <= pts[:, None, 0] + hw)
        & (c[None, :, 1] - s >= pts[:, None, 1] - hh)
        & (c[None, :, 1] + s <= pts[:, None, 1] + hh)
    )
    out = np.zeros(pts.shape[0], dtype=np.bool_)
    enough = np.flatnonzero(under.sum(axis=1) >= MIN_SUPPORTS)
    if enough.size == 0:
        return out
    if c.shape[0] <= 64:  # one integer per set of carriers
        bits = np.left_shift(np.uint64(1), np.arange(c.shape[0], dtype=np.uint64))
        keys = np.bitwise_or.reduce(np.where(under[enough], bits[None, :], np.uint64(0)), axis=1)
        _, first, group = np.unique(keys, return_index=True, return_inverse=True)
    else:
        _, first, group = np.unique(np.packbits(under[enough], axis=1), axis=0, return_index=True, return_inverse=True)
    group = group.reshape(-1)
    order = np.argsort(group, kind="stable")
    bounds = np.searchsorted(group[order], np.arange(first.size + 1))
    for g, f in enumerate(first):
        idx = enough[order[bounds[g] : bounds[g + 1]]]
        out[idx] = tops.hull_depths_um(under[enough[f]], pts[idx]) >= HULL_MARGIN_UM
    return out


def _moves_clear(
    a: float, b: float, others: npt.NDArray[np.float64], inflated: list[Inflated], *, axis: int
) -> npt.NDArray[np.bool_]:
    """Per line of the other axis: the axial move from ``a`` to ``b`` enters no inflated obstacle."""
    ok = np.ones(others.size, dtype=np.bool_)
    for ob in inflated:
        for k, o in enumerate(others):
            if ok[k]:
                p, q = ((a, float(o)), (b, float(o))) if axis == 0 else ((float(o), a), (float(o), b))
                ok[k] = not ob.segment_enters(p, q)
    return ok


@dataclass(frozen=True)
class Goal:
    """A lattice node a leg may end on, with the occupancy of its approach (its correction steps) and its length."""

    i: int
    j: int
    windows: int
    box: Box
    mask: int


@dataclass
class LegResult:
    """The lattice moves of one leg: per lattice move, (window it starts at, move index or -1 for a wait)."""

    moves: list[tuple[int, int]]
    goal: Goal
    arrive: int
    expanded: int


def node_masks(lat: Lattice, obj: tuple[float, float], tops: ArrayTops) -> npt.NDArray[np.uint64]:
    """Per node: the MPM tops the footprint there touches, as bits (at most 64 actuators)."""
    c, (hx, hy) = tops.centres_um, tops.half_um
    hw, hh = obj[0] / 2.0, obj[1] / 2.0
    xs, ys = lat.xs[:, None, None], lat.ys[None, :, None]
    touched = (
        (c[None, None, :, 0] + hx >= xs - hw)
        & (c[None, None, :, 0] - hx <= xs + hw)
        & (c[None, None, :, 1] + hy >= ys - hh)
        & (c[None, None, :, 1] - hy <= ys + hh)
    )
    bits = np.left_shift(np.uint64(1), np.arange(c.shape[0], dtype=np.uint64))
    out: npt.NDArray[np.uint64] = np.bitwise_or.reduce(np.where(touched, bits[None, None, :], np.uint64(0)), axis=2)
    return out


class _Blocked:
    """The boxes and MPM masks of every wait and move of a lattice (a move's: the hull of its two nodes')."""

    def __init__(
        self, lat: Lattice, obj: tuple[float, float], tops: ArrayTops, grow_um: float, margin_um: float
    ) -> None:
        hw, hh = obj[0] / 2.0 + grow_um, obj[1] / 2.0 + grow_um
        x0 = lat.xs[:, None] - hw + np.zeros((1, lat.ys.size))
        x1 = lat.xs[:, None] + hw + np.zeros((1, lat.ys.size))
        y0 = lat.ys[None, :] - hh + np.zeros((lat.xs.size, 1))
        y1 = lat.ys[None, :] + hh + np.zeros((lat.xs.size, 1))
        masks = node_masks(lat, obj, tops)
        self.margin = margin_um
        # boxes and masks of a wait (index 0) and of each move (1 + d): the hull of the two nodes' footprints
        self.boxes = [(x0, y0, x1, y1)]
        self.masks = [masks]
        for di, dj in MOVES:
            nb = [np.roll(a, (-di, -dj), axis=(0, 1)) for a in (x0, y0, x1, y1)]
            self.boxes.append(
                (np.minimum(x0, nb[0]), np.minimum(y0, nb[1]), np.maximum(x1, nb[2]), np.maximum(y1, nb[3]))
            )
            self.masks.append(masks | np.roll(masks, (-di, -dj), axis=(0, 1)))


def search(
    lat: Lattice,
    t_start: int,
    goals: list[Goal],
    obj: tuple[float, float],
    tops: ArrayTops,
    others: list[Timeline],
    margin_um: float,
    *,
    park: bool,
    not_before: int = 0,
    grow_um: float = 0.0,
    soft: list[Timeline] | None = None,
    penalty: int = 0,
    max_expanded: int = 40_000,
    cache: SearchCache | None = None,
) -> tuple[LegResult | None, int, list[Occupancy]]:
    """Space-time A* from the lattice's start at window ``t_start`` to one of ``goals``.

    Each state is (node, window); a transition is a lattice move or a wait, each ``MACRO_STEPS``
    windows long, allowed when its swept occupancy conflicts with no other object's. A goal is
    taken when its approach is clear and, with ``park``, the object can stay there for ever.
    ``not_before``: no move before that window (one object at a time). ``soft``: occupancies
    that cost ``penalty`` windows a transition that conflicts with them (the starts of the
    objects planned after this one: go round them where a way round is not much longer, so
    they keep room to leave), allowed all the same. The conflicts of one time unit are found
    for every node and move at once. ``cache``: what searches of one plan share (the lattice's
    boxes, each occupancy's conflict map, the distances to each set of goals).

    Returns:
        The leg (``None``: none found within ``max_expanded`` states or the time bound), the
        states expanded, and this leg's occupancies (to extend the object's time line).
    """
    if park:  # a goal where another rests for ever (past every end) can never be taken: do not search for it
        never = max([t_start, not_before, *(tl.end for tl in others)]) + 1
        goals = [g for g in goals if _goal_clear(g, never, others, margin_um, park)]
        if not goals:
            return None, 0, []
    st = _SpaceTime(lat, obj, tops, others, soft or [], margin_um, grow_um, goals, cache)
    found = st.run(t_start, not_before, park, penalty if soft else 0, max_expanded)
    if found is None:
        return None, st.expanded, []
    moves, g, t = found
    occ = _occupancies(lat, moves, obj, tops, grow_um, t_start)
    occ.append(Occupancy(t, t + g.windows, g.box, g.mask))
    return LegResult(moves, g, t, st.expanded), st.expanded, occ


class SearchCache:
    """What the searches of one plan share: per lattice its swept boxes and masks, per occupancy its
    conflict map, per set of goals the distance to them. Keyed by the lattice's identity: the planner
    keeps every lattice of a plan alive for the plan (:meth:`MultiPlanner._lattice`)."""

    def __init__(self) -> None:
        self._blocked: dict[tuple[int, tuple[float, float], float], tuple[list[Any], list[Any]]] = {}
        self._conflicts: dict[tuple[int, Occupancy, float], npt.NDArray[np.bool_]] = {}
        self._distances: dict[tuple[int, tuple[Goal, ...]], npt.NDArray[np.float64]] = {}
        self._alive: dict[int, Lattice] = {}  # the lattices keyed by id: kept so no id is reused

    def blocked(
        self, lat: Lattice, obj: tuple[float, float], tops: ArrayTops, grow_um: float
    ) -> tuple[list[Any], list[Any]]:
        """The boxes and masks of every wait and move of ``lat`` (:class:`_Blocked`)."""
        key = (id(lat), obj, grow_um)
        got = self._blocked.get(key)
        if got is None:
            b = _Blocked(lat, obj, tops, grow_um, 0.0)
            got = self._blocked[key] = (b.boxes, b.masks)
            self._alive[id(lat)] = lat
        return got

    def conflicts(
        self, lat: Lattice, boxes: list[Any], masks: list[Any], occ: Occupancy, margin_um: float
    ) -> npt.NDArray[np.bool_]:
        """:func:`occupancy_conflicts` of ``occ`` on ``lat``, computed once."""
        key = (id(lat), occ, margin_um)
        got = self._conflicts.get(key)
        if got is None:
            got = self._conflicts[key] = occupancy_conflicts(boxes, masks, occ, margin_um)
            self._alive[id(lat)] = lat
        return got

    def distances(self, lat: Lattice, goals: list[Goal]) -> npt.NDArray[np.float64]:
        """:func:`goal_distances` of ``goals`` on ``lat``, computed once."""
        key = (id(lat), tuple(goals))
        got = self._distances.get(key)
        if got is None:
            got = self._distances[key] = goal_distances(lat, goals)
            self._alive[id(lat)] = lat
        return got


def goal_distances(
    lat: Lattice, goals: list[Goal], blocked: npt.NDArray[np.bool_] | None = None
) -> npt.NDArray[np.float64]:
    """Per node ``(nx, ny)``: the fewest windows to a goal and through its approach with no other object
    about (``inf``: none), by a reverse Dijkstra over the moves the lattice allows, each costing what the
    search charges (:data:`MACRO_STEPS`, plus :data:`UNEVEN_PENALTY` with the load uneven).

    The search's heuristic: other objects only add waits, detours and penalties, so it never exceeds the
    true cost (admissible), and a move changes it by at most the move's cost (consistent). It is the
    support rule's way, not the straight line: a node whose way round the unsupported places is long, or
    that has none, is known as such before any state is expanded. ``blocked`` (``(nx, ny, 5)``, as a
    time unit's conflicts: the wait then each move): moves taken away (the world once the others rest).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    nx, ny = lat.node_ok.shape
    n = nx * ny
    src: list[npt.NDArray[np.int64]] = []
    dst: list[npt.NDArray[np.int64]] = []
    cost: list[npt.NDArray[np.float64]] = []
    ii, jj = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    for k, (di, dj) in enumerate(MOVES):
        ti, tj = ii + di, jj + dj
        inside = (ti >= 0) & (ti < nx) & (tj >= 0) & (tj < ny)
        ok = lat.move_ok[k] & inside
        if blocked is not None:
            ok &= ~blocked[:, :, k + 1]
        ok[inside] &= lat.node_ok[ti[inside], tj[inside]]
        src.append((ii * ny + jj)[ok])
        dst.append((ti * ny + tj)[ok])
        cost.append(MACRO_STEPS + UNEVEN_PENALTY * lat.uneven[k][ok].astype(np.float64))
    # reversed edges (to -> from), plus a virtual node n reaching each goal at its approach's length
    # (+1: an explicit 0 in a sparse graph is no edge; taken off after)
    shortest: dict[int, float] = {}  # several goals on one node: the shortest approach (a sparse sum would add)
    for g in goals:
        shortest[g.i * ny + g.j] = min(g.windows + 1.0, shortest.get(g.i * ny + g.j, math.inf))
    gi = np.array(list(shortest), dtype=np.int64)
    gw = np.array(list(shortest.values()), dtype=np.float64)
    rows = np.concatenate([*dst, np.full(gi.size, n, dtype=np.int64)])
    cols = np.concatenate([*src, gi])
    weights = np.concatenate([*cost, gw])
    graph = coo_matrix((weights, (rows, cols)), shape=(n + 1, n + 1)).tocsr()  # goals: one per node
    d = np.asarray(dijkstra(graph, directed=True, indices=n), dtype=np.float64)[:n] - 1.0
    return d.reshape(nx, ny)


class _Unit:
    """The conflicts of one time unit: the union of its occupancies' conflict maps, read node by node."""

    def __init__(self, blocked: npt.NDArray[np.bool_] | None) -> None:
        self.blocked = blocked  # (nx, ny, 5), None: nothing conflicts
        self._at: dict[tuple[int, int], list[bool]] = {}

    def at(self, i: int, j: int) -> list[bool]:
        """The wait and each move from node ``(i, j)``: conflicting with an occupancy of this unit."""
        row = self._at.get((i, j))
        if row is None:
            row = self._at[(i, j)] = _FREE if self.blocked is None else self.blocked[i, j].tolist()
        return row


#: The row of a node no occupancy conflicts with (read only).
_FREE = [False] * 5


def occupancy_conflicts(
    boxes: list[tuple[Any, Any, Any, Any]], masks: list[Any], occ: Occupancy, margin_um: float
) -> npt.NDArray[np.bool_]:
    """Per node and per wait/move (``(nx, ny, 5)``): its swept box comes closer than the margin to ``occ``'s
    box, or touches one of its MPM tops. The same test as :func:`conflicts`, for every node at once."""
    ox0, oy0, ox1, oy1 = occ.box
    om = np.uint64(occ.mask)
    out = []
    for (x0, y0, x1, y1), mk in zip(boxes, masks, strict=True):
        dx = np.maximum(np.maximum(x0 - ox1, ox0 - x1), 0.0)
        dy = np.maximum(np.maximum(y0 - oy1, oy0 - y1), 0.0)
        out.append(((mk & om) != 0) | (dx * dx + dy * dy < margin_um * margin_um))
    return np.stack(out, axis=-1)


class _SpaceTime:
    """One space-time A* (see :func:`search`): the conflicts of each time unit found as the search needs them."""

    def __init__(
        self,
        lat: Lattice,
        obj: tuple[float, float],
        tops: ArrayTops,
        others: list[Timeline],
        soft: list[Timeline],
        margin_um: float,
        grow_um: float,
        goals: list[Goal],
        cache: SearchCache | None = None,
    ) -> None:
        self.lat, self.others, self.soft, self.margin = lat, others, soft, margin_um
        self.cache = cache if cache is not None else SearchCache()
        self.boxes, self.masks = self.cache.blocked(lat, obj, tops, grow_um)
        self.last_end = max([0, *(tl.end for tl in others)])
        self._units: dict[tuple[bool, int], _Unit] = {}
        self.goal_at = {(g.i, g.j): g for g in goals}
        # plain lists: the loop reads single elements, which a list gives ten times faster than an array
        self.h = self.cache.distances(lat, goals).tolist()
        self.goals = goals
        self.move_ok, self.node_ok, self.uneven = lat.move_ok.tolist(), lat.node_ok.tolist(), lat.uneven.tolist()
        self.expanded = 0

    def unit(self, t: int, soft: bool) -> _Unit:
        """The conflicts over windows ``[t, t + MACRO_STEPS)`` with the others (``soft``: with the soft
        occupancies); past every other's end all units alike."""
        key = (soft, min(t, self.last_end + MACRO_STEPS))
        b = self._units.get(key)
        if b is None:
            lines = self.soft if soft else self.others
            occs = [o for tl in lines for o in tl.overlapping(t, t + MACRO_STEPS)]
            blocked: npt.NDArray[np.bool_] | None = None
            for o in occs:
                c = self.cache.conflicts(self.lat, self.boxes, self.masks, o, self.margin)
                blocked = c if blocked is None else blocked | c
            b = self._units[key] = _Unit(blocked)
        return b

    def run(
        self, t_start: int, not_before: int, park: bool, penalty: int, max_expanded: int
    ) -> tuple[list[tuple[int, int]], Goal, int] | None:
        """The lattice moves (window, move or -1) to the first goal taken, that goal and its window."""
        m, lat = MACRO_STEPS, self.lat
        # waiting past every other's end gains nothing, and a detour of more than twice the straight way is
        # not looked for: the time bound of the search
        if not math.isfinite(self.h[lat.si][lat.sj]):
            return None  # no way to a goal even with the others gone
        horizon = max(t_start, not_before, self.last_end) + 3 * int(self.h[lat.si][lat.sj]) + 16 * m
        # from ``still`` on nothing else moves and this object may: a state is its node alone (the window
        # it is reached at changes nothing after), so waiting there gains nothing and the states past it
        # are as many as the nodes, not nodes × windows up to the horizon
        still = max(self.last_end, not_before)
        hs = self._still_bounds(still, park)
        start = (lat.si, lat.sj, min(t_start, still))
        # ties of the estimate go to the state farthest along (the larger cost so far): on a lattice many
        # states tie, and taking the deepest first reaches the goal without expanding the others
        heap = [(t_start + self.h[lat.si][lat.sj], -t_start, 0, lat.si, lat.sj, t_start, t_start)]
        parent: dict[tuple[int, int, int], tuple[tuple[int, int, int], int, int]] = {}
        best = {start: t_start}
        closed: set[tuple[int, int, int]] = set()
        counter = 0
        nbrs: dict[tuple[int, int], list[tuple[int, int, int, int]]] = {}
        while heap and self.expanded < max_expanded:
            _, _, _, i, j, t, cost = heapq.heappop(heap)
            here = (i, j, min(t, still))
            if here in closed:
                continue
            closed.add(here)
            self.expanded += 1
            g = self.goal_at.get((i, j))
            if g is not None and _goal_clear(g, t, self.others, self.margin, park):
                return _path(parent, start, here), g, t
            if t >= horizon and t < still:
                continue
            hb = self.unit(t, False).at(i, j)
            sb = self.unit(t, True).at(i, j) if penalty else None
            may_move = t >= not_before
            tn = min(t + m, still)
            out = nbrs.get((i, j))
            if out is None:
                out = nbrs[(i, j)] = self._neighbours(i, j)
            for k, ni, nj, step in out:
                if hb[k] or (k and not may_move):
                    continue
                key = (ni, nj, tn)
                if key in closed:
                    continue
                gcost = cost + step
                if sb is not None and sb[k]:
                    gcost += penalty
                if gcost >= best.get(key, UNBOUNDED):
                    continue
                best[key] = gcost
                parent[key] = (here, k - 1, t)
                counter += 1
                hn = hs(ni, nj, t + m)
                if hn == math.inf:
                    continue
                heapq.heappush(heap, (gcost + hn, -gcost, counter, ni, nj, t + m, gcost))
        return None

    def _still_bounds(self, still: int, park: bool) -> Any:
        """The heuristic of state (node, window): the distance with no other about (:func:`goal_distances`),
        raised by what the others' resting places cost.

        From ``still`` on the world stands still: the cost from there is at least the distance among the
        others at rest (``rest``: their resting places' conflicts taken away, to the goals still clear
        then). Before it, a state whose distance alone cannot end before the first window ``t'`` ≥ ``still``
        it reaches (``R`` moves later, R = ⌈(still - t) / MACRO_STEPS⌉) is then within ``R`` moves of
        where it was, so costs at least ``t' - t`` plus the least ``rest`` within ``R`` moves (a diamond
        minimum, grown one move at a time). Both bounds never exceed the true cost: admissible.
        """
        m, h0 = MACRO_STEPS, self.h
        unit = self.unit(still, False)
        clear = [g for g in self.goals if _goal_clear(g, still, self.others, self.margin, park)]
        if not clear:
            rest_arr = np.full((len(h0), len(h0[0])), math.inf)
        else:
            rest_arr = np.maximum(goal_distances(self.lat, clear, unit.blocked), np.asarray(h0))
        rest = rest_arr.tolist()
        w_max = max(g.windows for g in self.goals)
        mins: list[Any] = [rest_arr]
        mins_list: dict[int, list[list[float]]] = {}

        def within(r: int) -> list[list[float]]:
            got = mins_list.get(r)
            if got is None:
                while len(mins) <= r:
                    a = mins[-1]
                    b = a.copy()
                    b[1:, :] = np.minimum(b[1:, :], a[:-1, :])
                    b[:-1, :] = np.minimum(b[:-1, :], a[1:, :])
                    b[:, 1:] = np.minimum(b[:, 1:], a[:, :-1])
                    b[:, :-1] = np.minimum(b[:, :-1], a[:, 1:])
                    mins.append(b)
                got = mins_list[r] = mins[r].tolist()
            return got

        def bound(i: int, j: int, t: int) -> float:
            if t >= still:
                return float(rest[i][j])
            a = float(h0[i][j])
            r = -(-(still - t) // m)
            if a - w_max < m * r:  # it might end before the world stands still
                return a
            return max(a, m * r + within(r)[i][j])

        return bound

    def _neighbours(self, i: int, j: int) -> list[tuple[int, int, int, int]]:
        """Node ``(i, j)``'s wait and the moves the lattice allows from it to a node with a way to a goal,
        each as (0 for the wait else 1 + move, node reached, windows it costs): what does not change with
        time, found once per node instead of once per state."""
        m, nx, ny = MACRO_STEPS, len(self.h), len(self.h[0])
        here = [(0, i, j, m)]
        for k, (di, dj) in enumerate(MOVES):
            ni, nj = i + di, j + dj
            if not self.move_ok[k][i][j] or not (0 <= ni < nx and 0 <= nj < ny):
                continue
            if not self.node_ok[ni][nj] or self.h[ni][nj] == math.inf:
                continue
            here.append((k + 1, ni, nj, m + (UNEVEN_PENALTY if self.uneven[k][i][j] else 0)))
        return here


def _path(
    parent: dict[tuple[int, int, int], tuple[tuple[int, int, int], int, int]],
    start: tuple[int, int, int],
    end: tuple[int, int, int],
) -> list[tuple[int, int]]:
    """The (window, move) transitions from ``start`` to ``end`` (move -1: a wait); each parent link
    holds the window its transition starts at (the states past the others' ends are nodes alone)."""
    moves: list[tuple[int, int]] = []
    key = end
    while key != start:
        prev, mv, t = parent[key]
        moves.append((t, mv))
        key = prev
    moves.reverse()
    return moves


def _goal_clear(g: Goal, t: int, others: list[Timeline], margin_um: float, park: bool) -> bool:
    """The approach from the goal node is clear, and (``park``) so is staying there from then on."""
    if conflicts(Occupancy(t, t + g.windows, g.box, g.mask), others, margin_um) is not None:
        return False
    if not park:
        return True
    return conflicts(Occupancy(t + g.windows, UNBOUNDED, g.box, g.mask), others, margin_um) is None


def _occupancies(
    lat: Lattice, moves: list[tuple[int, int]], obj: tuple[float, float], tops: ArrayTops, grow_um: float, t0: int
) -> list[Occupancy]:
    """The swept occupancies of a leg's lattice moves, merging runs of waits."""
    out: list[Occupancy] = []
    i, j = lat.si, lat.sj
    for t, d in moves:
        a = box_of(lat.node(i, j), obj, grow_um)
        ma = tops.mask(box_of(lat.node(i, j), obj))
        if d >= 0:
            i, j = i + MOVES[d][0], j + MOVES[d][1]
            b = box_of(lat.node(i, j), obj, grow_um)
            occ = Occupancy(t, t + MACRO_STEPS, hull(a, b), ma | tops.mask(box_of(lat.node(i, j), obj)))
        else:
            occ = Occupancy(t, t + MACRO_STEPS, a, ma)
        if out and d < 0 and out[-1].box == occ.box and out[-1].t1 == t:
            out[-1] = Occupancy(out[-1].t0, occ.t1, occ.box, occ.mask)
        else:
            out.append(occ)
    return out

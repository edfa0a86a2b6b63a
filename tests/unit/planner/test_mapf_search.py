"""The multi-object search's shortcuts against plain reference computations on small grids.

Each fast path of :mod:`daqctl.planner._mapf` and :class:`~daqctl.planner.support.ArrayTops` is
compared with the straightforward computation it replaces: the support verdict by bit tables with the
array comparisons, the lattice's grid verdict with the point-by-point one, and the search's heuristic
(with the others at rest) with the true cost found by a brute-force space-time Dijkstra written here
on :func:`conflicts`, the pairwise check the plan's validity rests on.
"""

from __future__ import annotations

import heapq
import itertools
import random

import numpy as np
import pytest

from daqctl.planner._mapf import (
    MACRO_STEPS,
    MOVES,
    UNEVEN_PENALTY,
    Goal,
    Lattice,
    Occupancy,
    SearchCache,
    Timeline,
    _SpaceTime,
    box_of,
    build_lattice,
    carried_grid,
    carried_many,
    conflicts,
    goal_distances,
    hull,
    search,
)
from daqctl.planner.support import HULL_MARGIN_UM, MIN_SUPPORTS, ArrayTops
from daqctl.rig import Rig, load_rig, load_rig_text
from tests.conftest import RIGS

PLATE = (22_000.0, 22_000.0)
MARGIN = 1_000.0
GRID = (123.75, 123.75)  # daa-5x5's table grid is about this; any grid shows the point


@pytest.fixture(scope="module")
def rig_5x5() -> Rig:
    return load_rig(RIGS / "daa-5x5.toml")


@pytest.fixture(scope="module")
def tops(rig_5x5: Rig) -> ArrayTops:
    return ArrayTops.of(rig_5x5)


def _area(tops: ArrayTops) -> tuple[float, float, float, float]:
    c = tops.centres_um
    return (float(c[:, 0].min()), float(c[:, 1].min()), float(c[:, 0].max()), float(c[:, 1].max()))


def test_the_support_verdict_by_bits_is_the_array_one(tops: ArrayTops) -> None:
    rng = random.Random(7)
    c = tops.centres_um
    for _ in range(3000):
        obj = (rng.uniform(4_000, 40_000), rng.uniform(4_000, 40_000))
        if rng.random() < 0.3:  # on a top's edge exactly: the comparisons' equal case
            k = rng.randrange(len(c))
            p = (float(c[k, 0]) + obj[0] / 2 - tops.half_stroke_um, float(c[k, 1]) - obj[1] / 2 + tops.half_um[1])
        else:
            p = (rng.uniform(-5_000, 45_000), rng.uniform(-5_000, 45_000))
        box = (p[0] - obj[0] / 2, p[1] - obj[1] / 2, p[0] + obj[0] / 2, p[1] + obj[1] / 2)
        under = tops.under(box)
        carried = int(under.sum()) >= MIN_SUPPORTS and bool(
            tops.hull_depths_um(under, np.array([p]))[0] >= HULL_MARGIN_UM
        )
        assert tops.carried(p, obj) == carried
        assert tops.carriers(p, obj) == [tops.ids[k] for k in np.flatnonzero(under)]
        assert tops.mask(box) == sum(1 << int(k) for k in np.flatnonzero(tops.touched(box)))


def test_the_grid_support_verdict_is_the_point_by_point_one(tops: ArrayTops) -> None:
    gx = np.arange(-3_000.0, 45_000.0, 311.3)
    gy = np.arange(-2_000.0, 44_000.0, 997.1)
    for obj in (PLATE, (15_000.0, 25_000.0), (12_000.0, 3_000.0)):
        pts = np.stack(np.meshgrid(gx, gy, indexing="ij"), axis=-1).reshape(-1, 2)
        expected = carried_many(pts, obj, tops).reshape(gx.size, gy.size)
        got = carried_grid(gx, gy, obj, tops)
        assert got.any() or obj[1] < 19_800  # a 22 mm plate is carried somewhere: the check compares something
        assert np.array_equal(got, expected)


def _lattice(tops: ArrayTops, start: tuple[float, float]) -> Lattice:
    return build_lattice(start, _area(tops), (GRID[0] * 4, GRID[1] * 4), PLATE, tops, [])


def _dijkstra_alone(lat: Lattice, goals: list[Goal]) -> dict[tuple[int, int], float]:
    """The fewest windows from every node to a goal and through its approach, node by node (reference)."""
    nx, ny = lat.node_ok.shape
    dist: dict[tuple[int, int], float] = {}
    heap = [(float(g.windows), g.i, g.j) for g in goals]
    heapq.heapify(heap)
    while heap:
        d, i, j = heapq.heappop(heap)
        if (i, j) in dist:
            continue
        dist[(i, j)] = d
        for k, (di, dj) in enumerate(MOVES):  # predecessors: u + MOVES[k] = (i, j)
            ui, uj = i - di, j - dj
            if 0 <= ui < nx and 0 <= uj < ny and lat.move_ok[k, ui, uj] and lat.node_ok[i, j]:
                step = MACRO_STEPS + (UNEVEN_PENALTY if lat.uneven[k, ui, uj] else 0)
                heapq.heappush(heap, (d + step, ui, uj))
    return dist


def test_the_heuristic_alone_is_the_true_distance(tops: ArrayTops) -> None:
    lat = _lattice(tops, (4_950.0, 4_950.0))
    nx, ny = lat.node_ok.shape
    goals = [Goal(nx - 1, ny - 1, 3, (0, 0, 0, 0), 0), Goal(nx - 2, 0, 0, (0, 0, 0, 0), 0)]
    ref = _dijkstra_alone(lat, goals)
    got = goal_distances(lat, goals)
    assert len(ref) > nx * ny // 2  # most nodes have a way: a comparison of something
    for i in range(nx):
        for j in range(ny):
            assert got[i, j] == ref.get((i, j), np.inf)


def _true_costs(
    lat: Lattice, tops: ArrayTops, goal: Goal, others: list[Timeline], t_end: int
) -> dict[tuple[int, int, int], float]:
    """Brute force: the least cost from every state (node, window) to ``goal`` parked for ever, among
    ``others``, each transition checked with :func:`conflicts` (the reference test), by a backward
    Dijkstra over every state up to ``t_end``; past it the others rest and a state is its node."""
    nx, ny = lat.node_ok.shape
    m = MACRO_STEPS

    def occ(i: int, j: int, k: int, t: int) -> Occupancy:
        a = box_of(lat.node(i, j), PLATE, 50.0)
        ma = tops.mask(box_of(lat.node(i, j), PLATE))
        if k < 0:
            return Occupancy(t, t + m, a, ma)
        ni, nj = i + MOVES[k][0], j + MOVES[k][1]
        b = box_of(lat.node(ni, nj), PLATE, 50.0)
        return Occupancy(t, t + m, hull(a, b), ma | tops.mask(box_of(lat.node(ni, nj), PLATE)))

    def goal_ok(t: int) -> bool:
        return (
            conflicts(Occupancy(t, t + goal.windows, goal.box, goal.mask), others, MARGIN) is None
            and conflicts(Occupancy(t + goal.windows, 1 << 60, goal.box, goal.mask), others, MARGIN) is None
        )

    times = list(range(0, t_end + 1, m))
    cost: dict[tuple[int, int, int], float] = {}
    # at t_end the world rests: a static Dijkstra over nodes
    heap: list[tuple[float, int, int]] = []
    if goal_ok(t_end):
        heap.append((float(goal.windows), goal.i, goal.j))
    rest: dict[tuple[int, int], float] = {}
    while heap:
        d, i, j = heapq.heappop(heap)
        if (i, j) in rest:
            continue
        rest[(i, j)] = d
        for k, (di, dj) in enumerate(MOVES):
            ui, uj = i - di, j - dj
            if not (0 <= ui < nx and 0 <= uj < ny) or not lat.move_ok[k, ui, uj] or not lat.node_ok[i, j]:
                continue
            if conflicts(occ(ui, uj, k, t_end), others, MARGIN) is None:
                heapq.heappush(heap, (d + m + (UNEVEN_PENALTY if lat.uneven[k, ui, uj] else 0), ui, uj))
    for i in range(nx):
        for j in range(ny):
            cost[(i, j, t_end)] = rest.get((i, j), np.inf)
    for t in reversed(times[:-1]):  # earlier windows: the best of waiting, moving, or ending here
        for i in range(nx):
            for j in range(ny):
                best = float(goal.windows) if (i, j) == (goal.i, goal.j) and goal_ok(t) else np.inf
                if conflicts(occ(i, j, -1, t), others, MARGIN) is None:
                    best = min(best, m + cost[(i, j, t + m)])
                for k, (di, dj) in enumerate(MOVES):
                    ni, nj = i + di, j + dj
                    if not (0 <= ni < nx and 0 <= nj < ny) or not lat.move_ok[k, i, j] or not lat.node_ok[ni, nj]:
                        continue
                    if conflicts(occ(i, j, k, t), others, MARGIN) is None:
                        step = m + (UNEVEN_PENALTY if lat.uneven[k, i, j] else 0)
                        best = min(best, step + cost[(ni, nj, t + m)])
                cost[(i, j, t)] = best
    return cost


def _array_rig(n: int) -> Rig:
    """An n × n array of daa-2x2's EDAs at 9.9 mm, every coil on its own channel of one card."""
    chans = [f"ao{k}" for k in range(2 * n * n)]
    lines = [f'name = "daa-{n}x{n}-test"', "[daq]", f"channels = [{', '.join(repr(c) for c in chans)}]"]
    lines = [line.replace("'", '"') for line in lines]
    lines += ["[array]", "pitch_mm = 9.9"]
    for r in range(n):
        for c in range(n):
            at = f"position_mm = [{9.9 * c:.4f}, {9.9 * r:.4f}]"
            lines += ["[[array.actuators]]", f'id = "A{r * n + c + 1}"', at]
    for ch in chans:
        lines += ["[[converters]]", f'channel = "{ch}"']
    for a in range(1, n * n + 1):
        for axis, off in (("x", 0), ("y", 1)):
            lines += ["[[coils]]", f'name = "A{a}.{axis}"', f'channel = "{chans[2 * (a - 1) + off]}"']
    return load_rig_text("\n".join(lines), "<test>")


def test_the_heuristic_among_others_at_rest_never_exceeds_the_true_cost() -> None:
    """Another plate comes down into the middle of the way and rests there: the bound for the world at
    rest raises the heuristic (the way round is longer) but never above the brute-force true cost of
    any state, and the search finds that true cost."""
    tops = ArrayTops.of(_array_rig(7))
    lat = _lattice(tops, (4_950.0, 29_700.0))
    gi = lat.node_ok.shape[0] - 1  # the far right, clear of where the other rests
    goal_node = lat.node(gi, lat.sj)
    goal = Goal(gi, lat.sj, 0, box_of(goal_node, PLATE, 50.0), tops.mask(box_of(goal_node, PLATE)))
    other = Timeline("other")
    t = 0
    path = [(29_700.0, 54_450.0 - k * 2_250.0) for k in range(12)]
    for a, b in itertools.pairwise(path):
        occ_box = hull(box_of(a, PLATE, 50.0), box_of(b, PLATE, 50.0))
        other.segments.append(Occupancy(t, t + 16, occ_box, tops.mask(box_of(a, PLATE)) | tops.mask(box_of(b, PLATE))))
        t += 16
    other.parked = Occupancy(t, 1 << 60, box_of(path[-1], PLATE, 50.0), tops.mask(box_of(path[-1], PLATE)))
    t_end = (other.end // MACRO_STEPS + 1) * MACRO_STEPS
    true = _true_costs(lat, tops, goal, [other], t_end)
    st = _SpaceTime(lat, PLATE, tops, [other], [], MARGIN, 50.0, [goal], SearchCache())
    bound = st._still_bounds(other.end, True)
    raised = 0
    for (i, j, tt), c in true.items():
        h = bound(i, j, tt)
        assert h <= c + 1e-9, (i, j, tt, h, c)
        raised += h > st.h[i][j]
    assert raised > 0  # the bound does raise the heuristic somewhere: it is tested, not idle
    # the other in the way costs a detour or a wait, and there is a way
    assert st.h[lat.si][lat.sj] < true[(lat.si, lat.sj, 0)] < np.inf
    found, _n, _occ = search(lat, 0, [goal], PLATE, tops, [other], MARGIN, park=True, grow_um=50.0)
    assert found is not None
    i, j, cost = lat.si, lat.sj, 0.0
    for _t, d in found.moves:  # its cost as the brute force counts it: windows plus the uneven-load penalties
        cost += MACRO_STEPS
        if d >= 0:
            cost += UNEVEN_PENALTY if lat.uneven[d, i, j] else 0
            i, j = i + MOVES[d][0], j + MOVES[d][1]
    assert (i, j) == (goal.i, goal.j)
    assert cost + goal.windows == true[(lat.si, lat.sj, 0)]

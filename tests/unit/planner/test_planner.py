"""The planner on its own (no simulator): step tables, the inverse model, A*, obstacles, refusals."""

from __future__ import annotations

import itertools
import math
import random

import networkx as nx
import numpy as np
import pytest

from daqctl.errors import JsonInputError, PlanningError
from daqctl.planner import Planner, Workspace, parse_step_table, parse_trajectory, parse_trajectory_json
from daqctl.planner.astar import astar_grid
from daqctl.rig.config import Rig
from daqctl.sequences.document import parse_sequence

# A lab's measured table ([DAA2x2] Fig. 9 style, 1 A holding): no "side" column, symmetric
# in + and -, with a row that did not move (the threshold), a cross (straightness) column.
MEASURED = """\
# source: measured on the lab's 2x2 DAA, camera 0.694 um/px, 20 repetitions a point
# return_a: 7
# pulse_ms: 20
axis,direction,holding_a,driving_a,step_um,spread_um,cross_um
x,+,1,2.0,0,,0
x,+,1,2.5,189,30,0.5
x,+,1,3.0,100,4,1.5
x,+,1,3.5,70,3,1.0
x,+,1,4.0,50,2,0.5
x,+,1,5.0,30,1,0.25
x,+,1,6.0,26.86,1,0.2
x,-,1,2.0,0,,0
x,-,1,2.5,189,30,-0.5
x,-,1,3.0,100,4,-1.5
x,-,1,3.5,70,3,-1.0
x,-,1,4.0,50,2,-0.5
x,-,1,5.0,30,1,-0.25
x,-,1,6.0,26.86,1,-0.2
y,+,1,2.0,0,,0
y,+,1,2.75,177,30,0
y,+,1,3.25,120,5,2.0
y,+,1,3.75,80,3,1.0
y,+,1,4.5,45,2,0.5
y,+,1,6.0,26.29,1,0.3
y,-,1,2.0,0,,0
y,-,1,2.75,177,30,0
y,-,1,3.25,120,5,-2.0
y,-,1,3.75,80,3,-1.0
y,-,1,4.5,45,2,-0.5
y,-,1,6.0,26.29,1,-0.3
"""

START = (4950.0, 4950.0)


@pytest.fixture(scope="module")
def measured() -> Planner:
    from daqctl.rig.config import load_rig
    from tests.conftest import RIGS

    return Planner(parse_step_table(MEASURED, "measured.csv"), load_rig(RIGS / "daa-2x2.toml"))


def _rows(axis: str, direction: str) -> list[tuple[float, float, float]]:
    """(driving_a, step_um, cross_um) of one curve of MEASURED, by current: read independently of the planner."""
    out = []
    for line in MEASURED.splitlines():
        f = line.split(",")
        if len(f) == 7 and f[0] == axis and f[1] == direction:
            out.append((float(f[3]), float(f[4]), float(f[6])))
    return sorted(out)


# ---- the step table -----------------------------------------------------------------------------


def test_measured_table_is_used_exactly_as_given(measured: Planner) -> None:
    """Grid steps are table rows (current and step); a correction's current is the linear interpolation
    between the two rows around its length; predicted positions add exactly those values."""
    traj = parse_trajectory({"start_um": list(START), "targets_um": [[START[0] + 260, START[1]]]})
    plan = measured.plan(traj)
    # reliable: ≥ 0.5 A above the first current that moved (2.5 A), spread ≤ 15 %: the largest is 100 µm at 3 A
    assert plan.grid_um[0] == 100.0
    grid = [s for s in plan.steps if s.kind == "grid"]
    corr = [s for s in plan.steps if s.kind == "correction"]
    assert len(grid) == 2 and len(corr) == 1
    for s in grid:
        assert (s.driving_a, s.expected_um) == (3.0, [100.0, 1.5])
    rows = [r for r in _rows("x", "+") if r[0] >= 3.0]  # the reliable part, where the step falls with I
    cur = [r[0] for r in rows]
    step = [r[1] for r in rows]
    cross = [r[2] for r in rows]
    # 60 µm lies between 70 µm (3.5 A) and 50 µm (4 A): 3.75 A, cross half-way too
    (c,) = corr
    want_i = float(np.interp(60.0, step[::-1], cur[::-1]))
    assert c.driving_a == pytest.approx(want_i, abs=1e-4) and want_i == pytest.approx(3.75)
    assert c.expected_um[0] == pytest.approx(60.0)
    assert c.expected_um[1] == pytest.approx(float(np.interp(want_i, cur, cross)))
    # positions: start + Σ expected, nothing else
    acc = np.array(START)
    for s, p in zip(plan.steps, plan.predicted_um[1:], strict=True):
        acc = acc + np.array(s.expected_um)
        assert p == pytest.approx(list(acc))
    # energy: t·n·(I_d² + I_h² + I_r²) per step plus t·I_r² per repositioned MPM, 20 ms, 4 EDAs
    want_e = sum(0.02 * 4 * (s.driving_a**2 + 1.0 + 49.0) + 0.02 * 49.0 * s.repositioned for s in plan.steps)
    assert plan.energy.total_a2s == pytest.approx(want_e, rel=1e-6)
    # the core sequence document: valid, the same steps in order (equal ones merged into a repeat)
    seq = parse_sequence(plan.sequence)
    flat = [(i.axis, i.direction, i.driving_a) for i in seq.items for _ in range(i.repeat)]  # type: ignore[union-attr]
    assert flat == [(s.axis, s.direction, s.driving_a) for s in plan.steps]
    assert seq.pulse_ms == 20


def test_exact_row_length_takes_that_rows_current(measured: Planner) -> None:
    traj = parse_trajectory({"start_um": list(START), "targets_um": [[START[0], START[1] - 165]]})
    plan = measured.plan(traj)
    corr = [s for s in plan.steps if s.kind == "correction"]
    assert plan.grid_um[1] == 120.0
    assert [(s.axis, s.direction, s.driving_a, s.expected_um[1]) for s in corr] == [("y", "-", 4.5, -45.0)]


@pytest.mark.parametrize(
    ("text", "where", "what"),
    [
        ("axis,direction,holding_a,driving_a,step_um,colour\nx,+,1,3,100,red\n", ":1", "unknown column 'colour'"),
        ("axis,direction,holding_a,driving_a\nx,+,1,3\n", ":1", "missing column 'step_um'"),
        ("axis,direction,holding_a,driving_a,step_um\nx,+,1,3,100\nx,+,1,3,90\n", ":3", "a second row for x+"),
        ("axis,direction,holding_a,driving_a,step_um\nx,+,1,3,nan\n", ":2", "not a finite number"),
        ("axis,direction,holding_a,driving_a,step_um\nx,+,1,3,-100\n", ":2", "below 0"),
        ("axis,direction,holding_a,driving_a,step_um\nz,+,1,3,100\n", ":2", "not x or y"),
        ("# return current: 5\naxis,direction,holding_a,driving_a,step_um\nx,+,1,3,100\n", ":1", "unknown provenance"),
        ("axis,direction,holding_a,driving_a,step_um,step_um\nx,+,1,3,1,2\n", ":1", "twice"),
    ],
)
def test_bad_tables_are_refused_located(text: str, where: str, what: str) -> None:
    with pytest.raises(PlanningError) as e:
        parse_step_table(text, "t.csv")
    assert any(p.loc == f"t.csv{where}" and what in p.message for p in e.value.problems), e.value.problems


def test_table_round_trips_through_csv(measured: Planner) -> None:
    t = measured.table
    again = parse_step_table(t.to_csv(), "again.csv")
    assert again.rows == t.rows and again.return_a == 7.0 and again.meta["source"].startswith("measured")


# ---- the trajectory document -------------------------------------------------------------------


@pytest.mark.parametrize(
    ("doc", "loc"),
    [
        ({"targets_um": [["1", 2]]}, "targets_um[0][0]"),
        ({"targets_um": [[1, 2]], "holding_a": True}, "holding_a"),
        ({"targets_um": [[1, 2]], "speed": 3}, "speed"),
        ({"targets_um": [[1, 2]], "obstacles": [{"rect_um": [1, 0, 0, 1]}]}, "obstacles[0]"),
        ({"targets_um": [[1, 2]], "obstacles": [{"rect_um": [0, 0, 1, 1], "circle_um": [0, 0, 1]}]}, "obstacles[0]"),
        ({"targets_um": []}, "targets_um"),
    ],
)
def test_bad_trajectories_are_refused_located(doc: dict[str, object], loc: str) -> None:
    with pytest.raises(PlanningError) as e:
        parse_trajectory(doc)
    assert [p.loc for p in e.value.problems] == [loc]


def test_trajectory_json_reads_one_way_only() -> None:
    with pytest.raises(JsonInputError, match="appears twice"):
        parse_trajectory_json('{"targets_um": [[1, 2]], "targets_um": [[3, 4]]}')
    with pytest.raises(JsonInputError, match="NaN"):
        parse_trajectory_json('{"targets_um": [[NaN, 2]]}')


# ---- obstacles ------------------------------------------------------------------------------------

BIG = Workspace((0.0, 0.0, 20000.0, 20000.0), (1000.0, 1000.0))


def _clearance_um(c: tuple[float, float], obstacle: dict[str, list[float]], obj: tuple[float, float]) -> float:
    """Distance from the object's footprint centred at ``c`` to the obstacle (rectangle-rectangle or
    circle-rectangle distance), written apart from the planner's Minkowski sums on purpose."""
    hw, hh = obj[0] / 2, obj[1] / 2
    if "rect_um" in obstacle:
        x0, y0, x1, y1 = obstacle["rect_um"]
        dx = max(0.0, abs(c[0] - (x0 + x1) / 2) - (hw + (x1 - x0) / 2))
        dy = max(0.0, abs(c[1] - (y0 + y1) / 2) - (hh + (y1 - y0) / 2))
        return math.hypot(dx, dy)
    cx, cy, r = obstacle["circle_um"]
    dx = max(0.0, abs(cx - c[0]) - hw)
    dy = max(0.0, abs(cy - c[1]) - hh)
    return math.hypot(dx, dy) - r


def _min_clearance(points: list[list[float]], obstacle: dict[str, list[float]], obj: tuple[float, float]) -> float:
    """Least clearance along every straight move between consecutive points (sampled every ≤ 1 µm)."""
    best = math.inf
    for p, q in itertools.pairwise(points):
        n = max(2, math.ceil(math.dist(p, q)))
        for t in np.linspace(0.0, 1.0, n + 1):
            c = (p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1]))
            best = min(best, _clearance_um(c, obstacle, obj))
    return best


@pytest.mark.parametrize(
    "obstacle",
    [{"rect_um": [7000.0, 2000.0, 8000.0, 12000.0]}, {"circle_um": [7500.0, 5200.0, 1500.0]}],
    ids=["rectangle", "circle"],
)
def test_path_around_an_obstacle_never_enters_it_along_any_step(measured: Planner, obstacle: dict) -> None:
    start, target = (3000.0, 5000.0), (12000.0, 5400.0)
    margin = 500.0
    traj = parse_trajectory(
        {
            "start_um": list(start),
            "targets_um": [list(target)],
            "obstacles": [obstacle],
            "safety_margin_um": margin,
            "object_um": [1000, 1000],
        }
    )
    plan = measured.plan(traj, workspace=BIG)
    # the straight line would hit it: the detour is real
    assert _min_clearance([list(start), list(target)], obstacle, (1000, 1000)) < margin
    clearance = _min_clearance(plan.predicted_um, obstacle, (1000, 1000))
    assert clearance >= margin - 1e-6, f"the planned path comes {clearance:.1f} µm from the obstacle"
    assert plan.predicted_um[-1] == pytest.approx(
        list(target), abs=measured.model(1.0).curves[("x", "+", "-")].min_step_um
    )
    # the page's shape: the inflated outline holds no planned point
    (infl,) = plan.inflated_obstacles
    assert infl.corner_radius_um == pytest.approx(margin + obstacle.get("circle_um", [0, 0, 0])[2])


def test_moves_are_checked_along_the_way_not_only_where_they_land(measured: Planner) -> None:
    """A wall thinner than one grid step between two free nodes still blocks the move across it."""
    wall = {"rect_um": [5030.0, 0.0, 5040.0, 15000.0]}  # 10 µm thick; x grid step 100 µm
    traj = parse_trajectory(
        {
            "start_um": [3000, 5000],
            "targets_um": [[7000, 5000]],
            "obstacles": [wall],
            "safety_margin_um": 0,
            "object_um": [0, 0],
        }
    )
    plan = measured.plan(traj, workspace=BIG)
    assert _min_clearance(plan.predicted_um, wall, (0, 0)) > 0
    assert max(p[1] for p in plan.predicted_um) > 15000.0  # it went round the end of the wall


# ---- refusals that name the target and the obstacle ----------------------------------------------


def test_target_inside_an_inflated_obstacle_is_refused_by_name(measured: Planner) -> None:
    traj = parse_trajectory(
        {
            "start_um": list(START),
            "targets_um": [[5000, 5000], [6400, 5000]],
            "obstacles": [{"rect_um": [7000, 0, 8000, 9000], "name": "gripper"}],
            "object_um": [1000, 1000],
        }
    )
    with pytest.raises(PlanningError) as e:
        measured.plan(traj, workspace=BIG)
    (p,) = e.value.problems
    assert p.loc == "targets_um[1]"
    assert "target 1 (6400, 5000) µm" in p.message and "obstacles[0] 'gripper'" in p.message


def test_walled_off_target_is_refused_naming_the_wall(measured: Planner) -> None:
    ws = Workspace((0.0, 0.0, 10000.0, 10000.0), (0.0, 0.0))
    traj = parse_trajectory(
        {
            "start_um": [2000, 5000],
            "targets_um": [[8000, 5000]],
            "obstacles": [{"circle_um": [200, 200, 100]}, {"rect_um": [4000, -100, 4500, 10100], "name": "wall"}],
            "safety_margin_um": 100,
            "object_um": [0, 0],
        }
    )
    with pytest.raises(PlanningError) as e:
        measured.plan(traj, workspace=ws)
    (p,) = e.value.problems
    assert p.loc == "targets_um[0]" and "(8000, 5000)" in p.message
    assert "obstacles[1] 'wall'" in p.message and "obstacles[0]" not in p.message


def test_target_outside_the_reach_is_refused(measured: Planner) -> None:
    traj = parse_trajectory({"start_um": list(START), "targets_um": [[START[0] + 6000, START[1]]]})
    with pytest.raises(PlanningError, match=r"targets_um\[0\].*outside the reachable area"):
        measured.plan(traj)


def test_no_rows_at_the_holding_current(measured: Planner) -> None:
    traj = parse_trajectory({"start_um": list(START), "targets_um": [list(START)], "holding_a": 0.5})
    with pytest.raises(PlanningError, match=r"no rows for a holding current of 0\.5 A"):
        measured.plan(traj)


def test_reversals_are_costed_with_their_repositioning(rig_2x2: Rig, measured: Planner) -> None:
    """From the rig's corners (x-y-), a -x step first repositions all four MPMs: the plan says so."""
    traj = parse_trajectory({"start_um": list(START), "targets_um": [[START[0] - 200, START[1]]]})
    plan = measured.plan(traj, corners=rig_2x2.initial_corners())
    assert [s.repositioned for s in plan.steps] == [4, 0]
    plan = measured.plan(traj, corners={a: "x+y-" for a in rig_2x2.actuator_ids})
    assert [s.repositioned for s in plan.steps] == [0, 0]


# ---- the A* kernel against networkx on the same state graph -------------------------------------


def _networkx_cost(
    nxn: int,
    nyn: int,
    bh: np.ndarray,
    bv: np.ndarray,
    start: tuple[int, int, int],
    cost: np.ndarray,
    rep: np.ndarray,
    goals: list[tuple[int, int]],
    terminal: np.ndarray,
) -> float:
    g = nx.DiGraph()
    moves = [(1, 0), (-1, 0), (0, 1), (0, -1)]
    for j in range(nyn):
        for i in range(nxn):
            for side in range(4):
                for d, (di, dj) in enumerate(moves):
                    ni, nj = i + di, j + dj
                    if not (0 <= ni < nxn and 0 <= nj < nyn):
                        continue
                    if (
                        (d == 0 and bh[j, i])
                        or (d == 1 and bh[j, ni])
                        or (d == 2 and bv[j, i])
                        or (d == 3 and bv[nj, i])
                    ):
                        continue
                    want = 0 if d % 2 == 0 else 1
                    cur, wall = (side // 2, side % 2) if d < 2 else (side % 2, side // 2)
                    nside = want * 2 + wall if d < 2 else wall * 2 + want
                    w = cost[d, wall] + (rep[d] if cur != want else 0)
                    g.add_edge((i, j, side), (ni, nj, nside), weight=int(w))
    for k, (gi, gj) in enumerate(goals):
        for side in range(4):
            if terminal[k, side] >= 0:
                g.add_edge((gi, gj, side), "sink", weight=int(terminal[k, side]))
    if start not in g or "sink" not in g:
        return math.inf
    try:
        return float(nx.dijkstra_path_length(g, start, "sink"))
    except nx.NetworkXNoPath:
        return math.inf


def test_astar_kernel_finds_the_cheapest_path_networkx_finds() -> None:
    rnd = random.Random(11)
    for _case in range(40):
        nxn, nyn = rnd.randint(2, 14), rnd.randint(2, 12)
        bh = (np.array([[rnd.random() < 0.25 for _ in range(nxn - 1)] for _ in range(nyn)])).astype(np.uint8)
        bv = (np.array([[rnd.random() < 0.25 for _ in range(nxn)] for _ in range(nyn - 1)])).astype(np.uint8)
        cost = np.array([[rnd.randint(1, 9) << 4, rnd.randint(1, 9) << 4] for _ in range(4)], dtype=np.int64)
        if _case % 2:  # equal on both walls: the kernel's dominance pruning is on, and must stay exact
            cost[:, 1] = cost[:, 0]
        rep = np.array([rnd.randint(0, 12) << 4 for _ in range(4)], dtype=np.int64)
        si, sj, ss = rnd.randrange(nxn), rnd.randrange(nyn), rnd.randrange(4)
        goals = sorted({(rnd.randrange(nxn), rnd.randrange(nyn)) for _ in range(rnd.randint(1, 4))})
        terminal = np.array([[rnd.choice([-1, 0, 16, 48, 80]) for _ in range(4)] for _ in goals], dtype=np.int64)
        visited = np.zeros((nyn, nxn), dtype=np.uint8)
        moves, goal, _ = astar_grid(
            nxn, nyn, bh, bv, si, sj, ss, cost, rep, np.array(goals, dtype=np.int64), terminal, visited
        )
        want = _networkx_cost(nxn, nyn, bh, bv, (si, sj, ss), cost, rep, goals, terminal)
        if math.isinf(want):
            assert goal < 0
            continue
        assert goal >= 0
        # replay the moves: legal, and their cost plus the goal's terminal is networkx's optimum
        i, j, side, total = si, sj, ss, 0
        for d in moves:
            di, dj = [(1, 0), (-1, 0), (0, 1), (0, -1)][d]
            ni, nj = i + di, j + dj
            assert not (
                (d == 0 and bh[j, i]) or (d == 1 and bh[j, ni]) or (d == 2 and bv[j, i]) or (d == 3 and bv[nj, i])
            )
            want_side = 0 if d % 2 == 0 else 1
            cur, wall = (side // 2, side % 2) if d < 2 else (side % 2, side // 2)
            total += int(cost[d, wall] + (rep[d] if cur != want_side else 0))
            side = want_side * 2 + wall if d < 2 else wall * 2 + want_side
            i, j = ni, nj
        assert (i, j) == goals[goal]
        assert terminal[goal, side] >= 0
        assert total + int(terminal[goal, side]) == want

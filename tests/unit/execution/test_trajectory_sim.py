"""Trajectories played on the simulator: the paper's rectangle, an obstacle, the closed loop, a table scan."""

from __future__ import annotations

import math

import pytest

from daqctl.backends import build_simulator
from daqctl.execution.executor import TrajectoryExecutor, sim_camera, sim_rig_starting_at
from daqctl.execution.step_tables import ScanPlan, measure_step_table
from daqctl.models import SequenceSummary
from daqctl.planner import Planner, StepTable, parse_trajectory, plate_start_um
from daqctl.planner.table import resolve_step_table
from daqctl.rig.config import Rig
from tests.conftest import RIGS
from tests.unit.planner.test_planner import _min_clearance

PAPER_RMSE_UM = 19.8  # [DAA2x2] §5.4: the rectangle's four step types, 8 open-loop runs
PAPER_FINAL_UM = (-12.56, -15.52)


@pytest.fixture(scope="module")
def shipped_table(rig_2x2: Rig) -> StepTable:
    """The step table daa-2x2 names (deploy/rigs/daa-2x2.steps.csv), as shipped."""
    return resolve_step_table(rig_2x2, RIGS / "daa-2x2.toml")


def _play(rig: Rig, table: StepTable, doc: dict, *, plan_rig: Rig | None = None) -> SequenceSummary:
    """Plan on ``plan_rig`` (default ``rig``) with ``table``; play on ``rig``'s simulator, its plate at the start."""
    traj = parse_trajectory(doc)
    assert traj.start_um is not None
    sim = sim_rig_starting_at(rig, traj.start_um)
    controller = build_simulator(sim)
    with controller:
        ex = TrajectoryExecutor(controller, Planner(table, plan_rig or rig), source=sim_camera(controller))
        return ex.run(traj)


def test_daa2x2_rectangle_open_loop(rig_2x2: Rig, shipped_table: StepTable) -> None:
    """(0,0) → (0,−259) → (296,−259) → (296,0) → (0,0) µm with 1 A holding: final error under 20 µm per axis."""
    x0, y0 = plate_start_um(rig_2x2)
    rect = [(0, -259), (296, -259), (296, 0), (0, 0)]
    doc = {"start_um": [x0, y0], "targets_um": [[x0 + dx, y0 + dy] for dx, dy in rect], "holding_a": 1.0}
    s = _play(rig_2x2, shipped_table, doc)
    t = s.trajectory
    assert t is not None and s.outcome == "completed"
    assert t.final_error_um is not None and t.step_end_rmse_um is not None
    ex, ey = t.final_error_um
    rx, ry = t.step_end_rmse_um
    print(
        f"\nrectangle, open loop, {t.steps} steps: final error ({ex:.1f}, {ey:.1f}) µm "
        f"(paper {PAPER_FINAL_UM}); step-end RMSE x {rx:.1f} µm, y {ry:.1f} µm, "
        f"overall {math.hypot(rx, ry) / math.sqrt(2):.1f} µm (paper: {PAPER_RMSE_UM} µm)"
    )
    assert abs(ex) < 20.0 and abs(ey) < 20.0
    # the paper's shape: grid steps plus correction steps, every one a step of 1 A holding
    assert t.steps == s.step_count >= 8
    assert s.plate is not None and len(s.plate.steps_um) == t.steps


def test_executed_path_keeps_clear_of_the_obstacle(rig_2x2: Rig, shipped_table: StepTable) -> None:
    """Past a screw by the plate's corner, closed loop; every simulated step checked. The *plan* never
    enters the inflated obstacle (test_planner checks that along every step); the plate drifts from
    its plan between two camera readings, into the safety margin at most — what the margin is for."""
    obstacle = {"circle_um": [15500, 16500, 300], "name": "screw"}
    doc = {
        "start_um": [3000, 8000],
        "targets_um": [[8000, 3000]],
        "obstacles": [obstacle],
        "safety_margin_um": 500,
        "holding_a": 1.0,
        "replan_every_steps": 6,
    }
    s = _play(rig_2x2, shipped_table, doc)
    t = s.trajectory
    assert t is not None and t.final_error_um is not None
    plate = (22000.0, 22000.0)  # the rig's conveyed object
    # the straight line would have crossed it (margin and all)
    assert _min_clearance([[3000, 8000], [8000, 3000]], obstacle, plate) < 500.0
    pts = [p for p in t.measured_um if p is not None]
    assert len(pts) == t.steps + 1  # every step measured (the simulated plate)
    clearance = _min_clearance(pts, obstacle, plate)
    print(
        f"\nobstacle: the simulated plate kept {clearance:.0f} µm from the screw (margin 500 µm); "
        f"final error {t.final_error_um}"
    )
    assert clearance > 0.5 * 500.0  # never touched the screw; less than half the margin used by drift
    assert max(abs(e) for e in t.final_error_um) < 20.0


def test_closed_loop_beats_open_loop_on_an_imperfect_copy(rig_2x2: Rig, shipped_table: StepTable) -> None:
    """6 mm, the table of daa-2x2 as shipped, played on a copy with a 5 mrad tilt and 10 % friction
    spread between actuators (the table knows neither)."""
    ph = rig_2x2.physics
    assert ph is not None
    imperfect = rig_2x2.model_copy(
        update={
            "physics": ph.model_copy(
                update={
                    "plate": ph.plate.model_copy(update={"tilt_mrad": (5.0, 0.0)}),
                    "friction": ph.friction.model_copy(update={"spread": 0.1}),
                }
            )
        }
    )
    doc = {"start_um": [3000, 4000], "targets_um": [[7000, 4000], [7000, 6000]], "holding_a": 1.0}
    open_loop = _play(imperfect, shipped_table, doc, plan_rig=rig_2x2).trajectory
    closed = _play(imperfect, shipped_table, {**doc, "replan_every_steps": 5}, plan_rig=rig_2x2).trajectory
    assert open_loop is not None and closed is not None
    assert open_loop.final_error_um is not None and closed.final_error_um is not None
    e_open = math.hypot(*open_loop.final_error_um)
    e_closed = math.hypot(*closed.final_error_um)
    model = Planner(shipped_table, rig_2x2).model(1.0)
    smallest = {a: min(c.min_step_um for k, c in model.curves.items() if k[0] == a) for a in ("x", "y")}
    noise = ph.camera.noise_um
    print(
        f"\n6 mm on an imperfect copy: open loop final error ({open_loop.final_error_um[0]:.1f}, "
        f"{open_loop.final_error_um[1]:.1f}) µm = {e_open:.1f} µm; closed loop (re-plan every 5 steps, "
        f"{closed.replans} re-plans) ({closed.final_error_um[0]:.1f}, {closed.final_error_um[1]:.1f}) µm = "
        f"{e_closed:.1f} µm; bound per axis: camera noise {noise} µm + smallest step "
        f"x {smallest['x']:.1f} / y {smallest['y']:.1f} µm"
    )
    assert e_closed < e_open
    for k, axis in enumerate("xy"):
        assert abs(closed.final_error_um[k]) <= noise + smallest[axis]
    assert closed.replans >= 5 and len(closed.camera_um) >= closed.replans


def test_step_table_scan_on_the_simulator_feeds_the_planner(rig_2x2: Rig) -> None:
    """A small scan: rows per direction and wall, the plate brought back, and a plan that uses them."""
    controller = build_simulator(rig_2x2)
    seen: list[tuple[int, int]] = []
    with controller:
        table = measure_step_table(
            controller,
            ScanPlan(holdings_a=(1.0,), currents_a=(2.0, 3.0, 4.0, 6.0), refine_levels=1, repeat=2),
            meta={"source": "test scan"},
            progress=lambda d, t: seen.append((d, t)),
        )
        x, y, _ = controller.plant.plate_pose()  # type: ignore[union-attr]
    assert seen[-1][0] == seen[-1][1] > 8  # 4 currents × 2 axes, and some half-way between (the steep part)
    rows = {(r.axis, r.direction, r.side, r.driving_a): r for r in table.rows}
    assert rows[("x", "+", "-", 2.0)].step_um == 0.0  # below the threshold with 1 A holding ([DAA2x2]: 2.5 A)
    assert 40 < rows[("x", "+", "-", 3.0)].step_um < 120
    assert rows[("y", "-", "+", 6.0)].step_um < rows[("y", "-", "+", 3.0)].step_um  # falls as I grows (Fig. 9)
    assert math.hypot(x, y) < 1000.0  # never walked off
    x0, y0 = plate_start_um(rig_2x2)
    plan = Planner(table, rig_2x2).plan(
        parse_trajectory({"start_um": [x0, y0], "targets_um": [[x0 + 150, y0]], "holding_a": 1.0})
    )
    assert plan.step_count >= 2 and plan.table.source == "test scan"


def test_unknown_corners_are_homed_first(rig_2x2: Rig, shipped_table: StepTable) -> None:
    """After a crash the corners are unknown: the plan's sequence homes every MPM, then steps."""
    x0, y0 = plate_start_um(rig_2x2)
    traj = parse_trajectory({"start_um": [x0, y0], "targets_um": [[x0 - 300, y0]], "holding_a": 1.0})
    controller = build_simulator(rig_2x2)
    with controller:
        controller.mark_corners_unknown()
        assert all("?" in c for c in controller.corners.values())
        ex = TrajectoryExecutor(controller, Planner(shipped_table, rig_2x2), source=sim_camera(controller))
        plan = ex.plan(traj)
        assert plan.home_corner == "x-y-" and plan.sequence is not None
        assert plan.sequence["items"][0] == {"type": "home", "corner": "x-y-", "return_a": 7.0}
        assert plan.steps[0].repositioned == 4  # -x from x-: every MPM repositioned after homing
        s = ex.run(traj)
    assert s.outcome == "completed" and s.trajectory is not None and s.trajectory.final_error_um is not None
    assert max(abs(e) for e in s.trajectory.final_error_um) < 20.0
    assert not any("?" in c for c in controller.corners.values())

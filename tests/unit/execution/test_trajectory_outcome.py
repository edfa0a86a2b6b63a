"""What a played trajectory or sequence says about itself: reached or off target, where it started
from, and a warning when the plate moved far less than its steps expect (the simulator's plate)."""

from __future__ import annotations

import pytest

from daqctl.backends import build_simulator
from daqctl.execution.executor import TrajectoryExecutor, sim_camera
from daqctl.execution.motion import expected_motion_um, step_um, weak_move_warning
from daqctl.planner import Planner, StepTable, parse_trajectory, plate_start_um
from daqctl.planner.table import resolve_step_table
from daqctl.rig.config import Rig
from daqctl.sequences.document import parse_sequence
from daqctl.service.trajectories import TrajectoryService, off_target_message
from tests.conftest import RIGS

RECT = [(0, -259), (296, -259), (296, 0), (0, 0)]


@pytest.fixture(scope="module")
def table(rig_2x2: Rig) -> StepTable:
    return resolve_step_table(rig_2x2, RIGS / "daa-2x2.toml")


def _steps(axis: str, direction: str, n: int) -> dict[str, object]:
    return {
        "items": [
            {"type": "step", "axis": axis, "direction": direction, "driving_a": 3, "holding_a": 1, "return_a": 7}
            | {"repeat": n}
        ]
    }


def test_a_run_that_ends_beyond_its_tolerance_is_off_target_not_completed(rig_2x2: Rig, table: StepTable) -> None:
    x0, y0 = plate_start_um(rig_2x2)
    targets = [[x0 + dx, y0 + dy] for dx, dy in RECT]
    controller = build_simulator(rig_2x2)
    with controller:
        ex = TrajectoryExecutor(controller, Planner(table, rig_2x2), source=sim_camera(controller))
        ok = ex.run(parse_trajectory({"targets_um": targets, "holding_a": 1.0}))
        assert ok.trajectory is not None and ok.trajectory.final_error_um is not None
        assert ok.outcome == "completed" and ok.trajectory.reached is True
        assert ok.trajectory.tolerance_um == 100.0  # the documented default
        err = max(abs(e) for e in ok.trajectory.final_error_um)
        assert 0.0 < err < 100.0
        # the same rectangle again from where the plate is now, with a tolerance below what it reaches
        tight = ex.run(parse_trajectory({"targets_um": targets, "holding_a": 1.0, "tolerance_um": err / 1000.0}))
    t = tight.trajectory
    assert t is not None and tight.outcome == "off_target" and t.reached is False
    message = off_target_message(t)
    assert "beyond its tolerance" in message and "replan_every_steps: 6" in message


def test_a_trajectory_starts_where_the_plate_is_not_where_its_document_says(rig_2x2: Rig, table: StepTable) -> None:
    """A document written when the plate was elsewhere: the plan starts from the simulator's camera."""
    controller = build_simulator(rig_2x2)
    with controller:
        controller.run(parse_sequence(_steps("x", "+", 6), "move it first"))
        camera = sim_camera(controller)
        assert camera is not None
        here = camera.read(after_s=0.0, timeout_s=0.0).position_um
        x0, y0 = plate_start_um(rig_2x2)
        assert here[0] - x0 > 200.0, "the plate should have moved"
        service = TrajectoryService(controller, Planner(table, rig_2x2))
        stale = {"start_um": [x0, y0], "targets_um": [[x0 + 100, y0]], "holding_a": 1.0}
        plan = service.plan(parse_trajectory({k: v for k, v in stale.items() if k != "start_um"}))
        assert abs(plan.start_um[0] - here[0]) < 30.0 and abs(plan.start_um[1] - here[1]) < 30.0
        assert service.plan(parse_trajectory(stale)).start_um == [x0, y0]  # a plan may ask "what if it were there"
        summary = service.run(parse_trajectory(stale))
    assert summary.trajectory is not None
    start = summary.trajectory.start_um
    assert abs(start[0] - here[0]) < 30.0, f"started from {start}, the plate was at {here}"
    assert summary.plate is not None and summary.plate.displacement_um[0] < 0.0  # back towards x0 + 100


def test_step_table_expectation_of_a_sequence(table: StepTable) -> None:
    one = step_um(table, "x", "+", 3.0, 1.0)
    assert one > 20.0
    assert step_um(table, "x", "+", 0.01, 1.0) == 0.0  # under the driving threshold
    seq = parse_sequence(
        {"items": [*_steps("x", "+", 4)["items"], {"type": "wait", "ms": 5}, *_steps("y", "-", 2)["items"]]}, "t"
    )  # type: ignore[list-item]
    (dx, dy), n = expected_motion_um(seq, table)
    assert n == 6 and dx == pytest.approx(4 * one) and dy == pytest.approx(-2 * step_um(table, "y", "-", 3.0, 1.0))
    assert weak_move_warning((dx, dy), (dx * 0.9, dy * 0.9), n, measured_by="t") is None
    warning = weak_move_warning((dx, dy), (0.0, 0.0), n, measured_by="simulated plate")
    assert warning is not None and "0 % of" in warning and "6 steps" in warning


def test_a_sequence_that_plays_with_the_plate_at_the_edge_warns(rig_2x2: Rig, table: StepTable) -> None:
    """80 +x steps take the plate to the edge of its reachable area; the −x steps after move it 0 µm."""
    controller = build_simulator(rig_2x2)
    with controller:
        service = TrajectoryService(controller, Planner(table, rig_2x2))
        out = parse_sequence(_steps("x", "+", 80), "out")
        far = service.check_motion(out, controller.run(out), service.position())
        assert far.warnings == [], far.warnings  # it moved: no warning
        back = parse_sequence(_steps("x", "-", 10), "back")
        stuck = service.check_motion(back, controller.run(back), service.position())
    assert stuck.plate is not None and abs(stuck.plate.displacement_um[0]) < 10.0
    (warning,) = stuck.warnings
    assert "weak move" in warning and "10 steps" in warning and "reachable area" in warning

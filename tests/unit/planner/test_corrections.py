"""Correction steps from where a grid path ends to the target: lengths, currents, obstacles."""

from __future__ import annotations

import pytest

from daqctl.planner import Planner, Workspace, parse_trajectory
from daqctl.planner._context import PlanContext
from daqctl.planner._corrections import axis_correction, corrections
from daqctl.planner._sides import Sides
from daqctl.planner.geometry import inflate

AREA = Workspace((0.0, 0.0, 20000.0, 20000.0), (0.0, 0.0))


def _context(planner: Planner, obstacles: list[dict[str, object]]) -> PlanContext:
    traj = parse_trajectory({"start_um": [0, 0], "targets_um": [[0, 0]], "obstacles": obstacles})
    return PlanContext.build(planner.model(1.0), AREA, inflate(list(traj.obstacles), (0.0, 0.0), 0.0), "energy")


def test_a_residual_within_the_table_is_one_step_of_that_length(lab_planner: Planner) -> None:
    model = lab_planner.model(1.0)
    (step,) = axis_correction("x", 60.0, model, "-") or []
    assert step.direction == "+" and step.step_um == pytest.approx(60.0)
    assert 3.0 < step.driving_a < 4.0  # between the rows for 70 µm (3.5 A) and 50 µm (4 A)


def test_a_residual_below_half_the_smallest_step_is_left(lab_planner: Planner) -> None:
    smin, _ = lab_planner.model(1.0).correction_range_um("x", "-", "-")
    assert axis_correction("x", -0.49 * smin, lab_planner.model(1.0), "-") == []


def test_a_residual_shorter_than_the_smallest_step_overshoots_then_comes_back(lab_planner: Planner) -> None:
    model = lab_planner.model(1.0)
    smin, _ = model.correction_range_um("y", "+", "-")
    fwd, back = axis_correction("y", 0.8 * smin, model, "-") or []
    assert (fwd.direction, back.direction) == ("+", "-")
    assert fwd.step_um - back.step_um == pytest.approx(0.8 * smin)


def test_a_residual_longer_than_one_step_takes_grid_steps_first(lab_planner: Planner) -> None:
    model = lab_planner.model(1.0)
    steps = axis_correction("x", 250.0, model, "-") or []
    grid = model.grid_steps[("x", "+", "-")]
    assert steps[:2] == [grid, grid] and sum(s.step_um for s in steps) == pytest.approx(250.0)


def test_corrections_go_round_an_obstacle_in_the_other_order(lab_planner: Planner) -> None:
    # x first would cross the post at (5060, 5000); y first then x passes above it
    ctx = _context(lab_planner, [{"circle_um": [5060.0, 5000.0, 10.0]}])
    start, target = (5000.0, 5000.0), (5090.0, 5060.0)
    steps = corrections(ctx, 0, start, target, Sides((4, 0), (4, 0))) or []
    assert [s.choice.axis for s in steps] == ["y", "x"]
    assert all(ctx.segment_hits(s.start, s.end) is None for s in steps)
    free = corrections(_context(lab_planner, []), 0, start, target, Sides((4, 0), (4, 0))) or []
    assert {s.choice.axis for s in free} == {"x", "y"}


def test_no_corrections_when_both_orders_are_blocked(lab_planner: Planner) -> None:
    ctx = _context(lab_planner, [{"circle_um": [5060.0, 5000.0, 10.0]}, {"circle_um": [5000.0, 5040.0, 10.0]}])
    assert corrections(ctx, 0, (5000.0, 5000.0), (5090.0, 5060.0), Sides((4, 0), (4, 0))) is None

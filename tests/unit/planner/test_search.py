"""The leg search: legs chained through the targets, the context each leg is searched in."""

from __future__ import annotations

import pytest

from daqctl.errors import PlanningError
from daqctl.planner import Planner, Workspace, parse_trajectory
from daqctl.planner._context import PlanContext
from daqctl.planner._search import LegSearch, search_leg
from daqctl.planner._sides import Sides
from daqctl.planner.geometry import inflate

AREA = Workspace((0.0, 0.0, 20000.0, 20000.0), (0.0, 0.0))
HOME = Sides((4, 0), (4, 0))


def _context(planner: Planner, obstacles: list[dict[str, object]], margin_um: float = 0.0) -> PlanContext:
    traj = parse_trajectory({"start_um": [0, 0], "targets_um": [[0, 0]], "obstacles": obstacles})
    return PlanContext.build(planner.model(1.0), AREA, inflate(list(traj.obstacles), (0.0, 0.0), margin_um), "energy")


def test_each_leg_starts_where_the_last_is_predicted_to_end(lab_planner: Planner) -> None:
    targets = [(5000.0, 5000.0), (6030.0, 5510.0), (5580.0, 4020.0)]
    route = LegSearch(_context(lab_planner, [])).route((4000.0, 4000.0), targets, 1, HOME)
    assert [leg.target for leg in route.legs] == [1, 2]  # the targets before the first one are skipped
    first, second = route.legs
    assert first.first_step == 0 and second.first_step == first.step_count
    assert route.steps[second.first_step].start == route.steps[first.step_count - 1].end
    for leg in route.legs:
        end = route.steps[leg.first_step + leg.step_count - 1].end
        assert leg.predicted_end_um == list(end)
        assert leg.residual_um == pytest.approx([leg.target_um[0] - end[0], leg.target_um[1] - end[1]])
        assert max(abs(r) for r in leg.residual_um) < 26.29 / 2  # within half the smallest step
    assert route.expanded > 0


def test_a_grown_context_leaves_the_plans_obstacles_as_they_were(lab_planner: Planner) -> None:
    ctx = _context(lab_planner, [{"circle_um": [5000.0, 5000.0, 100.0]}])
    grown = ctx.grown(40.0)
    assert grown.inflated[0].radius_um == ctx.inflated[0].radius_um + 40.0
    assert ctx.inflated[0].radius_um == 100.0
    assert grown.cost is ctx.cost and grown.model is ctx.model  # built once per plan


def test_a_leg_keeps_clear_of_an_obstacle_on_the_straight_line(lab_planner: Planner) -> None:
    ctx = _context(lab_planner, [{"rect_um": [5450.0, 4000.0, 5550.0, 6000.0], "name": "post"}], margin_um=50.0)
    leg = LegSearch(ctx).leg(0, (5000.0, 5000.0), (6000.0, 5000.0), HOME)
    assert all(ctx.segment_hits(s.start, s.end) is None for s in leg.steps)
    assert {s.kind for s in leg.steps} <= {"grid", "correction"} and leg.node is not None
    assert max(s.end[1] for s in leg.steps) > 6000.0 or min(s.end[1] for s in leg.steps) < 4000.0


def test_a_target_no_grid_node_can_correct_to_is_unreachable_by_name(lab_planner: Planner) -> None:
    # every node around the target is fenced off from it by posts closer than a correction step
    posts: list[dict[str, object]] = [
        {"circle_um": [x, y, 5.0]} for x, y in ((5030, 5000), (5070, 5000), (5050, 4980), (5050, 5020))
    ]
    ctx = _context(lab_planner, posts)
    with pytest.raises(PlanningError) as e:
        search_leg(ctx, 3, (4000.0, 5000.0), (5050.0, 5000.0), HOME)
    (p,) = e.value.problems
    assert p.loc == "targets_um[3]" and "no grid node near it can reach it" in p.message

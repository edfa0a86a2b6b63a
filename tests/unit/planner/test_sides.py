"""Where the MPMs rest along each axis, and which steps reposition them first."""

from __future__ import annotations

from daqctl.planner import Planner, parse_trajectory
from daqctl.planner._sides import HOME_CORNER, Sides


def test_counts_from_corners_and_who_a_step_repositions() -> None:
    sides = Sides.from_corners({"A1": "x-y-", "A2": "x+y-", "A3": "x+y+", "A4": "x+y-"})
    assert (sides.x, sides.y) == ((1, 3), (3, 1))
    assert sides.wrong_for("x", "+") == 3  # a + step starts from the − side: the three on + move first
    assert sides.wrong_for("x", "-") == 1
    assert sides.wall("x") == "-" and sides.wall("y") == "+"  # the other axis's majority
    after = sides.after("x", "-")
    assert after.x == (0, 4) and after.y == sides.y and after.wrong_for("x", "-") == 0


def test_search_states_round_trip_for_uniform_sides() -> None:
    for state in range(4):
        assert Sides.of_state(state, 4).state() == state
    assert Sides.from_corners({a: HOME_CORNER for a in ("A1", "A2")}).state() == 0


def test_a_first_step_against_the_sides_repositions_every_mpm(lab_planner: Planner) -> None:
    traj = parse_trajectory({"start_um": [4950, 4950], "targets_um": [[4750, 4950]], "object_um": [1000, 1000]})
    corners = lab_planner.rig.initial_corners()
    minus = lab_planner.plan(traj, corners={a: "x-y-" for a in corners})
    plus = lab_planner.plan(traj, corners={a: "x+y-" for a in corners})
    assert minus.steps[0].direction == "-" and minus.steps[0].repositioned == len(corners)
    assert plus.steps[0].repositioned == 0
    assert minus.energy.reposition_a2s > plus.energy.reposition_a2s

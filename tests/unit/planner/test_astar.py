"""The A* kernel's parts: when states may be pruned, the walk back along the parent links."""

from __future__ import annotations

import numpy as np

from daqctl.planner.astar import _dominance_slack, _goal_minima, astar_grid


def _i64(rows: list[list[int]] | list[int]) -> np.ndarray:
    return np.array(rows, dtype=np.int64)


def test_states_are_pruned_only_when_every_move_costs_alike_on_both_walls() -> None:
    rep = _i64([5, 7, 11, 3])
    terminal = _i64([[0, 2, 4, 1], [10, 10, 13, 10]])
    same = _i64([[4, 4], [4, 4], [6, 6], [6, 6]])
    assert _dominance_slack(same, rep, terminal) == 7 + 11 + 4  # a repositioning per axis + the widest spread
    differs = _i64([[4, 5], [4, 4], [6, 6], [6, 6]])
    assert _dominance_slack(differs, rep, terminal) == -1
    # a goal that some side states may not end at: nothing is pruned either
    assert _dominance_slack(same, rep, _i64([[0, -1, 4, 1]])) == -1


def test_a_goals_minimum_is_over_the_side_states_it_may_end_in() -> None:
    assert _goal_minima(_i64([[5, -1, 3, 9], [-1, -1, -1, -1]])).tolist() == [3, 0]


def test_the_moves_found_lead_from_the_start_to_the_goal() -> None:
    nx, ny = 6, 5
    block_h = np.zeros((ny, nx - 1), dtype=np.uint8)
    block_v = np.zeros((ny - 1, nx), dtype=np.uint8)
    block_h[1:, 2] = 1  # a wall between columns 2 and 3, open on row 0 only
    cost = _i64([[10, 10], [10, 10], [10, 10], [10, 10]])
    visited = np.zeros((ny, nx), dtype=np.uint8)
    moves, goal, expanded = astar_grid(
        nx, ny, block_h, block_v, 0, 4, 0, cost, _i64([0, 0, 0, 0]), _i64([[5, 4]]), np.zeros((1, 4), np.int64), visited
    )
    assert goal == 0 and expanded >= int(visited.sum()) > 0
    i, j = 0, 4
    for mv in moves.tolist():
        i += (1, -1, 0, 0)[mv]
        j += (0, 0, 1, -1)[mv]
        assert 0 <= i < nx and 0 <= j < ny
    assert (i, j) == (5, 4)
    assert len(moves) == 5 + 4 + 4  # round the end of the wall: down to row 0 and back up

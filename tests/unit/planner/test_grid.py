"""One leg's grid: its lattice, the moves the obstacles block along the way, the integer move costs."""

from __future__ import annotations

import numpy as np

from daqctl.planner import Planner, Workspace, parse_trajectory
from daqctl.planner._grid import DIR_INDEX, Lattice, blocking, move_cost, move_costs, reposition_cost
from daqctl.planner.geometry import inflate

AREA = Workspace((0.0, 0.0, 2000.0, 1000.0), (0.0, 0.0))


def test_lattice_is_anchored_at_the_object_one_grid_step_apart_within_the_area(lab_planner: Planner) -> None:
    model = lab_planner.model(1.0)
    grid = Lattice.around_start((1234.0, 567.0), AREA, model)
    assert grid.node(grid.si, grid.sj) == (1234.0, 567.0)
    dx, dy = model.grid_um["x"], model.grid_um["y"]
    assert dx is not None and dy is not None
    assert np.allclose(np.diff(grid.xs), dx) and np.allclose(np.diff(grid.ys), dy)
    assert grid.xs[0] >= 0.0 and grid.xs[-1] <= 2000.0 and grid.ys[0] >= 0.0 and grid.ys[-1] <= 1000.0
    # no room left for one more node on either side
    assert grid.xs[0] - dx < 0.0 and grid.xs[-1] + dx > 2000.0


def test_a_target_between_nodes_has_the_nodes_on_both_sides_of_it(lab_planner: Planner) -> None:
    grid = Lattice.around_start((1000.0, 500.0), AREA, lab_planner.model(1.0))
    around = grid.nodes_around((1050.0, 500.0))  # halfway along x, on a node along y
    assert sorted(grid.node(i, j) for i, j in around) == [(1000.0, 500.0), (1100.0, 500.0)]


def test_a_wall_thinner_than_a_step_blocks_the_moves_across_it_and_no_other(lab_planner: Planner) -> None:
    grid = Lattice.around_start((1000.0, 500.0), AREA, lab_planner.model(1.0))
    traj = parse_trajectory(
        {"start_um": [0, 0], "targets_um": [[0, 0]], "obstacles": [{"rect_um": [1030, 300, 1040, 700]}]}
    )
    wall = inflate(list(traj.obstacles), (0.0, 0.0), 0.0)
    bh, bv = blocking(grid.xs, grid.ys, grid.si, grid.sj, AREA, wall)
    crossing = {(int(j), int(i)) for j, i in zip(*np.nonzero(bh), strict=True)}
    rows = [j for j in range(grid.ys.size) if 300.0 <= grid.ys[j] <= 700.0]
    assert rows and crossing == {(j, grid.si) for j in rows}  # between x = 1000 and 1100, those rows only
    assert not bv.any()  # the wall lies between nodes: no move along y touches it


def test_a_reversal_costs_its_repositioning_and_the_steps_objective_counts_steps(lab_planner: Planner) -> None:
    model = lab_planner.model(1.0)
    cost, rep = move_costs(model, "energy")
    for d in DIR_INDEX.values():
        assert rep[d] == reposition_cost(model.actuators * model.reposition_a2s, "energy") > 0
    x_step = model.step_energy_a2s(model.grid_steps[("x", "+", "-")].driving_a)
    assert cost[0, 0] == cost[0, 1] == move_cost(x_step, "energy")
    # energy first: the dearer y step (3.25 A against 3 A) costs more than the x step
    assert cost[2, 0] > cost[0, 0]
    steps, _ = move_costs(model, "steps")
    # steps first: any two moves cost more than any one, whatever their currents
    assert 2 * int(steps[:, 0].min()) > int(steps[:, 0].max())


def test_energy_orders_moves_by_energy_and_steps_by_count_then_energy() -> None:
    # energy: two cheap steps beat one step of more than their energy together
    assert 2 * move_cost(0.10, "energy") < move_cost(0.21, "energy")
    # steps: two steps cost more than one, however dear the one; equal counts tie-break by energy
    assert 2 * move_cost(0.10, "steps") > move_cost(10.0, "steps")
    assert move_cost(0.10, "steps") < move_cost(0.11, "steps")

"""The search of each leg: A* over the grid to the nodes around the target, then the corrections.

If the table's straightness error makes a predicted move graze an obstacle, the leg is
searched again with the obstacles grown by that drift (twice at most).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from daqctl.errors import PlanningError, Problem
from daqctl.planner._context import Leg, PlanContext, Point, Step, add
from daqctl.planner._corrections import corrections, replay
from daqctl.planner._diagnosis import unreachable
from daqctl.planner._grid import DIR_OF, Lattice, blocking
from daqctl.planner._sides import Sides
from daqctl.planner.astar import astar_grid
from daqctl.planner.models import PlanLeg

#: A goal node's corrections per side state, keyed ``(i, j, state)``.
Corrections = dict[tuple[int, int, int], list[Step]]


@dataclass
class Route:
    """From the start through the targets: every leg's steps in order, what each leg reached, and
    the states the searches expanded."""

    start: Point
    #: Every target of the trajectory (the legs begin at the first one planned).
    targets: list[Point]
    steps: list[Step] = field(default_factory=list)
    legs: list[PlanLeg] = field(default_factory=list)
    expanded: int = 0


@dataclass(frozen=True)
class _Goals:
    """The grid nodes a leg may end on, each with the cost of its corrections per side state (< 0: none)."""

    nodes: list[tuple[int, int]]
    terminal: list[list[int]]
    corrections: Corrections


class LegSearch:
    """Searches the legs of one plan, target after target, in one :class:`PlanContext`."""

    def __init__(self, ctx: PlanContext) -> None:
        self.ctx = ctx

    def route(self, start: Point, targets: list[Point], first_target: int, sides: Sides) -> Route:
        """The legs from ``start`` through ``targets[first_target:]``, the MPMs on ``sides`` at first."""
        route = Route(start, targets)
        pos = start
        for k in range(first_target, len(targets)):
            leg = self.leg(k, pos, targets[k], sides)
            route.expanded += leg.expanded
            end = leg.steps[-1].end if leg.steps else pos
            route.legs.append(
                PlanLeg(
                    target=k,
                    target_um=list(targets[k]),
                    first_step=len(route.steps),
                    step_count=len(leg.steps),
                    node_um=list(leg.node) if leg.node is not None else None,
                    predicted_end_um=list(end),
                    residual_um=[targets[k][0] - end[0], targets[k][1] - end[1]],
                )
            )
            for s in leg.steps:
                sides = sides.after(s.choice.axis, s.choice.direction)
            route.steps.extend(leg.steps)
            pos = end
        return route

    def leg(self, k: int, pos: Point, target: Point, sides: Sides) -> Leg:
        """Grid path then corrections; if the table's straightness error makes a predicted
        move graze an obstacle, plan again with the obstacles grown by that much (twice at most)."""
        extra = 0.0
        for _attempt in range(3):
            leg = search_leg(self.ctx.grown(extra), k, pos, target, sides)
            hit: str | None = None
            for s in leg.steps:
                hit = hit or self.ctx.segment_hits(s.start, s.end)
            if hit is None:
                return leg
            # how far the predicted path strays from its lattice nodes: grow the obstacles by that
            drift = max(
                (math.hypot(s.end[0] - s.node[0], s.end[1] - s.node[1]) for s in leg.steps if s.node is not None),
                default=0.0,
            )
            extra = max(2 * extra, drift + 1.0)
        raise PlanningError(
            f"targets_um[{k}]: the predicted path to target {k} ({target[0]:g}, {target[1]:g}) µm drifts into {hit} "
            "(the step table's straightness error); move the target or lower the safety margin",
            [Problem(loc=f"targets_um[{k}]", message=f"the predicted path drifts into {hit}")],
            code="trajectory.unreachable",
        )


def search_leg(ctx: PlanContext, k: int, pos: Point, target: Point, sides: Sides) -> Leg:
    """One leg from ``pos`` to ``target`` (the ``k``-th) in ``ctx``'s obstacles, as they are.

    Raises:
        PlanningError: no grid node near the target reaches it, none is reachable, or the
            corrections from where the grid path ends are blocked.
    """
    grid = Lattice.around_start(pos, ctx.workspace, ctx.model)
    goals = _goals(ctx, grid, k, target, sides)
    if not goals.nodes:
        raise unreachable(ctx, grid, k, target, pos, "no grid node near it can reach it")
    block_h, block_v = blocking(grid.xs, grid.ys, grid.si, grid.sj, ctx.workspace, ctx.inflated)
    visited = np.zeros((grid.ys.size, grid.xs.size), dtype=np.uint8)
    moves, goal, expanded = astar_grid(
        grid.xs.size,
        grid.ys.size,
        block_h,
        block_v,
        grid.si,
        grid.sj,
        sides.state(),
        ctx.cost,
        ctx.reposition,
        np.array(goals.nodes, dtype=np.int64),
        np.array(goals.terminal, dtype=np.int64),
        visited,
    )
    if goal < 0:
        raise unreachable(ctx, grid, k, target, pos, None, visited, goals.nodes)
    leg = Leg(expanded=int(expanded))
    p, cur, (i, j) = _follow(ctx, grid, k, pos, sides, moves, leg.steps)
    leg.node = grid.node(i, j)
    # corrections from the predicted end (the grid path's straightness error included)
    corr = corrections(ctx, k, p, target, cur)
    if corr is None:
        corr = goals.corrections.get((i, j, cur.state()))
        if corr is not None:  # the node's corrections, shifted to where the object is predicted to be
            corr = replay(corr, p, cur)
    if corr is None:
        raise unreachable(ctx, grid, k, target, pos, "its correction steps are blocked")
    leg.steps.extend(corr)
    return leg


def _goals(ctx: PlanContext, grid: Lattice, k: int, target: Point, sides: Sides) -> _Goals:
    """The two nodes per axis around the target, each costed with its corrections per side state."""
    n = ctx.model.actuators
    goals = _Goals([], [], {})
    for i, j in grid.nodes_around(target):
        node = grid.node(i, j)
        row = []
        for state in range(4):
            st_sides = sides if (i, j, state) == (grid.si, grid.sj, sides.state()) else Sides.of_state(state, n)
            corr = corrections(ctx, k, node, target, st_sides)
            if corr is None:
                row.append(-1)
                continue
            goals.corrections[(i, j, state)] = corr
            row.append(sum(ctx.step_cost(s) for s in corr))
        if any(c >= 0 for c in row):
            goals.nodes.append((i, j))
            goals.terminal.append(row)
    return goals


def _follow(
    ctx: PlanContext, grid: Lattice, k: int, pos: Point, sides: Sides, moves: np.ndarray, out: list[Step]
) -> tuple[Point, Sides, tuple[int, int]]:
    """The grid steps of the search's ``moves`` appended to ``out``; returns the predicted end, the
    sides there and the node reached."""
    p = pos
    cur = sides
    i, j = grid.si, grid.sj
    for mv in moves:
        axis, direction = DIR_OF[int(mv)]
        ch = ctx.model.grid_steps[(axis, direction, cur.wall(axis))]
        q = add(p, ch.expected_um)
        i += 1 if int(mv) == 0 else -1 if int(mv) == 1 else 0
        j += 1 if int(mv) == 2 else -1 if int(mv) == 3 else 0
        out.append(Step(ch, "grid", k, cur.wrong_for(axis, direction), p, q, grid.node(i, j)))
        cur = cur.after(axis, direction)
        p = q
    return p, cur, (i, j)

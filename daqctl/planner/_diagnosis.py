"""Why a target cannot be reached: the error that names the target and what walls it off."""

from __future__ import annotations

import numpy as np

from daqctl.errors import PlanningError, Problem
from daqctl.planner._context import PlanContext, Point
from daqctl.planner._grid import Lattice, blocking


def unreachable(
    ctx: PlanContext,
    grid: Lattice,
    k: int,
    target: Point,
    pos: Point,
    why: str | None,
    visited: np.ndarray | None = None,
    goals: list[tuple[int, int]] | None = None,
) -> PlanningError:
    """Name the target and what walls it off (``why``, else found from what the search ``visited``)."""
    what = why or _walled_off(ctx, grid, visited, goals)
    msg = f"target {k} ({target[0]:g}, {target[1]:g}) µm is unreachable from ({pos[0]:.1f}, {pos[1]:.1f}) µm: {what}"
    return PlanningError(
        f"targets_um[{k}]: {msg}",
        [Problem(loc=f"targets_um[{k}]", message=msg)],
        code="trajectory.unreachable",
    )


def _walled_off(
    ctx: PlanContext, grid: Lattice, visited: np.ndarray | None, goals: list[tuple[int, int]] | None
) -> str:
    """Each obstacle that borders both the region the search exhausted and the region around the
    target, and the reachable area's edge if both reach it."""
    blockers: list[str] = []
    if visited is not None and goals:
        seen = visited.astype(bool)
        near = _region_of(ctx, grid, goals)
        for ob in ctx.inflated:
            bh, bv = blocking(grid.xs, grid.ys, 0, 0, ctx.workspace, [ob], boundary=False)
            h, v = bh.astype(bool), bv.astype(bool)
            touched = np.zeros_like(seen)  # nodes with a move blocked by this obstacle
            touched[:, :-1] |= h
            touched[:, 1:] |= h
            touched[:-1, :] |= v
            touched[1:, :] |= v
            if np.any(touched & seen) and np.any(touched & near):
                blockers.append(ob.describe())
        if _on_edge(seen) and _on_edge(near):
            blockers.append("the edge of the reachable area")
    return "walled off by " + " and ".join(blockers) if blockers else "walled off"


def _on_edge(m: np.ndarray) -> bool:
    return bool(m[0, :].any() or m[-1, :].any() or m[:, 0].any() or m[:, -1].any())


def _region_of(ctx: PlanContext, grid: Lattice, seeds: list[tuple[int, int]]) -> np.ndarray:
    """Nodes connected to ``seeds`` by free moves (the target's side of whatever walls it off)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    nx, ny = grid.xs.size, grid.ys.size
    bh, bv = blocking(grid.xs, grid.ys, seeds[0][0], seeds[0][1], ctx.workspace, ctx.inflated)
    idx = np.arange(nx * ny).reshape(ny, nx)
    a = [idx[:, :-1][bh == 0], idx[:-1, :][bv == 0]]
    b = [idx[:, 1:][bh == 0], idx[1:, :][bv == 0]]
    rows, cols = np.concatenate(a), np.concatenate(b)
    graph = coo_matrix((np.ones(rows.size), (rows, cols)), shape=(nx * ny, nx * ny))
    _, labels = connected_components(graph, directed=False)
    mine = {int(labels[j * nx + i]) for i, j in seeds}
    return np.isin(labels, list(mine)).reshape(ny, nx)

"""The search's grid: its lattice of nodes, the moves between them the obstacles block, and their integer costs.

One grid per leg, anchored at where the object is, its spacing the largest reliable step per
axis; the costs are integers so that ties in the search are exact (see docs/internals/planner.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from daqctl.planner.geometry import Inflated, Workspace
from daqctl.planner.inverse import StepModel

#: Move order of the A* kernel: +x, -x, +y, -y.
DIR_INDEX = {("x", "+"): 0, ("x", "-"): 1, ("y", "+"): 2, ("y", "-"): 3}
DIR_OF = {v: k for k, v in DIR_INDEX.items()}


@dataclass(frozen=True, eq=False)
class Lattice:
    """Node coordinates per axis, µm, the start at index ``(si, sj)``."""

    xs: np.ndarray
    ys: np.ndarray
    si: int
    sj: int

    @classmethod
    def around_start(cls, pos: tuple[float, float], ws: Workspace, model: StepModel) -> Lattice:
        """The lattice anchored at ``pos``, one grid step apart, within the reachable area."""
        return cls(*lattice(pos, ws, model))

    def node(self, i: int, j: int) -> tuple[float, float]:
        """Where node ``(i, j)`` is, µm."""
        return (float(self.xs[i]), float(self.ys[j]))

    def nodes_around(self, target: tuple[float, float]) -> list[tuple[int, int]]:
        """The nodes on both sides of ``target`` per axis (one where it falls on a node or past the ends)."""
        return [(i, j) for i in _around(self.xs, target[0]) for j in _around(self.ys, target[1])]


def lattice(pos: tuple[float, float], ws: Workspace, model: StepModel) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Node coordinates per axis (the start at index (si, sj)), within the reachable area."""
    x0, y0, x1, y1 = ws.boundary_um
    out = []
    for p, lo, hi, d in ((pos[0], x0, x1, model.grid_um["x"]), (pos[1], y0, y1, model.grid_um["y"])):
        if d is None:
            out.append((np.array([p]), 0))
            continue
        a = min(0, math.ceil((lo - p) / d - 1e-9))
        b = max(0, math.floor((hi - p) / d + 1e-9))
        out.append((p + np.arange(a, b + 1, dtype=np.float64) * d, -a))
    (xs, si), (ys, sj) = out
    return xs, ys, si, sj


def blocking(
    xs: np.ndarray,
    ys: np.ndarray,
    si: int,
    sj: int,
    ws: Workspace,
    inflated: list[Inflated],
    *,
    boundary: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Blocked moves: into a node outside the reachable area, or touching an inflated obstacle on the way."""
    nx, ny = xs.size, ys.size
    x0, y0, x1, y1 = ws.boundary_um
    tol = 1e-6
    ok_x = (xs >= x0 - tol) & (xs <= x1 + tol)
    ok_y = (ys >= y0 - tol) & (ys <= y1 + tol)
    ok = ok_y[:, None] & ok_x[None, :]
    if not boundary:
        ok[:, :] = True
    ok[sj, si] = True  # a measured start just outside the area may still move back in
    block_h = ~(ok[:, :-1] & ok[:, 1:]) if nx > 1 else np.zeros((ny, 0), dtype=bool)
    block_v = ~(ok[:-1, :] & ok[1:, :]) if ny > 1 else np.zeros((0, nx), dtype=bool)
    for ob in inflated:
        ox0, oy0, ox1, oy1 = ob.outer_um
        # rows crossing the shape: a horizontal move i→i+1 is blocked if [x_i, x_i+1] meets its interval
        rows = np.nonzero((ys >= oy0) & (ys <= oy1))[0]
        if rows.size and nx > 1:
            lo, hi = ob.row_interval(ys[rows])
            hit = (xs[None, :-1] <= hi[:, None]) & (xs[None, 1:] >= lo[:, None])
            block_h[rows, :] |= hit
        cols = np.nonzero((xs >= ox0) & (xs <= ox1))[0]
        if cols.size and ny > 1:
            lo, hi = ob.column_interval(xs[cols])
            hit = (ys[:-1, None] <= hi[None, :]) & (ys[1:, None] >= lo[None, :])
            block_v[:, cols] |= hit
    return block_h.astype(np.uint8), block_v.astype(np.uint8)


def move_costs(model: StepModel, objective: str) -> tuple[np.ndarray, np.ndarray]:
    """Integer move costs (+x, -x, +y, -y) and the extra cost of each when it needs a repositioning."""
    # A move is costed alike on both walls (their grid currents differ by well under 1 %: the
    # mean), which lets the search drop dominated states; the plan's energy is then summed exactly.
    n = model.actuators
    cost = np.zeros((4, 2), dtype=np.int64)
    rep = np.zeros(4, dtype=np.int64)
    for (axis, direction), d in DIR_INDEX.items():
        energies = [
            model.step_energy_a2s(ch.driving_a)
            for wall in ("-", "+")
            if (ch := model.grid_steps.get((axis, direction, wall))) is not None
        ]
        cost[d, :] = move_cost(sum(energies) / len(energies) if energies else 0.0, objective)
        rep[d] = reposition_cost(n * model.reposition_a2s, objective)
    return cost, rep


def move_cost(energy_a2s: float, objective: str) -> int:
    """The integer cost of a step of ``energy_a2s``."""
    # energy: 10 µA²·s units, ties by step count; steps: one step, ties by mA²·s.
    if objective == "steps":
        return (1 << 32) + round(energy_a2s * 1e3)
    return (round(energy_a2s * 1e5) << 22) + 1


def reposition_cost(energy_a2s: float, objective: str) -> int:
    """The integer cost of repositionings of ``energy_a2s`` in all (no step counted)."""
    if objective == "steps":
        return round(energy_a2s * 1e3)
    return round(energy_a2s * 1e5) << 22


def _around(nodes: np.ndarray, v: float) -> list[int]:
    """Indices of the nodes on both sides of ``v`` (one if it falls on a node or past the ends)."""
    if nodes.size == 1:
        return [0]
    d = float(nodes[1] - nodes[0])
    u = (v - float(nodes[0])) / d
    out = {min(max(math.floor(u), 0), nodes.size - 1), min(max(math.ceil(u), 0), nodes.size - 1)}
    return sorted(out)

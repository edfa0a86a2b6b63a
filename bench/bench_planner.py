"""Planner speed: one leg on a 100 × 100 mm surface at a 120 µm step (≈ 700 000 nodes) with obstacles.

Compares, on the same grid, the same start and goal node and the same obstacles:

* daqctl's planner (:meth:`Planner.plan`: the lattice, the blocking of every move by the inflated
  obstacles, the numba A* over (node, MPM sides) states, the corrections) and its A* kernel alone;
* ``networkx.astar_path`` on the grid graph (weights: the same per-axis step energies, heuristic:
  the same Manhattan energy bound), its graph construction timed apart;
* ``pyastar2d.astar_path`` (the C++ grid A* a user would pick), on a weight grid with the nodes
  inside an inflated obstacle set to infinity, uniform cost, its own 4-connected moves.

The two baselines solve a simpler problem (no repositioning cost, no per-move blocking, no
correction steps): the ratios say what the extra modelling costs, or saves. Prints the ratios
baseline / daqctl (> 1: daqctl is faster). Not a test: numbers depend on the machine.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from daqctl.planner import Planner, Workspace, parse_step_table, parse_trajectory

# the baselines run on the very grid the planner builds (a white-box bench: its private grid module)
from daqctl.planner._grid import blocking, lattice, move_costs
from daqctl.planner.astar import astar_grid
from daqctl.planner.geometry import inflate
from daqctl.rig import load_rig

ROOT = Path(__file__).resolve().parents[1]
STEP_UM = 120.0
SIZE_UM = 100_000.0
#: A few parts on the surface, in the way of the straight route.
FEW: list[dict[str, Any]] = [
    {"rect_um": [20_000, 15_000, 30_000, 45_000], "name": "fixture"},
    {"circle_um": [50_000, 50_000, 8_000], "name": "post"},
    {"rect_um": [65_000, 60_000, 90_000, 70_000], "name": "gripper"},
    {"circle_um": [80_000, 30_000, 4_000], "name": "screw"},
]
#: A maze: two long walls force a detour over most of the surface (every node below the optimum's
#: cost is expanded by any exact A*: the worst case for the search).
WALLS: list[dict[str, Any]] = [
    {"rect_um": [30_000, 0, 34_000, 80_000], "name": "wall"},
    {"rect_um": [60_000, 20_000, 64_000, 100_000], "name": "wall 2"},
    {"circle_um": [47_000, 50_000, 6_000], "name": "post"},
]
LEGS: list[tuple[str, tuple[float, float], tuple[float, float], list[dict[str, Any]]]] = [
    ("a few obstacles", (2_000.0, 2_000.0), (98_000.0, 98_000.0), FEW),
    ("a few obstacles", (2_000.0, 98_000.0), (98_000.0, 2_000.0), FEW),
    ("maze (two walls)", (2_000.0, 2_000.0), (98_000.0, 98_000.0), WALLS),
]


def _table() -> str:
    """A table whose largest reliable step is 120 µm on both axes, both ways (a larger modular array)."""
    lines = ["# source: bench: 120 um grid", "axis,direction,holding_a,driving_a,step_um,spread_um,cross_um"]
    for axis in "xy":
        for d in "+-":
            lines.append(f"{axis},{d},1,2.0,0,,0")
            for current, step in ((2.5, 180.0), (3.0, STEP_UM), (4.0, 50.0), (6.0, 25.0), (10.0, 11.0)):
                lines.append(f"{axis},{d},1,{current},{step},{0.02 * step:.3f},0")
    return "\n".join(lines) + "\n"


def _timed(fn: Any, repeat: int) -> tuple[float, Any]:
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def bench_leg(
    leg: int,
    what: str,
    start: tuple[float, float],
    goal: tuple[float, float],
    obstacles: list[dict[str, Any]],
    planner: Planner,
    ws: Workspace,
    margin: float,
    pyastar2d: Any,
    nx: Any,
) -> None:
    """Time one leg with daqctl and both baselines, and print the ratios."""
    model = planner.model(1.0)
    traj = parse_trajectory(
        {
            "start_um": list(start),
            "targets_um": [list(goal)],
            "obstacles": obstacles,
            "safety_margin_um": margin,
            "object_um": [0, 0],
        }
    )
    planner.plan(traj, workspace=ws)  # JIT and caches
    t_plan, plan = _timed(lambda: planner.plan(traj, workspace=ws), 5)
    # the same grid for the baselines
    xs, ys, si, sj = lattice(start, ws, model)
    infl = inflate(list(traj.obstacles), (0.0, 0.0), margin)
    bh, bv = blocking(xs, ys, si, sj, ws, infl)
    cost, rep = move_costs(model, "energy")
    gi, gj = round((goal[0] - xs[0]) / STEP_UM), round((goal[1] - ys[0]) / STEP_UM)
    nodes = xs.size * ys.size

    def kernel() -> Any:
        visited = np.zeros((ys.size, xs.size), dtype=np.uint8)
        return astar_grid(
            xs.size, ys.size, bh, bv, si, sj, 0, cost, rep, np.array([[gi, gj]]), np.zeros((1, 4), np.int64), visited
        )

    t_kernel, (moves, _, expanded) = _timed(kernel, 5)
    print(
        f"\nleg {leg}, {what}: ({start[0]:.0f}, {start[1]:.0f}) → ({goal[0]:.0f}, {goal[1]:.0f}) µm, "
        f"grid {xs.size} × {ys.size} = {nodes:,} nodes"
    )
    print(
        f"  daqctl plan        {t_plan * 1000:8.1f} ms  ({plan.step_count} steps, "
        f"{int(plan.search['expanded_states']):,} states expanded)"
    )
    print(f"  daqctl A* kernel   {t_kernel * 1000:8.1f} ms  ({len(moves)} moves, {expanded:,} states)")

    # pyastar2d: node weights, inf inside an inflated obstacle
    if pyastar2d is not None:
        gx, gy = np.meshgrid(xs, ys)
        free = np.ones((ys.size, xs.size), dtype=bool)
        for ob in infl:
            x0, y0, x1, y1 = ob.box_um
            dx = np.maximum(np.maximum(x0 - gx, 0), gx - x1)
            dy = np.maximum(np.maximum(y0 - gy, 0), gy - y1)
            free &= np.hypot(dx, dy) > ob.radius_um
        weights = np.where(free, 1.0, np.inf).astype(np.float32)
        t_py, path = _timed(lambda: pyastar2d.astar_path(weights, (sj, si), (gj, gi), allow_diagonal=False), 5)
        n_py = len(path) - 1 if path is not None else -1
        print(
            f"  pyastar2d          {t_py * 1000:8.1f} ms  ({n_py} moves)   ratio {t_py / t_plan:6.2f}× the plan, "
            f"{t_py / t_kernel:6.2f}× the kernel"
        )

    # networkx: the grid graph without the blocked moves, per-axis energies as weights
    t0 = time.perf_counter()
    g = nx.Graph()
    wx, wy = float(cost[0, 0] >> 22), float(cost[2, 0] >> 22)
    jj, ii = np.nonzero(bh == 0)
    g.add_edges_from(((i, j), (i + 1, j), {"weight": wx}) for i, j in zip(ii.tolist(), jj.tolist(), strict=True))
    jj, ii = np.nonzero(bv == 0)
    g.add_edges_from(((i, j), (i, j + 1), {"weight": wy}) for i, j in zip(ii.tolist(), jj.tolist(), strict=True))
    t_build = time.perf_counter() - t0

    def h(a: tuple[int, int], b: tuple[int, int]) -> float:
        return abs(a[0] - b[0]) * wx + abs(a[1] - b[1]) * wy

    t_nx, path = _timed(lambda: nx.astar_path(g, (si, sj), (gi, gj), heuristic=h, weight="weight"), 1)
    print(
        f"  networkx.astar     {t_nx * 1000:8.1f} ms  ({len(path) - 1} moves; graph built in {t_build:.1f} s)   "
        f"ratio {t_nx / t_plan:6.1f}× the plan, {t_nx / t_kernel:6.1f}× the kernel"
    )


def main() -> int:
    rig = load_rig(ROOT / "deploy" / "rigs" / "daa-2x2.toml")
    planner = Planner(parse_step_table(_table(), "bench.csv"), rig)
    ws = Workspace((0.0, 0.0, SIZE_UM, SIZE_UM), (0.0, 0.0))
    margin = 1000.0
    print(f"surface {SIZE_UM / 1000:.0f} × {SIZE_UM / 1000:.0f} mm, step {STEP_UM:g} µm, margin {margin:g} µm")
    try:
        import pyastar2d
    except ImportError as e:  # say so plainly: no fake number
        pyastar2d = None
        print(f"pyastar2d: NOT INSTALLED ({e}); its ratio is not measured")
    import networkx as nx

    for leg, (what, start, goal, obstacles) in enumerate(LEGS):
        bench_leg(leg, what, start, goal, obstacles, planner, ws, margin, pyastar2d, nx)
    return 0


if __name__ == "__main__":
    sys.exit(main())

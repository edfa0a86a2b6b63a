"""Grid A* over displacement steps (seed 001 §4.2), compiled by numba.

The search runs on states ``(node, side_x, side_y)``: besides where the object is, it
tracks which side of its stroke the MPMs rest on along each axis, because a step against
that side first repositions every MPM (one return-current pulse each, seed 001 Fig. 7): a
reversal costs nearly a whole step more, and the search must see it to minimise energy.

* Moves: the four axial steps only (±x, ±y), one grid spacing each.
* Costs: integers (exact ties): ``primary · M + secondary`` per move, e.g. energy in
  10 µA²·s then step count, per direction and per side the MPMs rest on along the other
  axis (a step's current depends on that wall, see :mod:`daqctl.planner.inverse`); a
  repositioning adds its own cost.
* Several goals (the grid nodes around an off-grid target), each with a terminal cost per
  side state (its correction steps): a goal state's total goes on the heap as a "sink"
  entry, and the search ends when the cheapest entry is a sink.
* Heuristic: per goal, the exact obstacle-free cost of its Δi, Δj moves plus its cheapest
  terminal cost; the minimum over goals. Admissible and consistent, so no state is expanded
  twice. Ties in f go to the smaller h (the deeper state), so on open ground the search runs
  straight to the goal instead of flooding the rectangle of equal-cost paths.
* Blocking is given per *edge* (the move between two nodes), computed against the inflated
  obstacles along the whole move, not only at the landing node.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from numba import njit

I64 = npt.NDArray[np.int64]
U8 = npt.NDArray[np.uint8]

#: Move order: +x, -x, +y, -y (index d); side after the move: 0 for +, 1 for -.
DI = np.array([1, -1, 0, 0], dtype=np.int64)
DJ = np.array([0, 0, 1, -1], dtype=np.int64)


@njit(cache=True)
def _less(fa: int, ha: int, fb: int, hb: int) -> bool:
    return bool(fa < fb or (fa == fb and ha < hb))


@njit(cache=True)
def _push(hf: I64, hh: I64, hs: I64, size: int, f: int, h: int, s: int) -> int:
    i = size
    hf[i] = f
    hh[i] = h
    hs[i] = s
    while i > 0:
        p = (i - 1) // 2
        if _less(hf[i], hh[i], hf[p], hh[p]):
            hf[i], hf[p] = hf[p], hf[i]
            hh[i], hh[p] = hh[p], hh[i]
            hs[i], hs[p] = hs[p], hs[i]
            i = p
        else:
            break
    return size + 1


@njit(cache=True)
def _pop(hf: I64, hh: I64, hs: I64, size: int) -> int:
    last = size - 1
    hf[0] = hf[last]
    hh[0] = hh[last]
    hs[0] = hs[last]
    i = 0
    while True:
        left = 2 * i + 1
        if left >= last:
            break
        best = left
        right = left + 1
        if right < last and _less(hf[right], hh[right], hf[left], hh[left]):
            best = right
        if _less(hf[best], hh[best], hf[i], hh[i]):
            hf[i], hf[best] = hf[best], hf[i]
            hh[i], hh[best] = hh[best], hh[i]
            hs[i], hs[best] = hs[best], hs[i]
            i = best
        else:
            break
    return last


@njit(cache=True)
def _heuristic(i: int, j: int, goals: I64, goal_min: I64, cost: I64) -> int:
    """Cheapest obstacle-free cost to any goal; ``cost`` is the least per direction over both walls."""
    best = -1
    for k in range(goals.shape[0]):
        di = goals[k, 0] - i
        dj = goals[k, 1] - j
        h = goal_min[k]
        h += di * cost[0] if di > 0 else -di * cost[1]
        h += dj * cost[2] if dj > 0 else -dj * cost[3]
        if best < 0 or h < best:
            best = h
    return best


@njit(cache=True)
def _blocked(i: int, j: int, d: int, nx: int, ny: int, block_h: U8, block_v: U8) -> bool:
    if d == 0:
        return i + 1 >= nx or block_h[j, i] != 0
    if d == 1:
        return i - 1 < 0 or block_h[j, i - 1] != 0
    if d == 2:
        return j + 1 >= ny or block_v[j, i] != 0
    return j - 1 < 0 or block_v[j - 1, i] != 0


@njit(cache=True)
def astar_grid(
    nx: int,
    ny: int,
    block_h: U8,
    block_v: U8,
    start_i: int,
    start_j: int,
    start_side: int,
    cost: I64,
    reposition: I64,
    goals: I64,
    terminal: I64,
    visited: U8,
) -> tuple[I64, int, int]:
    """Cheapest sequence of moves from the start to any goal (plus its terminal cost).

    Args:
        nx, ny: Grid size (node ``(i, j)``, i along x).
        block_h: ``(ny, nx-1)``, 1 where the move ``(i, j) → (i+1, j)`` is blocked (both ways).
        block_v: ``(ny-1, nx)``, 1 where ``(i, j) → (i, j+1)`` is blocked.
        start_i, start_j, start_side: Start node and side state (``side_x*2 + side_y``; side 0:
            the MPMs rest on the − side of their stroke, where a + step starts).
        cost: ``(4, 2)`` cost of a move in each direction (+x, -x, +y, -y) with the MPMs on the
            - or + side of the other axis, ≥ 0.
        reposition: Extra cost of that move when the MPMs rest on the wrong side.
        goals: ``(k, 2)`` goal nodes.
        terminal: ``(k, 4)`` cost of ending at goal k in each side state (< 0: not allowed).
        visited: ``(ny, nx)`` zeros; set to 1 on every node expanded (diagnosis when none is found).

    Returns:
        The moves (direction indices, start to goal), the goal index reached (-1: none), and the
        number of states expanded.
    """
    n_states = nx * ny * 4
    g = np.full(n_states, np.int64(-1))
    parent = np.full(n_states, np.int64(-1))
    closed = np.zeros(n_states, dtype=np.uint8)
    goal_of = np.full(nx * ny, np.int64(-1))
    goal_min = np.empty(goals.shape[0], dtype=np.int64)
    cmin = np.empty(4, dtype=np.int64)
    for d in range(4):
        cmin[d] = min(cost[d, 0], cost[d, 1])
    for k in range(goals.shape[0]):
        goal_of[goals[k, 1] * nx + goals[k, 0]] = k
        m = np.int64(-1)
        for s in range(4):
            t = terminal[k, s]
            if t >= 0 and (m < 0 or t < m):
                m = t
        goal_min[k] = m if m >= 0 else 0
    cap = 1 << 16
    hf = np.empty(cap, dtype=np.int64)
    hh = np.empty(cap, dtype=np.int64)
    hs = np.empty(cap, dtype=np.int64)
    size = 0
    s0 = (start_j * nx + start_i) * 4 + start_side
    g[s0] = 0
    h0 = _heuristic(start_i, start_j, goals, goal_min, cmin)
    size = _push(hf, hh, hs, size, h0, h0, s0)
    expanded = 0
    found = -1
    while size > 0:
        state = hs[0]
        size = _pop(hf, hh, hs, size)
        if state >= n_states:  # a sink: the cheapest way to finish
            found = int(state - n_states)
            break
        if closed[state]:
            continue
        closed[state] = 1
        expanded += 1
        node = state // 4
        side = state % 4
        i = node % nx
        j = node // nx
        visited[j, i] = 1
        gs = g[state]
        k = goal_of[node]
        if k >= 0 and terminal[k, side] >= 0:
            hf, hh, hs = _ensure(hf, hh, hs, size)
            size = _push(hf, hh, hs, size, gs + terminal[k, side], 0, n_states + state)
        for d in range(4):
            if _blocked(i, j, d, nx, ny, block_h, block_v):
                continue
            ni = i + DI[d]
            nj = j + DJ[d]
            want = 0 if d % 2 == 0 else 1  # a + step starts from the - side and ends there again
            if d < 2:
                cur = side // 2
                wall = side % 2
                nside = want * 2 + wall
            else:
                cur = side % 2
                wall = side // 2
                nside = wall * 2 + want
            step_cost = cost[d, wall] + (reposition[d] if cur != want else 0)
            ns = (nj * nx + ni) * 4 + nside
            if closed[ns]:
                continue
            ng = gs + step_cost
            if g[ns] < 0 or ng < g[ns]:
                g[ns] = ng
                parent[ns] = state * 4 + d
                h = _heuristic(ni, nj, goals, goal_min, cmin)
                hf, hh, hs = _ensure(hf, hh, hs, size)
                size = _push(hf, hh, hs, size, ng + h, h, ns)
    if found < 0:
        return np.zeros(0, dtype=np.int64), -1, expanded
    # walk back from the goal state
    n = 0
    s = found
    while s != s0:
        n += 1
        s = int(parent[s] // 4)
    moves = np.empty(n, dtype=np.int64)
    s = found
    idx = n - 1
    while s != s0:
        moves[idx] = parent[s] % 4
        s = int(parent[s] // 4)
        idx -= 1
    return moves, goal_of[found // 4], expanded


@njit(cache=True)
def _ensure(hf: I64, hh: I64, hs: I64, size: int) -> tuple[I64, I64, I64]:
    """Room for one more entry: the heap's arrays doubled when full."""
    if size < hf.shape[0]:
        return hf, hh, hs
    cap = hf.shape[0] * 2
    nf = np.empty(cap, dtype=np.int64)
    nh = np.empty(cap, dtype=np.int64)
    ns = np.empty(cap, dtype=np.int64)
    nf[:size] = hf[:size]
    nh[:size] = hh[:size]
    ns[:size] = hs[:size]
    return nf, nh, ns

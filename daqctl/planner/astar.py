"""Grid A* over displacement steps ([DAA2x2] §4.2), compiled by numba.

States ``(node, side_x, side_y)``: where the object is and which side of its stroke the MPMs
rest on per axis (a reversal repositions them, and costs). Integer costs, several goals with
terminal costs, a consistent heuristic, blocking per move; the design is described in
docs/internals/planner.md.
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
#: Or-ed into a state's parent link once it is expanded.
CLOSED = np.int64(1) << 62


@njit(cache=True, inline="always")
def _less(heap: I64, a: int, b: int) -> bool:
    """Entry a before entry b: smaller f, then smaller h (the deeper state)."""
    return bool(heap[a, 0] < heap[b, 0] or (heap[a, 0] == heap[b, 0] and heap[a, 1] < heap[b, 1]))


@njit(cache=True, inline="always")
def _swap(heap: I64, a: int, b: int) -> None:
    for c in range(3):
        heap[a, c], heap[b, c] = heap[b, c], heap[a, c]


@njit(cache=True)
def _push(heap: I64, size: int, f: int, h: int, s: int) -> int:
    """Add (f, h, state) at ``size`` (the caller made room); returns the new size.

    A 4-ary heap: half the levels of a binary one, and the four children of an entry are
    neighbours in memory, so a sift touches fewer cache lines (the search is bound by them).
    """
    i = size
    heap[i, 0] = f
    heap[i, 1] = h
    heap[i, 2] = s
    while i > 0:
        p = (i - 1) // 4
        if not _less(heap, i, p):
            break
        _swap(heap, i, p)
        i = p
    return size + 1


@njit(cache=True)
def _pop(heap: I64, size: int) -> int:
    """Drop the first entry (read it before); returns the new size."""
    last = size - 1
    for c in range(3):
        heap[0, c] = heap[last, c]
    i = 0
    while True:
        first = 4 * i + 1
        if first >= last:
            break
        best = first
        for child in range(first + 1, min(first + 4, last)):
            if _less(heap, child, best):
                best = child
        if not _less(heap, best, i):
            break
        _swap(heap, i, best)
        i = best
    return last


@njit(cache=True)
def _grown(heap: I64, size: int) -> I64:
    """The heap with room for one more entry (doubled when full)."""
    if size < heap.shape[0]:
        return heap
    bigger = np.empty((heap.shape[0] * 2, 3), dtype=np.int64)
    bigger[:size] = heap[:size]
    return bigger


@njit(cache=True, inline="always")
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


@njit(cache=True, inline="always")
def _goal_at(i: int, j: int, goals: I64) -> int:
    """Index of the goal at node (i, j), -1 if none (a handful of goals: no look-up table)."""
    for k in range(goals.shape[0]):
        if goals[k, 0] == i and goals[k, 1] == j:
            return k
    return -1


@njit(cache=True, inline="always")
def _dominated(rec: I64, node: int, g: int, slack: int) -> bool:
    """Whether some reached state of ``node`` is cheaper than ``g`` by more than ``slack``."""
    for side in range(4):
        other = rec[node, side]
        if other >= 0 and g > other + slack:
            return True
    return False


@njit(cache=True, inline="always")
def _blocked(i: int, j: int, d: int, nx: int, ny: int, block_h: U8, block_v: U8) -> bool:
    if d == 0:
        return i + 1 >= nx or block_h[j, i] != 0
    if d == 1:
        return i - 1 < 0 or block_h[j, i - 1] != 0
    if d == 2:
        return j + 1 >= ny or block_v[j, i] != 0
    return j - 1 < 0 or block_v[j - 1, i] != 0


@njit(cache=True)
def _dominance_slack(cost: I64, reposition: I64, terminal: I64) -> int:
    """How much dearer than another state of its node a state may be and still lie on a cheapest
    path; -1: no pruning.

    When a move costs the same on both walls, two states of one node differ in what follows by at
    most one repositioning per axis and the spread of a goal's terminal costs, so a state dearer
    than another of its node by more than that is never on a cheaper path. Without that equality,
    or with a goal that some side states may not end at, nothing is pruned.
    """
    prune = True
    for d in range(4):
        prune = prune and cost[d, 0] == cost[d, 1]
    spread = 0
    for k in range(terminal.shape[0]):
        lo = terminal[k, 0]
        hi = terminal[k, 0]
        for s in range(4):
            lo = min(lo, terminal[k, s])
            hi = max(hi, terminal[k, s])
        if lo < 0 <= hi:
            prune = False
        spread = max(spread, hi - lo)
    return max(reposition[0], reposition[1]) + max(reposition[2], reposition[3]) + spread if prune else -1


@njit(cache=True)
def _goal_minima(terminal: I64) -> I64:
    """Each goal's cheapest terminal cost over the side states it may end in (0 if none)."""
    goal_min = np.empty(terminal.shape[0], dtype=np.int64)
    for k in range(terminal.shape[0]):
        m = -1
        for s in range(4):
            t = terminal[k, s]
            if t >= 0 and (m < 0 or t < m):
                m = t
        goal_min[k] = m if m >= 0 else 0
    return goal_min


@njit(cache=True)
def _walk_back(rec: I64, found: int, s0: int) -> I64:
    """The moves from state ``s0`` to the goal state ``found``, by the parent links in ``rec``."""
    n = 0
    s = found
    while s != s0:
        n += 1
        s = int((rec[s // 4, 4 + s % 4] & ~CLOSED) // 4)
    moves = np.empty(n, dtype=np.int64)
    s = found
    idx = n - 1
    while s != s0:
        link = rec[s // 4, 4 + s % 4] & ~CLOSED
        moves[idx] = link % 4
        s = int(link // 4)
        idx -= 1
    return moves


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
    # One 64-byte row per node, so a neighbour costs one cache miss: the g of each side state
    # (-1: not reached) and the parent link of each (parent*4 + move, CLOSED or-ed in once expanded).
    rec = np.full((nx * ny, 8), -1, dtype=np.int64)
    cmin = np.empty(4, dtype=np.int64)
    for d in range(4):
        cmin[d] = min(cost[d, 0], cost[d, 1])
    slack = _dominance_slack(cost, reposition, terminal)
    goal_min = _goal_minima(terminal)
    heap = np.empty((1 << 16, 3), dtype=np.int64)
    node0 = start_j * nx + start_i
    s0 = node0 * 4 + start_side
    rec[node0, start_side] = 0
    rec[node0, 4 + start_side] = 0
    h0 = _heuristic(start_i, start_j, goals, goal_min, cmin)
    size = _push(heap, 0, h0, h0, s0)
    expanded = 0
    found = -1
    while size > 0:
        state = heap[0, 2]
        size = _pop(heap, size)
        if state >= n_states:  # a sink: the cheapest way to finish
            found = int(state - n_states)
            break
        node = state // 4
        side = state % 4
        if rec[node, 4 + side] >= CLOSED:
            continue
        rec[node, 4 + side] |= CLOSED
        expanded += 1
        i = node % nx
        j = node // nx
        visited[j, i] = 1
        gs = rec[node, side]
        k = _goal_at(i, j, goals)
        if k >= 0 and terminal[k, side] >= 0:
            heap = _grown(heap, size)
            size = _push(heap, size, gs + terminal[k, side], 0, n_states + state)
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
            nn = nj * nx + ni
            if rec[nn, 4 + nside] >= CLOSED:
                continue
            ng = gs + cost[d, wall] + (reposition[d] if cur != want else 0)
            if slack >= 0 and _dominated(rec, nn, ng, slack):
                continue  # a state of that node already reached is cheaper by more than the slack
            if rec[nn, nside] < 0 or ng < rec[nn, nside]:
                rec[nn, nside] = ng
                rec[nn, 4 + nside] = state * 4 + d
                h = _heuristic(ni, nj, goals, goal_min, cmin)
                heap = _grown(heap, size)
                size = _push(heap, size, ng + h, h, nn * 4 + nside)
    if found < 0:
        return np.zeros(0, dtype=np.int64), -1, expanded
    moves = _walk_back(rec, found, s0)
    fnode = found // 4
    return moves, _goal_at(fnode % nx, fnode // nx, goals), expanded

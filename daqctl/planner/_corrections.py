"""Correction steps: from where a grid path is predicted to end to the target itself.

Each correction is the least-energy current the inverse model finds for its length; the
cheaper collision-free of x-then-y and y-then-x wins.
"""

from __future__ import annotations

import math

from daqctl.planner._context import PlanContext, Point, Step, add
from daqctl.planner._sides import Sides
from daqctl.planner.inverse import StepChoice, StepModel

#: Residuals below this are what no step corrects: half the smallest step of that direction.
_EPS = 1e-6


def corrections(ctx: PlanContext, k: int, p: Point, target: Point, sides: Sides) -> list[Step] | None:
    """The cheaper collision-free of x-then-y and y-then-x corrections from ``p`` to ``target``
    (``None``: neither)."""
    best: list[Step] | None = None
    best_e = math.inf
    for order in (("x", "y"), ("y", "x")):
        steps = _in_order(ctx, order, k, p, target, sides)
        if steps is None:
            continue
        e = sum(ctx.step_energy_a2s(s) for s in steps)
        if e < best_e - 1e-12:
            best, best_e = steps, e
    return best


def _in_order(
    ctx: PlanContext, order: tuple[str, str], k: int, p: Point, target: Point, sides: Sides
) -> list[Step] | None:
    """The corrections along one axis then the other, ``None`` if the table cannot or a move is blocked."""
    steps: list[Step] = []
    q = p
    cur = sides
    for axis in order:
        a = 0 if axis == "x" else 1
        choices = axis_correction(axis, target[a] - q[a], ctx.model, cur.wall(axis))
        if choices is None:
            return None
        for ch in choices:
            r = add(q, ch.expected_um)
            if ctx.segment_hits(q, r) is not None:
                return None
            steps.append(Step(ch, "correction", k, cur.wrong_for(axis, ch.direction), q, r))
            cur = cur.after(axis, ch.direction)
            q = r
    return steps


def axis_correction(axis: str, r: float, model: StepModel, wall: str) -> list[StepChoice] | None:
    """Steps along ``axis`` that move the object by ``r`` µm, the MPMs on ``wall`` of the other
    axis (``None``: the table cannot)."""
    if model.grid_um[axis] is None:
        return [] if abs(r) < 1.0 else None
    direction = "+" if r > 0 else "-"
    other = "-" if direction == "+" else "+"
    smin, smax = model.correction_range_um(axis, direction, wall)
    if abs(r) < smin / 2:
        return []
    out: list[StepChoice] = []
    rem = abs(r)
    grid = model.grid_steps[(axis, direction, wall)]
    while rem > smax + _EPS:  # longer than one step (the straightness error of a long path adds up)
        out.append(grid)
        rem -= grid.step_um
    if rem < smin / 2:
        return out
    ch = model.choice(axis, direction, rem, wall) if rem >= smin - _EPS else None
    if ch is not None:
        return [*out, ch]
    # shorter than the smallest step: overshoot, then come back by the smallest step the other way
    omin, _ = model.correction_range_um(axis, other, wall)
    back = model.choice(axis, other, omin, wall)
    fwd = model.choice(axis, direction, rem + omin, wall)
    if back is None or fwd is None:
        return None
    return [*out, fwd, back]


def replay(steps: list[Step], start: Point, sides: Sides) -> list[Step]:
    """The same steps made from ``start`` with the MPMs on ``sides`` (a node's corrections, shifted
    to where the object is predicted to be)."""
    out = []
    p = start
    cur = sides
    for s in steps:
        q = add(p, s.choice.expected_um)
        out.append(Step(s.choice, s.kind, s.target, cur.wrong_for(s.choice.axis, s.choice.direction), p, q))
        cur = cur.after(s.choice.axis, s.choice.direction)
        p = q
    return out

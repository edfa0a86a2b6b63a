"""Did the object move as its steps expect? The weak-move warning of a job's summary.

Why: a plate pushed to the edge of its reachable area ([DAA2x2]: only the MPMs under it move
it) stops moving while the steps still play; the job then "succeeds" with the plate moved
0 µm. The step table says how far each step should go (the displacement of one step at its
driving and holding current, [DAA2x2] Fig. 7); a job whose plate moved far less than that
sum gets a warning in its summary, saying by how much and what to look at.
"""

from __future__ import annotations

import itertools
import math

from daqctl.planner.geometry import Workspace
from daqctl.planner.table import StepTable
from daqctl.sequences import Sequence, StepItem

#: Below this expected motion (µm) nothing is said: a step or two below the table's resolution.
MIN_EXPECTED_UM = 20.0
#: A motion along the expected direction below this fraction of it is "far less".
WEAK_FRACTION = 0.25


def step_um(table: StepTable, axis: str, direction: str, driving_a: float, holding_a: float) -> float:
    """One step's displacement (µm, ≥ 0) from the table: its curve at the nearest holding current,
    linear between rows, 0 below the first row (under the driving threshold), the last row above."""
    holdings = table.holdings()
    if not holdings:
        return 0.0
    holding = min(holdings, key=lambda h: abs(h - holding_a))
    rows = table.curve(axis, direction, holding)
    if not rows or driving_a < rows[0].driving_a:
        return 0.0
    for lo, hi in itertools.pairwise(rows):
        if lo.driving_a <= driving_a <= hi.driving_a:
            span = hi.driving_a - lo.driving_a
            f = 0.0 if span <= 0 else (driving_a - lo.driving_a) / span
            return abs(lo.step_um + f * (hi.step_um - lo.step_um))
    return abs(rows[-1].step_um)


def expected_motion_um(sequence: Sequence, table: StepTable) -> tuple[tuple[float, float], int]:
    """The displacement ``(dx, dy)`` µm the sequence's step items expect, and how many steps they are."""
    dx = dy = 0.0
    n = 0
    for item in sequence.items:
        if not isinstance(item, StepItem):
            continue
        d = step_um(table, item.axis, item.direction, item.driving_a, item.holding_a) * item.repeat
        sign = 1.0 if item.direction == "+" else -1.0
        if item.axis == "x":
            dx += sign * d
        else:
            dy += sign * d
        n += item.repeat
    return (dx, dy), n


def weak_move_warning(
    expected_um: tuple[float, float],
    moved_um: tuple[float, float],
    steps: int,
    *,
    measured_by: str,
    workspace: Workspace | None = None,
) -> str | None:
    """A warning when the object moved, along what was expected, less than :data:`WEAK_FRACTION` of it."""
    e = math.hypot(*expected_um)
    if e < MIN_EXPECTED_UM or steps <= 0:
        return None
    along = (moved_um[0] * expected_um[0] + moved_um[1] * expected_um[1]) / e
    if along >= WEAK_FRACTION * e:
        return None
    where = ""
    if workspace is not None:
        x0, y0, x1, y1 = workspace.boundary_um
        where = f" (its centre may be in x {x0:.0f}…{x1:.0f} µm, y {y0:.0f}…{y1:.0f} µm)"
    return (
        f"weak move: the plate moved x {moved_um[0]:.1f} µm, y {moved_um[1]:.1f} µm ({measured_by}), "
        f"{max(0.0, along) / e * 100:.0f} % of the x {expected_um[0]:.0f} µm, y {expected_um[1]:.0f} µm "
        f"its {steps} steps expect (step table): it may be at the edge of its reachable area{where}, "
        "blocked, or the MPMs may not be where the service thinks; look at the rig view, or home the MPMs"
    )

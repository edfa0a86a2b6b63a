"""The inverse model: for a wanted axial displacement, the least-energy driving current that gives it.

[DAA2x2] §4.2 and §5.1: the step shrinks as the driving current grows, so a long step is cheap and a short,
precise one costs a high current; a target off the planner's grid is reached with a correction step whose current
this model finds. Energy of one step is Σ I²·t over every pulse played for it ([DAA2x2] Fig. 7).
How: docs/internals/planner.md."""

from __future__ import annotations

from dataclasses import dataclass

from daqctl.errors import PlanningError, Problem
from daqctl.planner.table import MOTION_UM, StepRow, StepTable
from daqctl.rig import PlannerConfig, Rig

DIRS: tuple[tuple[str, str], ...] = (("x", "+"), ("x", "-"), ("y", "+"), ("y", "-"))
SIDES: tuple[str, str] = ("-", "+")


@dataclass(frozen=True)
class StepChoice:
    """A step the model can make: its current and what the table says it does."""

    axis: str
    direction: str
    driving_a: float
    step_um: float
    cross_um: float

    @property
    def expected_um(self) -> tuple[float, float]:
        """``(dx, dy)`` the step is expected to move the object."""
        along = self.step_um if self.direction == "+" else -self.step_um
        return (along, self.cross_um) if self.axis == "x" else (self.cross_um, along)


@dataclass(frozen=True)
class Curve:
    """One axis, direction and other side at the trajectory's holding current: the rows the model may use."""

    axis: str
    direction: str
    side: str
    rows: tuple[StepRow, ...]
    reliable: tuple[bool, ...]

    @property
    def usable(self) -> list[StepRow]:
        """The reliable rows, by increasing current."""
        return [r for r, ok in zip(self.rows, self.reliable, strict=True) if ok]

    @property
    def max_step_um(self) -> float:
        """The largest reliable step (0 if none)."""
        return max((r.step_um for r in self.usable), default=0.0)

    @property
    def min_step_um(self) -> float:
        """The smallest reliable step (0 if none)."""
        return min((r.step_um for r in self.usable), default=0.0)

    def choice(self, step_um: float) -> StepChoice | None:
        """The least-energy current giving ``step_um``, by linear interpolation between two
        neighbouring reliable rows (or one row exactly); ``None`` outside the reliable range.

        The table may be non-monotone (measured points): every bracketing pair is considered
        and the lowest current wins, since E grows with I_d².
        """
        best: StepChoice | None = None
        rows, ok = self.rows, self.reliable
        for k, r in enumerate(rows):
            if not ok[k]:
                continue
            if r.step_um == step_um:
                c = StepChoice(self.axis, self.direction, r.driving_a, r.step_um, r.cross_um)
                if best is None or c.driving_a < best.driving_a:
                    best = c
            if k + 1 < len(rows) and ok[k + 1]:
                a, b = r, rows[k + 1]
                lo, hi = sorted((a.step_um, b.step_um))
                if lo <= step_um <= hi and a.step_um != b.step_um:
                    t = (step_um - a.step_um) / (b.step_um - a.step_um)
                    current = a.driving_a + t * (b.driving_a - a.driving_a)
                    cross = a.cross_um + t * (b.cross_um - a.cross_um)
                    if best is None or current < best.driving_a:
                        best = StepChoice(self.axis, self.direction, current, step_um, cross)
        return best


@dataclass(frozen=True)
class StepModel:
    """What the planner knows about one rig's steps at one holding current.

    Attributes:
        curves: Per ``(axis, direction, side)`` (side: of the other axis, ``-`` or ``+``).
        holding_a, return_a, pulse_ms, settle_ms: How every step is made.
        actuators: How many EDAs step together (n in the energy above).
        grid_um: Node spacing per axis (``None``: the table has no reliable step on that axis).
        grid_steps: The step of each direction at the grid spacing.
    """

    curves: dict[tuple[str, str, str], Curve]
    holding_a: float
    return_a: float
    pulse_ms: float
    settle_ms: float
    actuators: int
    grid_um: dict[str, float | None]
    grid_steps: dict[tuple[str, str, str], StepChoice]

    def step_energy_a2s(self, driving_a: float) -> float:
        """Σ I²·t of one step's driving, holding and return pulses, A²·s."""
        t = self.pulse_ms / 1000.0
        return t * self.actuators * (driving_a**2 + self.holding_a**2 + self.return_a**2)

    @property
    def reposition_a2s(self) -> float:
        """Σ I²·t of repositioning one MPM (one return-current pulse alone), A²·s."""
        return self.pulse_ms / 1000.0 * self.return_a**2

    def step_duration_s(self, repositioned: int) -> float:
        """How long one step plays: driving, one return per MPM, the repositionings, each with its settle."""
        return (1 + self.actuators + repositioned) * (self.pulse_ms + self.settle_ms) / 1000.0

    def correction_range_um(self, axis: str, direction: str, side: str) -> tuple[float, float]:
        """Smallest and largest step a correction along ``axis``/``direction`` can make on ``side``."""
        c = self.curves.get((axis, direction, side))
        return (0.0, 0.0) if c is None else (c.min_step_um, c.max_step_um)

    def choice(self, axis: str, direction: str, step_um: float, side: str) -> StepChoice | None:
        """The least-energy step of ``step_um`` along ``axis``/``direction`` on ``side`` (``None``: out of range)."""
        c = self.curves.get((axis, direction, side))
        return None if c is None else c.choice(step_um)


def build_model(table: StepTable, rig: Rig, holding_a: float, *, config: PlannerConfig | None = None) -> StepModel:
    """The step model of ``rig`` at ``holding_a`` from ``table``.

    Raises:
        PlanningError: the table has no rows at that holding current, or the rig's coil limits
            leave no usable current (the message says which).
    """
    cfg = config or rig.planner or PlannerConfig()
    if holding_a not in table.holdings():
        have = ", ".join(f"{h:g}" for h in table.holdings())
        raise PlanningError(
            f"the step table has no rows for a holding current of {holding_a:g} A (it has: {have} A)",
            [
                Problem(
                    loc="holding_a", message=f"no step table rows at {holding_a:g} A; it has {have} A", value=holding_a
                )
            ],
            code="trajectory.holding",
        )
    limit_a = min(rig.coil_limits(c.name).max_current_a for c in rig.coils if c.channel is not None)
    for what, current in (("holding_a", holding_a), ("return current", table.return_a)):
        if current > limit_a:
            raise PlanningError(
                f"{what} {current:g} A is above the rig's coil limit {limit_a:g} A",
                [Problem(loc="holding_a" if what == "holding_a" else "", message="over the coil limit", limit=limit_a)],
                code="trajectory.current",
            )
    curves: dict[tuple[str, str, str], Curve] = {}
    for (axis, direction), side in ((d, s) for d in DIRS for s in SIDES):
        rows = table.curve(axis, direction, holding_a, side)
        if not rows:
            continue
        moving = [r.driving_a for r in rows if r.step_um >= MOTION_UM]
        threshold = min(moving) if moving else float("inf")
        reliable = tuple(
            r.step_um >= MOTION_UM
            and (r.spread_um is None or r.spread_um <= cfg.reliable_spread * r.step_um)
            and r.driving_a >= threshold + cfg.threshold_margin_a - 1e-9
            and r.driving_a <= limit_a
            for r in rows
        )
        curves[(axis, direction, side)] = Curve(axis, direction, side, tuple(rows), reliable)
    grid_um: dict[str, float | None] = {}
    grid_steps: dict[tuple[str, str, str], StepChoice] = {}
    for axis in ("x", "y"):
        four = [curves.get((axis, d, s)) for d in ("+", "-") for s in SIDES]
        usable = [c for c in four if c is not None and c.usable]
        if len(usable) < 4:
            grid_um[axis] = None
            continue
        # one spacing for both directions and walls, so the grid is a lattice
        spacing = min(c.max_step_um for c in usable)
        grid_um[axis] = spacing
        for c in usable:
            ch = c.choice(spacing)
            assert ch is not None  # spacing is within every curve's reliable range
            grid_steps[(axis, c.direction, c.side)] = ch
    if all(v is None for v in grid_um.values()):
        raise PlanningError(
            f"the step table has no reliable step at {holding_a:g} A holding on either axis "
            f"(reliable: spread ≤ {cfg.reliable_spread:g} of the step, current ≥ {cfg.threshold_margin_a:g} A "
            "above the first that moved the plate)",
            code="trajectory.no_steps",
        )
    return StepModel(
        curves=curves,
        holding_a=holding_a,
        return_a=table.return_a,
        pulse_ms=table.pulse_ms,
        settle_ms=table.settle_ms,
        actuators=len(rig.array.actuators),
        grid_um=grid_um,
        grid_steps=grid_steps,
    )

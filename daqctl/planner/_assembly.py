"""The plan's document: the predicted steps as planned steps, their energy and duration, the table's summary."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from daqctl.planner._compile import compile_steps
from daqctl.planner._context import PlanContext, Step
from daqctl.planner._search import Route
from daqctl.planner.geometry import Inflated
from daqctl.planner.inverse import StepModel
from daqctl.planner.models import InflatedObstacle, Plan, PlanEnergy, PlannedStep, PlanTable
from daqctl.planner.table import StepTable
from daqctl.planner.trajectory import Trajectory


@dataclass
class _Tally:
    """The planned steps with what they cost: energy per kind of pulse, A²·s, and time, s."""

    steps: list[PlannedStep] = field(default_factory=list)
    driving: float = 0.0
    holding: float = 0.0
    returning: float = 0.0
    repositioning: float = 0.0
    duration_s: float = 0.0

    @classmethod
    def of(cls, ctx: PlanContext, steps: list[Step], home: str | None) -> _Tally:
        """The tally of ``steps``, after bringing every MPM ``home`` when given."""
        model = ctx.model
        tally = cls()
        if home is not None:  # two return-current pulses per MPM, one per axis
            tally.repositioning += 2 * model.actuators * model.reposition_a2s
            tally.duration_s += 2 * model.actuators * (model.pulse_ms + model.settle_ms) / 1000.0
        for s in steps:
            tally.add(ctx, s)
        return tally

    def add(self, ctx: PlanContext, s: Step) -> None:
        """Count one step and append it as planned."""
        model = ctx.model
        t = model.pulse_ms / 1000.0
        n = model.actuators
        ch = s.choice
        self.driving += t * n * ch.driving_a**2
        self.holding += t * n * model.holding_a**2
        self.returning += t * n * model.return_a**2
        self.repositioning += s.repositioned * model.reposition_a2s
        self.duration_s += model.step_duration_s(s.repositioned)
        self.steps.append(
            PlannedStep(
                axis=ch.axis,  # type: ignore[arg-type]  # "x" | "y" from DIRS
                direction=ch.direction,  # type: ignore[arg-type]  # "+" | "-" from DIRS
                driving_a=round(ch.driving_a, 4),
                holding_a=model.holding_a,
                return_a=model.return_a,
                expected_um=[ch.expected_um[0], ch.expected_um[1]],
                kind=s.kind,  # type: ignore[arg-type]  # "grid" | "correction"
                target=s.target,
                repositioned=s.repositioned,
                energy_a2s=ctx.step_energy_a2s(s),
            )
        )

    def energy(self) -> PlanEnergy:
        """The plan's energy, in total and per kind of pulse."""
        return PlanEnergy(
            total_a2s=self.driving + self.holding + self.returning + self.repositioning,
            driving_a2s=self.driving,
            holding_a2s=self.holding,
            return_a2s=self.returning,
            reposition_a2s=self.repositioning,
        )


def assemble(
    rig_name: str,
    table: StepTable,
    traj: Trajectory,
    ctx: PlanContext,
    object_um: tuple[float, float],
    route: Route,
    home: str | None,
    started: float,
) -> Plan:
    """The plan of ``route`` (``started``: :func:`time.perf_counter` when planning began)."""
    tally = _Tally.of(ctx, route.steps, home)
    end = route.steps[-1].end if route.steps else route.start
    last = route.targets[-1]
    return Plan(
        rig=rig_name,
        name=traj.name,
        start_um=list(route.start),
        targets_um=[list(p) for p in route.targets],
        object_um=list(object_um),
        safety_margin_um=traj.safety_margin_um,
        holding_a=traj.holding_a,
        objective=traj.objective,
        grid_um=[ctx.model.grid_um["x"], ctx.model.grid_um["y"]],
        boundary_um=list(ctx.workspace.boundary_um),
        obstacles=list(traj.obstacles),
        inflated_obstacles=inflated_models(ctx.inflated),
        steps=tally.steps,
        predicted_um=[list(route.start)] + [list(s.end) for s in route.steps],
        legs=route.legs,
        energy=tally.energy(),
        step_count=len(route.steps),
        duration_s=tally.duration_s,
        predicted_final_error_um=[last[0] - end[0], last[1] - end[1]],
        table=table_summary(table, ctx.model),
        search={"expanded_states": float(route.expanded), "time_ms": (time.perf_counter() - started) * 1000.0},
        home_corner=home,
        sequence=compile_steps(tally.steps, table, name=traj.name, home=home),
    )


def table_summary(table: StepTable, model: StepModel) -> PlanTable:
    """Which table the plan trusts, and the grid currents and correction ranges it took from it."""
    # keyed "x+ on y-": a +x step with the MPMs resting on the y- side of their stroke
    grid_currents = {_curve_key(a, d, w): round(ch.driving_a, 4) for (a, d, w), ch in model.grid_steps.items()}
    ranges = {_curve_key(a, d, w): [c.min_step_um, c.max_step_um] for (a, d, w), c in model.curves.items() if c.usable}
    return PlanTable(
        source=table.source(),
        sha256=table.digest,
        return_a=table.return_a,
        pulse_ms=table.pulse_ms,
        grid_currents_a=grid_currents,
        correction_range_um=ranges,
    )


def inflated_models(inflated: list[Inflated]) -> list[InflatedObstacle]:
    """The inflated obstacles as the plan's document shows them."""
    return [
        InflatedObstacle(
            obstacle=o.index,
            name=o.obstacle.name,
            outer_um=list(o.outer_um),
            corner_radius_um=o.radius_um,
            polygon_um=o.polygon_um(),
        )
        for o in inflated
    ]


def _curve_key(axis: str, direction: str, wall: str) -> str:
    return f"{axis}{direction} on {'y' if axis == 'x' else 'x'}{wall}"

"""The plan of several objects, as the CLI's ``--json``, ``POST /trajectories/plan`` and the Python client see it."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from daqctl.planner.models import InflatedObstacle, PlanTable
from daqctl.planner.trajectory import Obstacle


class ObjectStep(BaseModel):
    """One displacement step of one object: the EDAs under it driven in one window."""

    model_config = ConfigDict(extra="forbid")

    window: int = Field(description="index in windows of the window it is played in")
    axis: Literal["x", "y"]
    direction: Literal["+", "-"]
    driving_a: float
    holding_a: float
    return_a: float
    expected_um: list[float] = Field(description="[dx, dy] the step table says it moves the object")
    kind: Literal["grid", "correction"]
    target: int = Field(description="index in the object's targets_um this step heads to")
    actuators: list[str] = Field(description="the EDAs driven: every MPM the footprint touches, start and end")
    repositioned: int = Field(description="of them, MPMs repositioned first (a reversal)")


class ObjectLeg(BaseModel):
    """The steps of one object towards one of its targets."""

    model_config = ConfigDict(extra="forbid")

    target: int
    target_um: list[float]
    first_step: int
    step_count: int
    predicted_end_um: list[float]
    residual_um: list[float]


class ObjectPlan(BaseModel):
    """One object's part of a plan of several."""

    model_config = ConfigDict(extra="forbid")

    name: str
    object_um: list[float]
    start_um: list[float]
    first_target: int = Field(default=0, description="index in the document's targets of targets_um[0] (a re-plan)")
    targets_um: list[list[float]]
    boundary_um: list[float] = Field(description="[x0, y0, x1, y1]: where its centre may go")
    inflated_obstacles: list[InflatedObstacle]
    steps: list[ObjectStep]
    predicted_um: list[list[float]] = Field(description="its positions: the start, then after each of its steps")
    legs: list[ObjectLeg]
    step_count: int
    predicted_final_error_um: list[float]


class WindowEntry(BaseModel):
    """Who moves in a window: the object and the index of its step."""

    model_config = ConfigDict(extra="forbid")

    object: str
    step: int


class PlanWindow(BaseModel):
    """One pulse window: a driving pulse of the EDAs under each moving object, then each returns."""

    model_config = ConfigDict(extra="forbid")

    index: int
    moves: list[WindowEntry]
    duration_s: float


class MultiPlan(BaseModel):
    """Several objects' steps, windows and the core sequence they compile to (several objects planned together)."""

    model_config = ConfigDict(extra="forbid")

    kind: Literal["multi"] = "multi"
    rig: str
    name: str | None = None
    safety_margin_um: float
    holding_a: float
    grid_um: list[float] = Field(description="[dx, dy]: the grid step per axis")
    macro_steps: int = Field(description="grid steps per move of the search's lattice (windows per lattice move)")
    algorithm: str = Field(description="which planner found it: prioritised (order, start holds) or one at a time")
    order: list[str] = Field(description="the objects' priority order")
    obstacles: list[Obstacle]
    objects: list[ObjectPlan]
    windows: list[PlanWindow]
    window_count: int = Field(description="the makespan in windows")
    duration_s: float = Field(description="the makespan in seconds")
    one_at_a_time_windows: int = Field(
        description="the same steps one object a window: the makespan moving one at a time"
    )
    one_at_a_time_s: float
    smallest_gap_um: float | None = Field(
        description="smallest distance between two objects' footprints, swept over every window (null: one object)"
    )
    table: PlanTable
    search: dict[str, float] = Field(description="expanded states, attempts, planning time (ms)")
    home_corner: str | None = None
    sequence: dict[str, Any] | None = Field(description="the core sequence document (null when nothing moves)")

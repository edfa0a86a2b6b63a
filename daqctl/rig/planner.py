"""The ``[planner]`` table of a rig: where its step table is and how the planner may use it.

This module belongs to the configuration layer: it only *describes* what the trajectory
planner (:mod:`daqctl.planner`) reads from a rig. Every field is optional; a rig without the
table can still plan with a step table given on the command line.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, model_validator

Pos = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNeg = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]


class PlannerConfig(BaseModel):
    """How trajectories are planned on this rig ([DAA2x2] §4.2)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    #: Step table CSV (``daqctl step-table`` writes one), relative to the rig file's folder.
    step_table: Annotated[str, Field(min_length=1, max_length=1000)] | None = None
    #: Footprint of the conveyed object, mm (default: ``physics.plate.size_mm``).
    object_mm: tuple[NonNeg, NonNeg] | None = None
    #: Where the object's centre may go, ``[x0, y0, x1, y1]`` mm in the array's frame (default:
    #: every centre at which the object covers every MPM, or stays within them if smaller).
    boundary_mm: tuple[Finite, Finite, Finite, Finite] | None = None
    #: A table row is a reliable grid step only if its spread is at most this fraction of its step.
    reliable_spread: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)] = 0.15
    #: ... and its driving current at least this far above the smallest one that moved the
    #: plate: near that threshold a few % more friction stops the MPMs ([DAA2x2] §5.1, Fig. 9).
    threshold_margin_a: Annotated[float, Field(ge=0, le=5, allow_inf_nan=False)] = 0.5

    @model_validator(mode="after")
    def _boundary_ordered(self) -> PlannerConfig:
        b = self.boundary_mm
        if b is not None and not (b[0] < b[2] and b[1] < b[3]):
            raise ValueError("boundary_mm: must be [x0, y0, x1, y1] with x0 < x1 and y0 < y1")
        return self

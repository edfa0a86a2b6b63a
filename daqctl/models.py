"""Result models shared by the CLI's ``--json``, the REST API and the Python client."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class PlateMotion(BaseModel):
    """The simulated plate's motion over a sequence (what a lab's camera would measure)."""

    model_config = ConfigDict(extra="allow")

    displacement_um: list[float] = Field(description="[dx, dy] over the whole sequence, µm")
    steps_um: list[list[float]] = Field(description="[dx, dy] of each displacement step incl. its return phase")
    final_position_um: list[float] | None = Field(default=None, description="[x, y] after the sequence, from the start")
    camera_position_um: list[float] | None = Field(
        default=None, description="[x, y] as the simulated camera reads it (resolution, seeded noise)"
    )
    final_rotation_mrad: float | None = Field(
        default=None, description="the plate's turn about z since it started, counter-clockwise positive"
    )


class CameraReading(BaseModel):
    """A position the closed loop measured and re-planned from."""

    model_config = ConfigDict(extra="forbid")

    after_step: int = Field(description="steps played before it (0: the start)")
    position_um: list[float]
    by: str = Field(description="simulated camera, or the token that posted it")


class TrajectoryResult(BaseModel):
    """What a trajectory did, step by step (a trajectory job's summary, ``daqctl plan --run``)."""

    model_config = ConfigDict(extra="forbid")

    targets_um: list[list[float]]
    start_um: list[float]
    predicted_um: list[list[float]] = Field(
        description="the start, then after each played step: where the plan in force expected it"
    )
    measured_um: list[list[float] | None] = Field(
        description="the start, then after each played step: the simulated plate (null where not measured)"
    )
    camera_um: list[CameraReading] = Field(default_factory=list, description="readings the closed loop used")
    final_position_um: list[float] | None = Field(description="measured at the end")
    final_error_um: list[float] | None = Field(description="[ex, ey] = last target − final position")
    step_end_rmse_um: list[float] | None = Field(
        default=None, description="[x, y] RMSE of the measured step ends against the predicted ones"
    )
    steps: int = Field(description="displacement steps played")
    tolerance_um: float | None = Field(default=None, description="the trajectory's tolerance_um, each axis")
    reached: bool | None = Field(
        default=None, description="the final error is within tolerance_um on both axes (null: not measured)"
    )
    replans: int = Field(description="re-plans from a measured position (closed loop)")
    replan_every_steps: int | None = None
    energy_a2s: float = Field(description="Σ I²·t of the played steps as planned, A²·s")
    cooling_wait_s: float = Field(default=0.0, description="0 V waits the thermal interlocks asked for")


class ObjectRunResult(BaseModel):
    """What one object of several did (a trajectory of several objects)."""

    model_config = ConfigDict(extra="forbid")

    name: str
    targets_um: list[list[float]]
    start_um: list[float]
    predicted_um: list[list[float]] = Field(description="the start, then after each played chunk: where planned")
    measured_um: list[list[float] | None] = Field(description="the same moments: the simulated plate (null: unknown)")
    camera_um: list[list[float]] = Field(default_factory=list, description="its camera readings the closed loop used")
    final_position_um: list[float] | None
    final_error_um: list[float] | None = Field(description="[ex, ey] = last target − final position")
    steps: int
    reached: bool | None = Field(description="within tolerance_um on both axes (null: not measured)")


class MultiTrajectoryResult(BaseModel):
    """What several objects planned together did: each object's path, and the windows played."""

    model_config = ConfigDict(extra="forbid")

    objects: list[ObjectRunResult]
    windows: int = Field(description="pulse windows played (corrections included)")
    planned_windows: int = Field(description="the first plan's makespan, windows")
    one_at_a_time_windows: int = Field(description="the first plan's steps one object a window")
    replans: int
    replan_every_steps: int | None = None
    tolerance_um: float
    cooling_wait_s: float = 0.0
    algorithm: str


class CardReport(BaseModel):
    """One card of a rig of several PCI-6733: its part, and (after a run) where its generation started."""

    model_config = ConfigDict(extra="forbid")

    device: str
    role: Literal["master", "slave"]
    channels: list[str] = Field(description="the rig's channels on this card (Dev2/ao3)")
    start_sample: int | None = Field(
        default=None,
        description="after a run: the sample of the master's clock on which the card's first sample played "
        "(0 for every card started by the master's start trigger); null: it never started, or nothing was played",
    )
    first_driven_sample: int | None = Field(
        default=None,
        description="after a run on the simulated cards: the sample of the master's clock on which the card first "
        "played off 0 V, as the card played it; null: it played only 0 V, or the card cannot tell (an NI card)",
    )
    outputs: str | None = Field(default=None, description="after a run: zero | unknown | driven, this card's own")


class SequenceSummary(BaseModel):
    """What a sequence does (validate) or did (run)."""

    model_config = ConfigDict(extra="forbid")

    duration_s: float
    samples_per_channel: int
    sample_rate_hz: float
    pulse_count: int
    ramp_count: int
    step_count: int
    channels: list[str]
    peak_current_a: dict[str, float]
    i2t_headroom: dict[str, float] = Field(description="fraction of each coil's I²t budget left at its lowest")
    duty_peak: dict[str, float]
    initial_corners: dict[str, str | None] = Field(description="each MPM's corner before; null: not known")
    final_corners: dict[str, str | None] = Field(description="each MPM's corner after; null: not known")
    outcome: str | None = Field(
        default=None,
        description="completed | aborted, after a run; off_target: a trajectory that played whole but ended "
        "farther than its tolerance_um from the last target",
    )
    plate: PlateMotion | None = None
    simulated_corners: dict[str, str] | None = None
    estop_latched: bool | None = Field(
        default=None, description="validate only: the e-stop is latched, so a job of it would be held until reset"
    )
    trajectory: TrajectoryResult | None = Field(default=None, description="a trajectory's positions, step by step")
    multi_trajectory: MultiTrajectoryResult | None = Field(
        default=None, description="several objects' positions, chunk by chunk"
    )
    warnings: list[str] = Field(
        default_factory=list,
        description="after a run: what played but looks wrong (the plate moved far less than its steps expect)",
    )
    cards: list[CardReport] | None = Field(
        default=None, description="a rig of several cards: each card, the master first (null: one card)"
    )


class Located(BaseModel):
    """One located problem (item index, field, coil, limit)."""

    loc: str
    message: str
    value: object | None = None
    limit: object | None = None

"""Wire models of the service, shared by the REST API and the Python client (one definition of each)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from daqctl.control import Outputs
from daqctl.errors import DaqctlError
from daqctl.models import Located, SequenceSummary
from daqctl.planner.trajectory import AnyTrajectory
from daqctl.sequences import Sequence

JobState = Literal["queued", "running", "succeeded", "failed", "cancelled", "interrupted"]
#: States a job never leaves.
TERMINAL_STATES: frozenset[str] = frozenset({"succeeded", "failed", "cancelled", "interrupted"})
Role = Literal["viewer", "camera", "operator"]


class ErrorInfo(BaseModel):
    """Why something failed: a stable code, one line a lab user can act on, and every located problem."""

    model_config = ConfigDict(extra="forbid")

    code: str = Field(description="stable machine-readable code, e.g. interlock.tripped")
    message: str
    problems: list[Located] = Field(default_factory=list)

    @classmethod
    def from_error(cls, err: DaqctlError) -> ErrorInfo:
        """The wire form of a daqctl error (the same shape for a 4xx body and a failed job)."""
        return cls(
            code=err.code, message=err.message, problems=[Located.model_validate(p.as_dict()) for p in err.problems]
        )


class ErrorBody(BaseModel):
    """Body of every 4xx/5xx response."""

    model_config = ConfigDict(extra="forbid")

    error: ErrorInfo


class JobRequest(BaseModel):
    """``POST /jobs`` and ``POST /sequences/validate``: one sequence document."""

    model_config = ConfigDict(extra="forbid")

    sequence: Sequence


def _exactly_one_schema(schema: dict[str, Any], cls: type) -> None:
    """``sequence`` and ``trajectory``: each its document (not null), exactly one of them present."""
    for name in ("sequence", "trajectory"):
        prop = schema["properties"][name]
        branches = prop.pop("anyOf", [])
        prop.pop("default", None)
        prop.update(next(b for b in branches if b.get("type") != "null"))
    schema["oneOf"] = [{"required": ["sequence"]}, {"required": ["trajectory"]}]


class SubmitRequest(BaseModel):
    """``POST /jobs``: exactly one of a sequence document or a trajectory document."""

    # the schema says "exactly one, never null" too, so a client (and the fuzzer) builds bodies that
    # mean one thing only
    model_config = ConfigDict(extra="forbid", json_schema_extra=_exactly_one_schema)

    sequence: Sequence | None = None
    trajectory: AnyTrajectory | None = None

    @model_validator(mode="after")
    def _exactly_one(self) -> SubmitRequest:
        # (an "after" check: a "before" validator would make strict JSON validation refuse [x, y] pairs)
        for name in ("sequence", "trajectory"):
            if name in self.model_fields_set and getattr(self, name) is None:
                raise ValueError(f"{name}: leave it out rather than null")
        if (self.sequence is None) == (self.trajectory is None):
            raise ValueError("give exactly one of sequence or trajectory")
        return self


class PlanRequest(BaseModel):
    """``POST /trajectories/plan``: one trajectory document (of one object, or of several: ``objects``)."""

    model_config = ConfigDict(extra="forbid")

    trajectory: AnyTrajectory


class JobAccepted(BaseModel):
    """The answer to a submission: the job is in the journal and queued (or was, for a repeated key)."""

    id: str
    state: JobState


class Job(BaseModel):
    """A job as the journal keeps it."""

    id: str
    state: JobState
    name: str | None = Field(default=None, description="the sequence's name, if it has one")
    submitted_by: str | None = None
    idempotency_key: str | None = None
    created_at: str = Field(description="ISO 8601 UTC")
    started_at: str | None = None
    finished_at: str | None = None
    summary: SequenceSummary | None = Field(
        default=None, description="after a run; its `plate` field is the measured plate motion in simulation"
    )
    error: ErrorInfo | None = None
    sequence: dict[str, Any] | None = Field(default=None, description="the submitted document (GET /jobs/{id})")
    trajectory: dict[str, Any] | None = Field(
        default=None, description="a trajectory job's submitted trajectory document (GET /jobs/{id})"
    )


class JobList(BaseModel):
    """A page of jobs, newest first."""

    jobs: list[Job]
    total: int = Field(description="jobs in the journal matching the filter")


class CardStatus(BaseModel):
    """One card of a rig of several, in ``GET /status``."""

    model_config = ConfigDict(extra="forbid")

    device: str
    role: Literal["master", "slave"]
    state: str = Field(description="the card's driver: closed | idle | configured | running | done")
    outputs: Outputs = Field(description="this card's own outputs, as the last call that set them left them")


class ServiceStatus(BaseModel):
    """``GET /status``: the rig, the e-stop, the queue, the coils' thermal headroom and the MPMs' corners."""

    model_config = ConfigDict(extra="allow")

    backend: str
    rig: str
    ready: bool
    estop_latched: bool
    estop_reason: str | None = None
    outputs: Outputs = Field(
        description="zero: confirmed 0 V on every channel; driven: a generation is playing; unknown: a zero "
        "failed or has not returned (the e-stop then stays latched until a zero succeeds)"
    )
    running_job: str | None = None
    running_progress: float | None = Field(
        default=None, description="fraction (0-1) of the running job's samples generated so far"
    )
    running_duration_s: float | None = Field(default=None, description="device time the running job lasts")
    queue_length: int
    i2t_headroom: dict[str, float]
    corners: dict[str, str | None] = Field(description="each MPM's tracked corner; null: not known (after a crash)")
    pulses_played: int
    interlock_trips: int
    estops: int
    last_estop_to_zero_s: float | None = None
    plate_position_um: list[float] | None = Field(default=None, description="simulator only")
    plate_rotation_mrad: float | None = Field(
        default=None, description="simulator only: the plate's turn about z since start, counter-clockwise positive"
    )
    simulated_corners: dict[str, str] | None = Field(default=None, description="simulator only")
    outputs_v: dict[str, float] | None = Field(
        default=None, description="simulator only: the voltage each channel generates now"
    )
    cards: list[CardStatus] | None = Field(
        default=None, description="a rig of several cards: each card, the master first; outputs is zero only if all are"
    )


class EStopRequest(BaseModel):
    """Optional body of ``POST /estop``."""

    model_config = ConfigDict(extra="forbid")

    reason: str | None = Field(default=None, max_length=200)


class EStopResult(BaseModel):
    """What an e-stop did: always latched; the outputs as far as the hardware confirmed them."""

    latched: bool
    reason: str | None
    outputs: Outputs = Field(
        description="zero: the abort and 0 V write succeeded; unknown: the zero failed or did not return in time "
        "(the e-stop stays latched; an `outputs` event follows a late zero)"
    )
    outputs_zeroed_s: float | None = Field(
        description="time from the e-stop's arrival to confirmed 0 V on every channel (null unless outputs is zero)"
    )
    zero_error: str | None = Field(default=None, description="why the outputs are not confirmed at 0 V")
    aborted_job: str | None = None
    failed_jobs: list[str] = Field(
        default_factory=list,
        description="the jobs queued before the e-stop, failed with its commit (empty until journaled)",
    )
    journaled: bool = Field(
        description="the latch is committed to the journal; false: it holds in memory (the queued jobs never "
        "play) and is committed in the background as soon as the journal can be written"
    )


class WatchdogHealth(BaseModel):
    """The dead-man watchdog of a real card: it zeros the card if the service dies."""

    state: Literal["armed", "starting", "down"] = Field(
        description="armed: it zeros the card if this process dies; starting: not armed yet; down: gone or "
        "hung — every job is refused (the e-stop works either way)"
    )
    pid: int | None = Field(default=None, description="its process, when spawned by the service")
    detail: str


class Health(BaseModel):
    """Liveness, the e-stop's own listener, and the dead-man watchdog."""

    status: Literal["ok"] = "ok"
    version: str
    estop_url: str | None = Field(
        default=None,
        description="POST the e-stop here: a listener of its own that never queues behind ordinary requests "
        "(CORS allows the main port's page); POST /api/v1/estop on this port is the fallback",
    )
    watchdog: WatchdogHealth | None = Field(
        default=None, description="the dead-man watchdog of a real card (absent on the simulator)"
    )


# ---- the payloads of ``GET /events`` (the ``data`` of each kind of event) -------------------


class TrajectoryEvent(BaseModel):
    """``event: trajectory``: a trajectory job played one more step (predicted and measured position)."""

    model_config = ConfigDict(extra="forbid")

    job_id: str
    step: int = Field(description="steps played so far (1 = the first)")
    steps_total: int = Field(description="played + still planned (a closed loop's re-plans change it)")
    target: int = Field(description="index in targets_um the step heads to")
    targets_total: int | None = Field(default=None, description="how many targets the trajectory visits")
    predicted_um: list[float] = Field(description="[x, y] where the plan expected the object after it")
    measured_um: list[float] | None = Field(description="[x, y] the simulated plate after it (null on a real rig)")


class TrajectoryWindowsEvent(BaseModel):
    """``event: trajectory_windows``: a trajectory job of several objects played one more chunk of windows."""

    model_config = ConfigDict(extra="forbid")

    job_id: str
    windows: int = Field(description="pulse windows played so far")
    windows_total: int = Field(description="played + still planned (a closed loop's re-plans change it)")
    predicted_um: dict[str, list[float]] = Field(description="each object's [x, y] where the plan expected it now")
    measured_um: dict[str, list[float] | None] = Field(
        description="each object's [x, y], the simulated plate now (null: not measured, e.g. on a real rig)"
    )


class PositionRequest(BaseModel):
    """``POST /positions``: the object's centre as a camera process measured it, µm in the array's frame."""

    model_config = ConfigDict(extra="forbid")

    position_um: tuple[
        Annotated[float, Field(ge=-1e7, le=1e7, allow_inf_nan=False)],
        Annotated[float, Field(ge=-1e7, le=1e7, allow_inf_nan=False)],
    ]


class PositionReport(BaseModel):
    """The last known position of the object."""

    position_um: list[float] | None = Field(description="null: none known yet")
    by: str | None = Field(default=None, description="simulated camera, or the token that posted it")
    age_s: float | None = Field(default=None, description="seconds since it was taken")
    source: Literal["simulated camera", "posted"] = Field(description="what closed loops use on this service")


class JobEvent(BaseModel):
    """``event: job``: a job changed state (committed to the journal before it is announced)."""

    model_config = ConfigDict(extra="forbid")

    id: str
    state: JobState
    error: ErrorInfo | None = None
    outcome: str | None = Field(default=None, description="completed | aborted, once it has played")
    pulses: int | None = Field(default=None, description="pulses in its summary, once it has played")


class EStopEvent(BaseModel):
    """``event: estop``: the e-stop latched (an operator, or a fault: ``by: "fault"``); the outputs as confirmed."""

    model_config = ConfigDict(extra="forbid")

    latched: Literal[True]
    reason: str | None
    outputs: Outputs
    outputs_zeroed_s: float | None
    zero_error: str | None = None
    aborted_job: str | None
    by: str
    journaled: bool = Field(
        description="the latch was committed to the journal when this was sent; false: it is committed in the "
        "background, and the jobs it fails are announced (`job` events) once it is"
    )


class OutputsEvent(BaseModel):
    """``event: outputs``: what the outputs are known to be changed (a job played or ended, a late zero returned)."""

    model_config = ConfigDict(extra="forbid")

    outputs: Outputs


class EStopResetEvent(BaseModel):
    """``event: estop_reset``: an operator cleared the e-stop."""

    model_config = ConfigDict(extra="forbid")

    latched: Literal[False]
    previous_reason: str | None
    by: str


class InterlockEvent(BaseModel):
    """``event: interlock``: an interlock refused a sequence (validate, submit or right before it played)."""

    model_config = ConfigDict(extra="forbid")

    source: Literal["validate", "submit", "run"]
    job_id: str | None
    code: str
    message: str
    problems: list[Located] = Field(default_factory=list)


class WhoAmI(BaseModel):
    """``GET /whoami``: the token's holder and role."""

    name: str
    role: Role


class RigActuator(BaseModel):
    """One EDA of the array: where it sits and the coils under its MPM."""

    id: str
    position_mm: list[float]
    coils: list[str]


class RigCoil(BaseModel):
    """One coil: its channel (``None``: unwired), wiring sign, current limit and converter (I = gain·V + offset)."""

    name: str
    channel: str | None
    sign: int
    max_current_a: float
    gain_a_per_v: float | None = None
    offset_a: float | None = None


class RigInfo(BaseModel):
    """``GET /rig``: the array's layout, for a live view (the full rig file stays on the service)."""

    name: str
    description: str
    channels: list[str]
    pitch_mm: float
    stroke_mm: float | None = Field(default=None, description="the MPM's stroke in its cavity (simulator rigs)")
    actuators: list[RigActuator]
    coils: list[RigCoil]
    max_duty: float
    plate_size_mm: list[float] | None = Field(default=None, description="simulator only")
    plate_start_mm: list[float] | None = Field(default=None, description="simulator only: the plate's centre at 0 µm")
    reachable_um: list[float] | None = Field(
        default=None,
        description="[x0, y0, x1, y1] µm, array frame: where the conveyed object's centre may go (the planner's "
        "boundary; null: the rig names no conveyed object)",
    )

"""The trajectory document: where the object is, where it must go, what to avoid (JSON; CLI, REST, page).

Positions are the object's centre in µm in the array's frame. Checked here: types, finiteness, the rectangles'
corners, unknown fields; what depends on the rig and the step table is checked by the planner.
How: docs/internals/planner.md."""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Annotated, Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Discriminator, Field, Tag, ValidationError, model_validator

from daqctl.errors import PlanningError, Problem
from daqctl.jsonio import loads_strict
from daqctl.rig import validation_problems

#: Largest coordinate accepted, µm (10 m): a typo in units is caught here.
MAX_UM = 1e7

Um = Annotated[float, Field(ge=-MAX_UM, le=MAX_UM, allow_inf_nan=False)]
PosUm = Annotated[float, Field(gt=0, le=MAX_UM, allow_inf_nan=False)]
Point = tuple[Um, Um]


class Obstacle(BaseModel):
    """A region the object's footprint must stay out of: a rectangle or a circle, µm."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    #: ``[x0, y0, x1, y1]`` with x0 < x1, y0 < y1.
    rect_um: tuple[Um, Um, Um, Um] | None = None
    #: ``[cx, cy, r]``.
    circle_um: tuple[Um, Um, PosUm] | None = None
    #: A label for messages and the page ("screw", "gripper").
    name: Annotated[str, Field(min_length=1, max_length=100)] | None = None

    @model_validator(mode="after")
    def _one_shape(self) -> Obstacle:
        if (self.rect_um is None) == (self.circle_um is None):
            raise ValueError("give exactly one of rect_um or circle_um")
        r = self.rect_um
        if r is not None and not (r[0] < r[2] and r[1] < r[3]):
            raise ValueError("rect_um: must be [x0, y0, x1, y1] with x0 < x1 and y0 < y1")
        return self

    def describe(self, index: int) -> str:
        """``obstacles[1] 'screw' (circle at (3000, 3000) µm, r 500 µm)`` for messages."""
        label = f"obstacles[{index}]" + (f" {self.name!r}" if self.name else "")
        if self.rect_um is not None:
            x0, y0, x1, y1 = self.rect_um
            return f"{label} (rectangle [{x0:g}, {y0:g}, {x1:g}, {y1:g}] µm)"
        assert self.circle_um is not None
        cx, cy, rr = self.circle_um
        return f"{label} (circle at ({cx:g}, {cy:g}) µm, r {rr:g} µm)"


_Doc = TypeVar("_Doc", bound=BaseModel)


class Trajectory(BaseModel):
    """Targets to visit in order, obstacles to avoid, and how to drive ([DAA2x2] §4.2)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: Annotated[str, Field(max_length=200)] | None = None
    #: Where the object's centre is now; omit it when the service knows the plate's position.
    start_um: Point | None = None
    targets_um: list[Point] = Field(min_length=1, max_length=1000)
    obstacles: list[Obstacle] = Field(default_factory=list, max_length=200)
    #: Distance the object's footprint keeps from every obstacle (1 mm in [DAA2x2] Fig. 8).
    safety_margin_um: Annotated[float, Field(ge=0, le=MAX_UM, allow_inf_nan=False)] = 1000.0
    #: Holding current of every step (1 A in [DAA2x2] §5.3–5.4: straighter steps).
    holding_a: Annotated[float, Field(ge=0, le=10, allow_inf_nan=False)] = 1.0
    #: The object's footprint ``[w, h]`` µm (default: the rig's conveyed object; ``[0, 0]``: a point).
    object_um: tuple[Annotated[float, Field(ge=0, le=MAX_UM)], Annotated[float, Field(ge=0, le=MAX_UM)]] | None = None
    #: Closed loop: measure the position after every N steps and re-plan the rest from it.
    replan_every_steps: Annotated[int, Field(ge=1, le=100_000)] | None = None
    #: How far (each axis) the object may end from the last target for the trajectory to count as
    #: reached; beyond it the job ends ``off_target``, not as a success. 100 µm is about one
    #: displacement step ([DAA2x2] §5.2: x 121 µm, y 100 µm model steps) and three times the
    #: final errors [DAA2x2] reports (rectangle (−12.6, −15.5) µm, "UTC" (11.8, 31.8) µm).
    tolerance_um: PosUm = 100.0
    #: What the search minimises: ``energy`` (Σ I²·t, ties by step count) or ``steps`` (ties by energy).
    objective: Literal["energy", "steps"] = "energy"


def parse_trajectory(data: object, source: str = "<trajectory>") -> Trajectory:
    """Validate a decoded JSON document as a :class:`Trajectory`, in strict mode.

    Strict: ``"3"`` is not 3 µm and ``true`` is not 1 A; a document means one thing only.

    Raises:
        PlanningError: one problem per fault, located as ``targets_um[2][0]``.
    """
    try:
        text = json.dumps(data, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise PlanningError(
            f"{source}: not a JSON document: {e}", [Problem(loc="", message=str(e))], code="trajectory.json"
        ) from None
    return _validate(text, source, Trajectory)


def _validate(text: str | bytes, source: str, model: type[_Doc]) -> _Doc:
    """``text`` read strictly as ``model`` (one object or several); its problems as one PlanningError."""
    try:
        return model.model_validate_json(text, strict=True)
    except ValidationError as e:
        problems = validation_problems(e)
        raise PlanningError(
            f"{source}: invalid trajectory ({len(problems)} problem(s))", problems, code="trajectory.invalid"
        ) from None


def parse_trajectory_json(text: str | bytes, source: str = "<trajectory>") -> Trajectory:
    """Parse JSON text with the one strict reader (duplicate keys, NaN/Infinity refused, located)
    and validate it strictly as a :class:`Trajectory`.

    Raises:
        JsonInputError: the text is not JSON that reads one way only.
        PlanningError: the document is not a valid trajectory.
    """
    loads_strict(text, source)
    return _validate(text, source, Trajectory)


# ---- several objects planned together ----------------------------------------------------------

#: The fields of a one-object document that a document of several objects gives per object instead.
ONE_OBJECT_FIELDS = ("start_um", "targets_um", "object_um", "objective")


class ObjectSpec(BaseModel):
    """One object of a document of several: its name, where it is, where it must go, its footprint."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    #: The object's name: on the simulator, the ``[[physics.plates]]`` plate it is.
    name: Annotated[str, Field(min_length=1, max_length=100)]
    #: Where its centre is now (omit it where a position is known: the simulator's plate).
    start_um: Point | None = None
    targets_um: list[Point] = Field(min_length=1, max_length=1000)
    #: Its footprint ``[w, h]`` µm (default: the simulated plate of that name, else the rig's object).
    object_um: tuple[Annotated[float, Field(gt=0, le=MAX_UM)], Annotated[float, Field(gt=0, le=MAX_UM)]] | None = None


class MultiTrajectory(BaseModel):
    """Several objects, each with its targets, planned together; one margin between objects and to obstacles."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: Annotated[str, Field(max_length=200)] | None = None
    objects: list[ObjectSpec] = Field(min_length=1, max_length=16)
    obstacles: list[Obstacle] = Field(default_factory=list, max_length=200)
    #: Distance every object's footprint keeps from every other's and from every obstacle, µm.
    safety_margin_um: Annotated[float, Field(ge=0, le=MAX_UM, allow_inf_nan=False)] = 1000.0
    holding_a: Annotated[float, Field(ge=0, le=10, allow_inf_nan=False)] = 1.0
    #: Closed loop: measure every object after every N windows and re-plan the rest from there.
    replan_every_steps: Annotated[int, Field(ge=1, le=100_000)] | None = None
    tolerance_um: PosUm = 100.0

    @model_validator(mode="after")
    def _names_unique(self) -> MultiTrajectory:
        names = [o.name for o in self.objects]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"objects: the name(s) {', '.join(repr(n) for n in dup)} appear more than once")
        return self


class _BothGiven(BaseModel):
    """A document giving ``objects`` and a one-object field: refused, naming both (never read as either)."""

    @model_validator(mode="before")
    @classmethod
    def _refuse(cls, data: Any) -> Any:
        both = [f for f in ONE_OBJECT_FIELDS if isinstance(data, dict) and f in data]
        raise ValueError(
            f"give either objects (several objects) or {', '.join(both)} (one object), not both: a document of "
            "several objects gives each object's start_um, targets_um and object_um inside objects"
        )


def _which(v: Any) -> str:
    """``multi`` for a document (or model) of several objects, ``both`` for one mixing the two, else ``one``."""
    if isinstance(v, MultiTrajectory):
        return _MULTI
    if isinstance(v, dict) and "objects" in v:
        return _BOTH if any(f in v for f in ONE_OBJECT_FIELDS) else _MULTI
    return _ONE


# The union's tags. Pydantic puts a tag in every error's location; the readers of errors drop location
# segments named "function-…" (pydantic's own validators' names), so these do not show: a problem reads
# ``trajectory.holding_a``, as before there were two kinds of document.
_ONE, _MULTI, _BOTH = "function-one", "function-multi", "function-both"


if TYPE_CHECKING:  # what a validated body holds (a _BothGiven never validates)
    AnyTrajectory = Trajectory | MultiTrajectory
else:
    #: A trajectory document of one object or of several, told apart by ``objects`` (request bodies).
    AnyTrajectory = Annotated[
        Annotated[Trajectory, Tag(_ONE)] | Annotated[MultiTrajectory, Tag(_MULTI)] | Annotated[_BothGiven, Tag(_BOTH)],
        Discriminator(_which),
    ]


def parse_trajectory_document(data: object, source: str = "<trajectory>") -> Trajectory | MultiTrajectory:
    """A trajectory document of one object (:class:`Trajectory`) or of several (``objects``: :class:`MultiTrajectory`).

    One way only: a document giving ``objects`` and a one-object field (``targets_um`` …) is
    refused naming both, not read as either.

    Raises:
        PlanningError: located problems.
    """
    if isinstance(data, dict) and "objects" in data:
        both = [f for f in ONE_OBJECT_FIELDS if f in data]
        if both:
            problems = [
                Problem(loc=f, message=f"give either objects (several objects) or {f} (one object), not both")
                for f in both
            ]
            raise PlanningError(
                f"{source}: the document gives both objects and {', '.join(both)}: a document of several objects "
                "gives each object's start_um, targets_um and object_um inside objects",
                [Problem(loc="objects", message=f"given together with {', '.join(both)}"), *problems],
                code="trajectory.invalid",
            )
        try:
            text = json.dumps(data, allow_nan=False)
        except (TypeError, ValueError) as e:
            raise PlanningError(
                f"{source}: not a JSON document: {e}", [Problem(loc="", message=str(e))], code="trajectory.json"
            ) from None
        return _validate(text, source, MultiTrajectory)
    return parse_trajectory(data, source)


def parse_trajectory_document_json(text: str | bytes, source: str = "<trajectory>") -> Trajectory | MultiTrajectory:
    """:func:`parse_trajectory_document` of JSON text read by the one strict reader (duplicate keys refused).

    Raises:
        JsonInputError: the text is not JSON that reads one way only.
        PlanningError: the document is not a valid trajectory.
    """
    return parse_trajectory_document(loads_strict(text, source), source)

"""The sequence document: steps, pulses, ramps, waits and homing (JSON; the REST API's schema too).

Every field is checked here (types, finiteness, signs, unknown fields); what depends on the rig is checked by the
compiler and the interlocks. How: docs/internals/sequences.md."""

from __future__ import annotations

import json
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, field_validator

from daqctl.errors import SequenceError
from daqctl.jsonio import loads_strict
from daqctl.rig import Axis, Corner, validation_problems

#: Longest wait or ramp one item may ask for (1 h): a typo like 6e6 ms is caught here.
MAX_ITEM_MS = 3_600_000.0
MAX_REPEAT = 100_000

Amps = Annotated[float, Field(ge=-10.0, le=10.0, allow_inf_nan=False)]
Magnitude = Annotated[float, Field(ge=0.0, le=10.0, allow_inf_nan=False)]
Millis = Annotated[float, Field(gt=0.0, le=MAX_ITEM_MS, allow_inf_nan=False)]


class _Item(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class StepItem(_Item):
    """A stick-slip displacement step ([DAA2x2] Fig. 3, Fig. 7).

    All MPMs are switched together by the driving pulse on the ``axis`` coils
    (optionally with a holding current on the orthogonal coils, pushing each MPM
    against the wall it rests on), then each MPM is returned alone by a return
    pulse so that the plate stays.
    """

    type: Literal["step"]
    axis: Axis
    direction: Literal["+", "-"]
    driving_a: Annotated[float, Field(gt=0.0, le=10.0, allow_inf_nan=False)]
    holding_a: Magnitude = 0.0
    return_a: Annotated[float, Field(gt=0.0, le=10.0, allow_inf_nan=False)]
    repeat: Annotated[int, Field(ge=1, le=MAX_REPEAT)] = 1
    skip_return: bool = False
    #: Actuators in the order their MPMs return (default: rig order).
    return_order: list[str] | None = None


class PulseItem(_Item):
    """A raw constant-current pulse on some coils (signed, in each coil's own frame)."""

    type: Literal["pulse"]
    coils: list[str] = Field(min_length=1)
    current_a: Amps
    width_ms: Millis | None = None


class RampItem(_Item):
    """A linear current ramp on some coils, ``from_a`` to ``to_a`` over ``ms`` ([PiezoStage] sawtooth)."""

    type: Literal["ramp"]
    coils: list[str] = Field(min_length=1)
    from_a: Amps
    to_a: Amps
    ms: Millis


class WaitItem(_Item):
    """No current for ``ms``."""

    type: Literal["wait"]
    ms: Millis


class HomeItem(_Item):
    """Bring every MPM to ``corner``, one at a time, so the plate stays (as in a return phase).

    Each MPM gets a return pulse along x towards the corner's x side, then one along y
    towards its y side, each alone: the others hold the plate. Where an MPM already rests
    the pulse pushes it against its wall and it does not move, so the item works whatever
    the corners were — after a crash, when nobody knows them.
    """

    type: Literal["home"]
    corner: Corner
    #: Current of each pulse, A ([DAA2x2] §5.2: 7 A gave the smallest return displacement, Fig. 12).
    return_a: Annotated[float, Field(gt=0.0, le=10.0, allow_inf_nan=False)] = 7.0
    #: Actuators in the order they are brought home (default: rig order).
    return_order: list[str] | None = None


class WindowMove(BaseModel):
    """One group of MPMs' part of a window: the EDAs under one object, driven together along one axis."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    #: The actuators driven (the EDAs under the object), in the order their MPMs return.
    actuators: list[str] = Field(min_length=1)
    axis: Axis
    direction: Literal["+", "-"]
    driving_a: Annotated[float, Field(gt=0.0, le=10.0, allow_inf_nan=False)]
    holding_a: Magnitude = 0.0


class WindowItem(_Item):
    """Several objects stepped in one pulse window, each by the EDAs under it (several objects planned together).

    Each move is a displacement step of its own MPMs only (as a ``step`` item is of every MPM):
    any of them on the wrong side is first repositioned alone; then one driving pulse carries
    every move's current on its own coils at once (each object follows its MPMs); then the
    return phase, the k-th MPM of every move returned in one pulse (each MPM alone under its
    own object, which the others under it hold). The moves' actuators must be disjoint: an
    MPM is under one object at most. MPMs in no move get no current.
    """

    type: Literal["window"]
    moves: list[WindowMove] = Field(min_length=1, max_length=64)
    return_a: Annotated[float, Field(gt=0.0, le=10.0, allow_inf_nan=False)]

    @field_validator("moves")
    @classmethod
    def _disjoint(cls, v: list[WindowMove]) -> list[WindowMove]:
        seen: set[str] = set()
        for m in v:
            if len(set(m.actuators)) != len(m.actuators) or seen & set(m.actuators):
                raise ValueError("an actuator appears twice in one window (the moves' actuators must be disjoint)")
            seen |= set(m.actuators)
        return v


AnyItem = StepItem | PulseItem | RampItem | WaitItem | HomeItem | WindowItem
Item = Annotated[AnyItem, Field(discriminator="type")]


class Sequence(BaseModel):
    """A sequence document: defaults for pulses, an optional initial state, the items."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: Annotated[str, Field(max_length=200)] | None = None
    pulse_ms: Millis = 20.0
    settle_ms: Annotated[float, Field(ge=0.0, le=MAX_ITEM_MS, allow_inf_nan=False)] = 0.0
    #: Each MPM's corner before the sequence (default: the rig's, or the tracked state).
    initial_corners: dict[str, Corner] | None = None
    items: list[Item] = Field(min_length=1, max_length=100_000)

    @field_validator("items")
    @classmethod
    def _coil_lists_unique(cls, v: list[AnyItem]) -> list[AnyItem]:
        for item in v:
            coils = getattr(item, "coils", None)
            if coils is not None and len(set(coils)) != len(coils):
                raise ValueError("a coil appears twice in one item")
        return v


def parse_sequence(data: object, source: str = "<sequence>") -> Sequence:
    """Validate a decoded JSON document as a :class:`Sequence`.

    Raises:
        SequenceError: one problem per fault, located as ``items[2].current_a``.
    """
    try:
        return Sequence.model_validate(data)
    except ValidationError as e:
        problems = validation_problems(e)
        raise SequenceError(
            f"{source}: invalid sequence ({len(problems)} problem(s))", problems, code="sequence.invalid"
        ) from None


def parse_sequence_json(text: str | bytes, source: str = "<sequence>") -> Sequence:
    """Parse JSON text strictly (duplicate keys, NaN/Infinity refused) and validate it as a :class:`Sequence`.

    Raises:
        JsonInputError: the text cannot be read one way only (located).
        SequenceError: it reads, but is not a valid sequence (located).
    """
    return parse_sequence(loads_strict(text, source), source)


_ITEM = TypeAdapter(Item)


def readable_items(data: object, *, strict: bool = False) -> tuple[Sequence, list[AnyItem | None]] | None:
    """The items of a document that does not validate, each read alone: ``None`` where one does not read.

    Why: a document refused for one item's field (11 A where the converters give 10 A) must not
    hide what the rig's checks would say of the others (a 150 ms pulse two items on); with
    this the checks run on every item that reads, each unreadable one left out in place (see
    :meth:`daqctl.control.controller.RigController.every_problem`).

    Args:
        data: The decoded document (``loads_strict``'s value).
        strict: Read as a request body is (pydantic's strict mode on the JSON text), not as a file.

    Returns:
        The document's other fields with one placeholder item (a one-item :class:`Sequence`), and
        each item or ``None``; ``None`` when the document's own fields (``pulse_ms`` …) do not
        read, or no item does: then every item's time depends on what is wrong, and nothing
        more can be judged.
    """
    if not isinstance(data, dict) or not isinstance(data.get("items"), list) or not data["items"]:
        return None
    try:
        top = _read({**data, "items": [{"type": "wait", "ms": 1}]}, Sequence, strict)
    except ValidationError:
        return None
    items: list[AnyItem | None] = []
    for raw in data["items"]:
        try:
            item: AnyItem = _read(raw, _ITEM, strict)
        except ValidationError:
            items.append(None)
            continue
        coils = getattr(item, "coils", None)
        items.append(None if coils is not None and len(set(coils)) != len(coils) else item)
    if all(item is None for item in items):
        return None
    return top, items


def _read(raw: object, model: Any, strict: bool) -> Any:
    if isinstance(model, TypeAdapter):
        return model.validate_json(json.dumps(raw), strict=True) if strict else model.validate_python(raw)
    return model.model_validate_json(json.dumps(raw), strict=True) if strict else model.model_validate(raw)

"""The coils' heat outside the process: the store protocol and the stored document.

Why: the I²t and duty interlocks protect the coils against what they carried in the
last seconds to minutes; a restart that forgot it would allow a second dose right
after heavy use. The state is stored in wall-clock terms (device clocks restart with
the process) and restored cooled by the wall time that passed. The service stores it
in its journal; the CLI in the same journal when given ``--state-dir``.

A crash must never under-count: before a sequence plays, the state is saved with the
sequence's bounds (:class:`~daqctl.interlocks.PlayingHeat`), and corrected once it ends.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, Protocol

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from daqctl.config import Rig
from daqctl.interlocks import CoilHeat, HeatState, PlayingHeat

_Finite = Annotated[float, Field(allow_inf_nan=False)]
_NonNegative = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]


class HeatStore(Protocol):
    """Where the coils' heat outlives the process (the service's journal, the CLI's ``--state-dir``)."""

    def load(self) -> dict[str, Any] | None:
        """The stored document, or ``None`` if nothing was ever stored."""
        ...

    def save(self, document: dict[str, Any]) -> None:
        """Store ``document`` durably (committed when this returns)."""
        ...


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class StoredCoil(_Strict):
    """One coil: its accumulator at wall time ``at`` and its recent pulses (wall-clock seconds)."""

    i2t_a2s: _NonNegative
    at: _Finite
    pulses: list[tuple[_Finite, _Finite]] = Field(default_factory=list)


class StoredPlaying(_Strict):
    """The bounds of a sequence that was (maybe) playing, wall-clock seconds."""

    start: _Finite
    end: _Finite
    i2t_a2s: dict[str, _NonNegative]
    duty: dict[str, Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]]


class StoredHeat(_Strict):
    """The stored document (version 1)."""

    version: Literal[1] = 1
    rig: str
    saved_at: _Finite
    coils: dict[str, StoredCoil]
    playing: StoredPlaying | None = None


def encode(heat: HeatState, rig: Rig, saved_at: float) -> dict[str, Any]:
    """The document for a state already on the wall clock."""
    playing = heat.playing
    doc = StoredHeat(
        rig=rig.name,
        saved_at=saved_at,
        coils={
            n: StoredCoil(i2t_a2s=max(0.0, c.i2t_a2s), at=c.at_s, pulses=list(c.pulses_s))
            for n, c in heat.coils.items()
        },
        playing=None
        if playing is None
        else StoredPlaying(
            start=playing.start_s, end=playing.end_s, i2t_a2s=dict(playing.i2t_a2s), duty=dict(playing.duty)
        ),
    )
    return doc.model_dump(mode="json")


def decode(document: object) -> HeatState:
    """A stored document back to a state (wall clock).

    Raises:
        ValueError: the document is not one this daqctl wrote.
    """
    try:
        doc = StoredHeat.model_validate(document)
    except ValidationError as e:
        raise ValueError(f"not a stored heat document: {e.errors()[0]['msg']}") from None
    playing = doc.playing
    return HeatState(
        coils={n: CoilHeat(c.i2t_a2s, c.at, tuple(c.pulses)) for n, c in doc.coils.items()},
        playing=None
        if playing is None
        else PlayingHeat(playing.start, playing.end, dict(playing.i2t_a2s), dict(playing.duty)),
    )


def at_budget(rig: Rig, at_s: float) -> HeatState:
    """Every coil at its full I²t budget at ``at_s``: what a store that cannot be read is taken for."""
    return HeatState(
        {c.name: CoilHeat(rig.coil_limits(c.name).i2t_budget_a2s, at_s) for c in rig.coils if c.channel is not None}
    )

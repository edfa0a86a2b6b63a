"""The coils' heat outside the process: the store protocol and the stored document.

Why: a restart that forgot the coils' heat would allow a second dose right after heavy use. The heat is stored in
wall-clock terms and restored cooled by the time that passed, and saved with the sequence's bounds before it
plays, so a crash never under-counts. How: docs/internals/safety.md."""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Annotated, Any, Literal, Protocol

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from daqctl.drivers.card_state import CardState
from daqctl.rig import Rig
from daqctl.safety.interlocks import CoilHeat, HeatState, PlayingHeat

_Finite = Annotated[float, Field(allow_inf_nan=False)]
_NonNegative = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]


class HeatStore(Protocol):
    """Where the coils' heat outlives the process (the card's state file, the service's journal)."""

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
    #: The highest |current| of each coil in the sequence: what the card may hold after a crash, A.
    current_a: dict[str, _NonNegative] = Field(default_factory=dict)


class StoredClock(_Strict):
    """The machine's monotonic clock at the save: ``time.monotonic() − time.time()``, and its boot."""

    boot: str
    monotonic_minus_wall_s: _Finite


class StoredHeat(_Strict):
    """The stored document (version 1)."""

    version: Literal[1] = 1
    rig: str
    saved_at: _Finite
    coils: dict[str, StoredCoil]
    playing: StoredPlaying | None = None
    clock: StoredClock | None = None


def boot_id() -> str:
    """Names this boot of the machine, where the OS says (Linux); ``""`` elsewhere.

    Within one boot ``time.monotonic()`` is one clock for every process (``CLOCK_MONOTONIC``
    on Linux, ``QueryPerformanceCounter`` on Windows) and never jumps with the wall clock.
    """
    if sys.platform.startswith("linux"):
        try:
            return Path("/proc/sys/kernel/random/boot_id").read_text(encoding="ascii").strip()
        except OSError:
            return ""
    return ""


def encode(heat: HeatState, rig: Rig, saved_at: float, *, monotonic_s: float | None = None) -> dict[str, Any]:
    """The document for a state already on the wall clock.

    ``monotonic_s``: ``time.monotonic()`` at ``saved_at``, so a restore in the same boot
    cools by the monotonic clock (:func:`device_shift`).
    """
    playing = heat.playing
    clock = None if monotonic_s is None else StoredClock(boot=boot_id(), monotonic_minus_wall_s=monotonic_s - saved_at)
    doc = StoredHeat(
        rig=rig.name,
        saved_at=saved_at,
        clock=clock,
        coils={
            n: StoredCoil(i2t_a2s=max(0.0, c.i2t_a2s), at=c.at_s, pulses=list(c.pulses_s))
            for n, c in heat.coils.items()
        },
        playing=None
        if playing is None
        else StoredPlaying(
            start=playing.start_s,
            end=playing.end_s,
            i2t_a2s=dict(playing.i2t_a2s),
            duty=dict(playing.duty),
            current_a=dict(playing.current_a),
        ),
    )
    return doc.model_dump(mode="json")


def _read(document: object) -> StoredHeat:
    try:
        return StoredHeat.model_validate(document)
    except ValidationError as e:
        raise ValueError(f"not a stored heat document: {e.errors()[0]['msg']}") from None


def stored_rig(document: object) -> str | None:
    """The name of the rig that stored ``document`` (``None`` if it is not a heat document)."""
    try:
        return _read(document).rig
    except ValueError:
        return None


def decode(document: object, rig: Rig) -> HeatState:
    """A stored document back to ``rig``'s state (wall clock).

    A document of another rig names coils that may not be this rig's (the same card rewired,
    the same names on other coils): every wired coil of ``rig`` then takes the hottest of
    them, its latest time (the least cooling), every pulse of any of them, and the highest
    bounds of a sequence that was playing.

    Raises:
        ValueError: the document is not one this daqctl wrote.
    """
    doc = _read(document)
    playing = doc.playing
    coils = {n: CoilHeat(c.i2t_a2s, c.at, tuple(c.pulses)) for n, c in doc.coils.items()}
    bounds = (
        None
        if playing is None
        else PlayingHeat(playing.start, playing.end, dict(playing.i2t_a2s), dict(playing.duty), dict(playing.current_a))
    )
    if doc.rig == rig.name:
        return HeatState(coils=coils, playing=bounds)
    wired = [c.name for c in rig.coils if c.channel is not None]
    if coils:
        hottest = CoilHeat(
            max(c.i2t_a2s for c in coils.values()),
            max(c.at_s for c in coils.values()),
            tuple(sorted({p for c in coils.values() for p in c.pulses_s})),
        )
        coils = dict.fromkeys(wired, hottest)
    if bounds is not None:

        def worst(d: dict[str, float]) -> dict[str, float]:
            return dict.fromkeys(wired, max(d.values())) if d else {}

        bounds = PlayingHeat(
            bounds.start_s, bounds.end_s, worst(bounds.i2t_a2s), worst(bounds.duty), worst(bounds.current_a)
        )
    return HeatState(coils=coils, playing=bounds)


def device_shift(document: object, now_s: float, *, wall_s: float | None = None, mono_s: float | None = None) -> float:
    """What to add to the document's wall-clock times to put them on a device clock reading ``now_s``.

    By the monotonic clock when the document was saved during this boot (proven by the boot
    id); when the boot cannot be told (no boot id on this OS) but the monotonic clock has not
    gone back since the save, by whichever clock says less time passed (less cooling: the
    safe side); else by the wall clock.

    Raises:
        ValueError: the document is not one this daqctl wrote.
    """
    doc = _read(document)
    wall_s = time.time() if wall_s is None else wall_s
    mono_s = time.monotonic() if mono_s is None else mono_s
    by_wall = now_s - wall_s
    clock = doc.clock
    if clock is None:
        return by_wall
    by_monotonic = now_s - mono_s + clock.monotonic_minus_wall_s
    boot = boot_id()
    if boot and clock.boot:
        return by_monotonic if boot == clock.boot else by_wall
    if mono_s >= doc.saved_at + clock.monotonic_minus_wall_s:
        return max(by_wall, by_monotonic)
    return by_wall


def at_budget(rig: Rig, at_s: float) -> HeatState:
    """Every coil at its full I²t budget at ``at_s``: what a store that cannot be read is taken for."""
    return HeatState(
        {c.name: CoilHeat(rig.coil_limits(c.name).i2t_budget_a2s, at_s) for c in rig.coils if c.channel is not None}
    )


class CardHeatStore:
    """The coils' heat in the card's state file (:class:`~daqctl.drivers.card_state.CardState`, key ``heat``).

    Every owner of the card reads it on open, whatever its link: the service and every CLI run.
    """

    def __init__(self, card: CardState) -> None:
        self.card = card

    def load(self) -> dict[str, Any] | None:
        """The stored document (``{"unreadable": …}`` if it is not JSON: taken as hot), or ``None``."""
        value = self.card.get(CardState.HEAT)
        if value is None:
            return None
        return value if isinstance(value, dict) else {"unreadable": str(value)[:80]}

    def save(self, document: dict[str, Any]) -> None:
        """Commit ``document`` (fsync'd)."""
        self.card.put(CardState.HEAT, document)

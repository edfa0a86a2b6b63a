"""Segments and blocks: the compiled sequence in time, and the MPM corners it leaves.

A segment is a run of whole samples at a constant or linearly ramped current on some
coils; a block is one repetition of an item's segments, played ``repeat`` times. The
corners a segment switches are decided once, on the segment: the summary, the corners
after an abort and the pulses counted up to it all replay them from here.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Literal

from daqctl.rig import UNKNOWN_SIDE

SegmentKind = Literal["driving", "return", "reposition", "home", "pulse", "ramp", "wait", "settle", "tail"]
#: Kinds that count as one current pulse in the summary.
PULSE_KINDS = frozenset({"driving", "return", "reposition", "home", "pulse"})


def side(corner: str, axis: str) -> str:
    """The side (``+``, ``-`` or unknown) a corner such as ``x+y-`` rests on along ``axis``."""
    return corner[1] if axis == "x" else corner[3]


def with_side(corner: str, axis: str, side: str) -> str:
    """``corner`` moved to ``side`` along ``axis``, the other axis kept."""
    return f"x{side}y{corner[3]}" if axis == "x" else f"{corner[:2]}y{side}"


@dataclass(frozen=True)
class Segment:
    """A run of whole samples with a constant or linear current on some coils.

    Attributes:
        start: Index of the first sample in the sequence (in a :class:`Block`: from the
            start of its repetition).
        n: Number of samples.
        item_index: Index of the item (in ``items``) that produced it; -1 for the tail.
        kind: What it is, for summaries, plots and error messages.
        coil_currents: Coil → (current at the first sample, current at the last sample), A.
        actuator: The actuator a return or repositioning pulse is for.
        switches: (actuator, axis, side) of every MPM this segment moves to the other side of
            its stroke once it has played whole. Decided once, here: the compiler's summary, the
            corners after an abort and the corners carried to the next sequence all apply these.
    """

    start: int
    n: int
    item_index: int
    kind: SegmentKind
    coil_currents: dict[str, tuple[float, float]] = field(default_factory=dict)
    actuator: str | None = None
    switches: tuple[tuple[str, str, str], ...] = ()

    def apply(self, corners: dict[str, str]) -> None:
        """Move the MPMs this segment switches, in ``corners`` (segment played whole)."""
        for act, axis, to_side in self.switches:
            corners[act] = with_side(corners[act], axis, to_side)

    def apply_unknown(self, corners: dict[str, str]) -> None:
        """The segment was cut short: each side it would have changed is unknown (a side already there stays)."""
        for act, axis, to_side in self.switches:
            if side(corners[act], axis) != to_side:
                corners[act] = with_side(corners[act], axis, UNKNOWN_SIDE)

    @property
    def is_ramp(self) -> bool:
        """Whether any coil's current changes within the segment."""
        return any(a != b for a, b in self.coil_currents.values())


@dataclass(frozen=True)
class Block:
    """One repetition of an item's segments, played ``repeat`` times back to back.

    Attributes:
        start: First sample of the block in the sequence.
        period: Samples of one repetition.
        repeat: Repetitions.
        item_index: The item it comes from (-1: the tail).
        segments: One repetition; each segment's ``start`` counts from the repetition's start.
    """

    start: int
    period: int
    repeat: int
    item_index: int
    segments: tuple[Segment, ...]

    @property
    def n(self) -> int:
        """Samples of the whole block."""
        return self.period * self.repeat


def corners_after(blocks: Iterable[Block], initial: dict[str, str], played: int | None) -> dict[str, str]:
    """Each MPM's corner once the first ``played`` samples of ``blocks`` have played, from ``initial``.

    A segment played whole moves the MPMs it switches; one cut short may or may not have: the
    sides it would change are unknown. ``played=None``: every side the blocks could change is.
    """
    corners = dict(initial)
    if played is None:
        for b in blocks:
            for s in b.segments:
                s.apply_unknown(corners)
        return corners
    for b in blocks:
        if b.start >= played:
            break
        full = min(b.repeat, (played - b.start) // b.period)
        if full >= 1:  # every repetition after the first leaves the corners as it found them
            for s in b.segments:
                s.apply(corners)
        if full < b.repeat:
            base = b.start + full * b.period
            for s in b.segments:
                if base + s.start >= played:
                    break
                if base + s.start + s.n > played:
                    s.apply_unknown(corners)
                    break
                s.apply(corners)
            break
    return corners


def pulses_in(blocks: Iterable[Block], played: int) -> int:
    """Pulses of ``blocks`` that played whole within the first ``played`` samples."""
    pulses = 0
    for b in blocks:
        if b.start >= played:
            break
        per_rep = sum(1 for s in b.segments if s.kind in PULSE_KINDS)
        full = min(b.repeat, (played - b.start) // b.period)
        pulses += per_rep * full
        if full < b.repeat:
            base = b.start + full * b.period
            pulses += sum(1 for s in b.segments if s.kind in PULSE_KINDS and base + s.start + s.n <= played)
            break
    return pulses

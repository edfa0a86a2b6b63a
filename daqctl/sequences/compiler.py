"""Sequence compiler: a sequence document and a rig → hardware-timed voltage samples.

:func:`compile_sequence` expands the items into blocks of segments (``_expansion``),
wires them to channel volts and interns each level once (``_plan``), and counts the
summary (``_summary``); the samples are rendered lazily, in bounded chunks (``_render``).
Memory stays flat however long the sequence is. The layers are described in
``docs/internals/sequences.md``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator

import numpy as np

from daqctl.drivers.base import Volts
from daqctl.errors import Problem, SequenceError
from daqctl.rig import Rig
from daqctl.sequences._expansion import MAX_SEQUENCE_S, TAIL_SAMPLES, Expansion
from daqctl.sequences._plan import PlanBuilder, Quantiser, SegmentPlan, ramp_volts
from daqctl.sequences._render import Chunk, SampleRenderer
from daqctl.sequences._segments import PULSE_KINDS, Block, Segment, SegmentKind, corners_after, pulses_in, with_side
from daqctl.sequences._summary import Summary, SummaryTally
from daqctl.sequences._wiring import channel_plan
from daqctl.sequences.document import Sequence

__all__ = [
    "MAX_SEQUENCE_S",
    "PULSE_KINDS",
    "TAIL_SAMPLES",
    "Block",
    "Chunk",
    "CompiledSequence",
    "Quantiser",
    "Segment",
    "SegmentKind",
    "SegmentPlan",
    "Summary",
    "compile_sequence",
    "ramp_volts",
    "with_side",
]


class CompiledSequence:
    """A sequence compiled for one rig: its summary, its plan and a lazy stream of sample chunks.

    Build it with :func:`compile_sequence`, which guarantees the wiring, range and
    timing are valid; the interlocks then check it before it reaches a driver.
    """

    def __init__(self, rig: Rig, sequence: Sequence, initial_corners: dict[str, str]) -> None:
        self.rig = rig
        self.sequence = sequence
        self.sample_rate_hz = rig.daq.sample_rate_hz
        self.channels: tuple[str, ...] = tuple(rig.daq.channels)
        self.initial_corners = dict(initial_corners)
        self.quantiser = Quantiser(rig.daq.lsb_v, rig.daq.resolution_bits)
        self._summary: Summary | None = None
        self._plan: SegmentPlan | None = None

    @property
    def summary(self) -> Summary:
        """The summary computed when the sequence was compiled."""
        assert self._summary is not None, "use compile_sequence()"
        return self._summary

    @property
    def plan(self) -> SegmentPlan:
        """The levels and records computed when the sequence was compiled."""
        assert self._plan is not None, "use compile_sequence()"
        return self._plan

    @property
    def samples_per_channel(self) -> int:
        """Samples per channel, trailing zero included."""
        return self.summary.samples_per_channel

    # ---- layer 1: expansion ------------------------------------------------------

    def blocks(self, problems: list[Problem] | None = None) -> Iterator[Block]:
        """Expand the items into blocks of segments, in time order, tracking every MPM's corner.

        Args:
            problems: Where to collect item-level problems (unknown actuators, bad
                timing); compile_sequence passes a list, later passes find none.
        """
        found: list[Problem] = [] if problems is None else problems
        yield from Expansion(self.rig, self.sequence, self.initial_corners, found).blocks()

    def segments(self) -> Iterator[Segment]:
        """Every segment in time order, with its absolute ``start`` (blocks expanded)."""
        for b in self.blocks():
            for r in range(b.repeat):
                base = b.start + r * b.period
                for s in b.segments:
                    yield dataclasses.replace(s, start=base + s.start)

    # ---- layer 2: wiring -----------------------------------------------------------

    def channel_plan(self, s: Segment, problems: list[Problem] | None = None) -> dict[int, tuple[float, float]]:
        """Row of each driven channel → (volts at first sample, volts at last sample)."""
        return channel_plan(self.rig, s, problems)

    # ---- layer 3: samples ------------------------------------------------------------

    def chunks(self, chunk_samples: int | None = None, *, cut_on_zero: bool = True) -> Iterator[Chunk]:
        """Yield the quantised samples in chunks of at most ``chunk_samples`` per channel, each
        ending on an instant with every channel at 0 V wherever its span has one.

        Why the boundaries: a streamed generation runs dry (underflows) exactly at the end of
        the last chunk written when its writer dies, stalls or loses the link, and the card then
        holds that last sample (it has no watchdog). Cut on an all-zero instant, that is 0 V: a
        coil is never left carrying a pulse's current because the data stopped mid-pulse. Where
        a span of ``chunk_samples`` has no such instant (coils taking turns with no gap), the
        chunk is full and only the dead-man watchdog can help.

        Rendered from the :attr:`plan` the interlocks checked: a constant level is filled from
        its quantised row; only ramps are quantised sample by sample. Undriven channels are
        exactly 0 V. The samples are the same whatever the chunking; ``cut_on_zero=False`` gives
        chunks of exactly ``chunk_samples`` (the last one shorter), for readers that decimate.
        """
        size = chunk_samples or self.rig.daq.chunk_samples
        renderer = SampleRenderer(self.plan, self.quantiser, len(self.channels), self.samples_per_channel)
        yield from renderer.chunks(size, cut_on_zero=cut_on_zero)

    def volts(self) -> Volts:
        """The whole buffer at once (short sequences, tests, plots)."""
        return np.concatenate([c.volts for c in self.chunks()], axis=1)

    # ---- what played ----------------------------------------------------------------

    def corners_after(self, played: int | None) -> dict[str, str]:
        """Each MPM's corner once the first ``played`` samples have played.

        A segment played whole moves the MPMs it switches; one cut short (a cancel, an e-stop,
        a fault mid-pulse) may or may not have: the sides it would change are unknown
        (:data:`~daqctl.rig.config.UNKNOWN_SIDE`) until a ``home`` or a raw pulse makes them known.
        ``played=None`` (the card could not say how much played): every side the sequence
        could have changed is unknown.
        """
        return corners_after(self.blocks(), self.initial_corners, played)

    def pulses_in(self, played: int) -> int:
        """Pulses that played whole within the first ``played`` samples."""
        return pulses_in(self.blocks(), played)

    def coil_currents(self, volts: Volts) -> dict[str, np.ndarray]:
        """What each wired coil carries for ``volts`` (rows as in :attr:`channels`)."""
        out: dict[str, np.ndarray] = {}
        for coil in self.rig.coils:
            if coil.channel is None:
                continue
            conv = self.rig.converter_by_channel[coil.channel]
            row = self.rig.channel_index[coil.channel]
            out[coil.name] = (conv.gain_a_per_v * volts[row] + conv.offset_a) * coil.sign
        return out


def compile_sequence(rig: Rig, sequence: Sequence, corners: dict[str, str] | None = None) -> CompiledSequence:
    """Compile ``sequence`` for ``rig``, finding every problem before any sample exists.

    The work grows with the number of distinct segments, not with the duration or the
    repeat counts: a block is wired once however often it repeats.

    Args:
        rig: The setup.
        sequence: The document.
        corners: Each MPM's tracked corner (the service passes its state); the sequence's
            ``initial_corners`` override it, and the rig's defaults fill the rest.

    Raises:
        SequenceError: every problem, each naming the item index, coil or channel, value and limit.
    """
    problems: list[Problem] = []
    start_corners = _start_corners(rig, sequence, corners, problems)
    cs = CompiledSequence(rig, sequence, start_corners)
    builder = PlanBuilder(rig, cs.channels, cs.quantiser)
    tally = SummaryTally(start_corners)
    for b in cs.blocks(problems):
        builder.add(b, problems)
        tally.add(b)
        if len(problems) > 200:
            problems.append(Problem(loc="", message="too many problems; stopped here"))
            break
    if problems:
        raise SequenceError(
            f"sequence cannot be compiled on rig {rig.name} ({len(problems)} problem(s))",
            _dedupe(problems),
            code="sequence.compile",
        )
    cs._plan = builder.build()
    cs._summary = tally.summary(rig, cs.channels, cs._plan, cs.quantiser)
    return cs


def _start_corners(
    rig: Rig, sequence: Sequence, corners: dict[str, str] | None, problems: list[Problem]
) -> dict[str, str]:
    """The rig's default corners, overridden by the tracked ``corners``, then by the sequence's own."""
    start_corners = rig.initial_corners()
    if corners:
        start_corners.update({k: v for k, v in corners.items() if k in start_corners})
    for a, c in (sequence.initial_corners or {}).items():
        if a not in start_corners:
            problems.append(Problem(loc=f"initial_corners.{a}", message=f"unknown actuator {a!r}", value=a))
        else:
            start_corners[a] = c
    return start_corners


def _dedupe(problems: list[Problem]) -> list[Problem]:
    seen: set[tuple[str, str]] = set()
    out = []
    for p in problems:
        key = (p.loc, p.message)
        if key not in seen:
            seen.add(key)
            out.append(p)
    return out

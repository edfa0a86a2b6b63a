"""Sequence compiler: a sequence document and a rig → hardware-timed voltage samples.

The compiler works in layers, each lazy so that memory stays flat however long
the sequence is:

1. **expansion** (:meth:`CompiledSequence.blocks`, :meth:`~CompiledSequence.segments`):
   items become *segments* of whole samples, each holding a constant or linearly
   ramped current on some coils. A ``step`` expands as in [DAA2x2] Fig. 3 / Fig. 7:
   individual repositioning pulses for MPMs on the wrong side, one driving (+
   holding) pulse on every actuator, then one return pulse per actuator. Segments
   come in *blocks*: one repetition of an item, played ``repeat`` times back to
   back. A step's repetitions after its first are identical (the corners they
   start from are a fixed point), so a ``repeat: 35000`` is one block, not 175 000
   segments.
2. **wiring**: coil currents become channel currents (coils in series on one
   channel must all be driven, with consistent currents), then channel voltages
   through each converter's calibration (``V = (I - offset) / gain``), quantised to
   the DAC's codes. A channel that no item drives is at exactly 0 V. The result is
   the :class:`Plan`: each distinct level once, and a record (samples, item, level)
   per segment of a block — what the interlocks check in closed form, and what the
   samples are rendered from.
3. **samples** (:meth:`CompiledSequence.chunks`): bounded ``(channels, n)``
   float64 chunks rendered from the plan, ending with an all-zero sample.

:func:`compile_sequence` runs layers 1–2 once to find every problem and the
summary; nothing is allocated per sample until :meth:`~CompiledSequence.chunks`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from daqctl.drivers.base import Volts
from daqctl.errors import Problem, SequenceError
from daqctl.rig.config import UNKNOWN_SIDE, Rig
from daqctl.sequences.document import HomeItem, PulseItem, RampItem, Sequence, StepItem, WaitItem

SegmentKind = Literal["driving", "return", "reposition", "home", "pulse", "ramp", "wait", "settle", "tail"]
#: Kinds that count as one current pulse in the summary.
PULSE_KINDS = frozenset({"driving", "return", "reposition", "home", "pulse"})
#: Longest sequence accepted, s (a typo of a few zeros should not book the rig for a year).
MAX_SEQUENCE_S = 24 * 3600.0
#: Samples of 0 V appended after the last item.
TAIL_SAMPLES = 1
_EPS_V = 1e-9

I64 = np.ndarray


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
        for act, axis, side in self.switches:
            corners[act] = with_side(corners[act], axis, side)

    def apply_unknown(self, corners: dict[str, str]) -> None:
        """The segment was cut short: each side it would have changed is unknown (a side already there stays)."""
        for act, axis, side in self.switches:
            if _side(corners[act], axis) != side:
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


@dataclass(frozen=True)
class Plan:
    """The compiled sequence as the card will play it, each distinct level once.

    Record ``j`` is ``rec_n[j]`` samples of item ``rec_item[j]`` at level ``rec_ref[j]``: a row
    of :attr:`levels` (``ref ≥ 0``, quantised volts per channel, constant), or ramp ``-1 - ref``
    (volts per channel at its first and last sample, before quantisation: a ramp is
    quantised sample by sample). Block ``b`` plays records ``blk_first[b] …
    blk_first[b] + blk_count[b] - 1`` ``blk_repeat[b]`` times.
    """

    levels: np.ndarray
    ramp_v0: np.ndarray
    ramp_v1: np.ndarray
    rec_n: I64
    rec_item: I64
    rec_ref: I64
    blk_first: I64
    blk_count: I64
    blk_repeat: I64
    #: Each distinct set of commanded currents: coil → its largest commanded |current|, A.
    commanded: tuple[dict[str, float], ...] = ()
    #: Index into :attr:`commanded` of each record.
    rec_commanded: I64 = field(default_factory=lambda: np.zeros(0, np.int64))

    def ramp_q(self, quantiser: Quantiser) -> tuple[np.ndarray, np.ndarray]:
        """Each ramp's quantised volts at its first and last sample (its extremes: the ramp is monotone)."""
        return quantiser.array(self.ramp_v0), quantiser.array(self.ramp_v1)


@dataclass(frozen=True)
class Chunk:
    """A bounded block of samples ready for the card, and where it sits in the sequence."""

    start: int
    volts: Volts
    #: (offset in chunk, length, item index) of each segment overlapping the chunk.
    spans: tuple[tuple[int, int, int], ...]


@dataclass(frozen=True)
class Summary:
    """What a sequence will do, known before a sample is played."""

    duration_s: float
    samples_per_channel: int
    sample_rate_hz: float
    pulse_count: int
    ramp_count: int
    step_count: int
    #: Largest |current| each wired coil carries in the samples the card will play (quantised
    #: level through the converter, its offset included), A.
    peak_current_a: dict[str, float]
    initial_corners: dict[str, str]
    final_corners: dict[str, str]
    channels: tuple[str, ...]


def _side(corner: str, axis: str) -> str:
    return corner[1] if axis == "x" else corner[3]


def with_side(corner: str, axis: str, side: str) -> str:
    return f"x{side}y{corner[3]}" if axis == "x" else f"{corner[:2]}y{side}"


class _Rep:
    """Collects one repetition's segments (starts from the repetition's start), moving ``corners`` as it goes."""

    def __init__(self, corners: dict[str, str], settle_n: int) -> None:
        self.corners = corners
        self.settle_n = settle_n
        self.segments: list[Segment] = []
        self.n = 0

    def add(
        self,
        n: int,
        idx: int,
        kind: SegmentKind,
        currents: dict[str, tuple[float, float]],
        actuator: str | None = None,
        switches: tuple[tuple[str, str, str], ...] = (),
    ) -> None:
        s = Segment(self.n, n, idx, kind, currents, actuator, switches)
        s.apply(self.corners)
        self.segments.append(s)
        self.n += n
        # settle_ms: 0 A after each pulse of a step (driving, each return, each repositioning).
        if self.settle_n and kind in PULSE_KINDS and kind != "pulse":
            self.segments.append(Segment(self.n, self.settle_n, idx, "settle", {}))
            self.n += self.settle_n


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
        self._plan: Plan | None = None

    @property
    def summary(self) -> Summary:
        """The summary computed when the sequence was compiled."""
        assert self._summary is not None, "use compile_sequence()"
        return self._summary

    @property
    def plan(self) -> Plan:
        """The levels and records computed when the sequence was compiled."""
        assert self._plan is not None, "use compile_sequence()"
        return self._plan

    @property
    def samples_per_channel(self) -> int:
        """Samples per channel, trailing zero included."""
        return self.summary.samples_per_channel

    # ---- layer 1: expansion ------------------------------------------------------

    def _samples(self, ms: float, loc: str, problems: list[Problem]) -> int:
        exact = ms * self.sample_rate_hz / 1000.0
        n = round(exact)
        if abs(exact - n) > 1e-6 * max(1.0, exact) or n < 1:
            problems.append(
                Problem(
                    loc=loc,
                    message=f"{ms:g} ms is not a whole number of samples at {self.sample_rate_hz:g} Hz ({exact:g})",
                    value=ms,
                )
            )
            return max(n, 1)
        return n

    def blocks(self, problems: list[Problem] | None = None) -> Iterator[Block]:
        """Expand the items into blocks of segments, in time order, tracking every MPM's corner.

        Args:
            problems: Where to collect item-level problems (unknown actuators, bad
                timing); compile_sequence passes a list, later passes find none.
        """
        probs: list[Problem] = [] if problems is None else problems
        seq = self.sequence
        # The corners as the segments built so far leave them: the reposition and holding
        # decisions of a step read them.
        corners = dict(self.initial_corners)
        pos = 0
        pulse_n = self._samples(seq.pulse_ms, "pulse_ms", probs)
        settle_n = 0 if seq.settle_ms == 0 else self._samples(seq.settle_ms, "settle_ms", probs)
        switch_a = self.rig.array.switch_current_a

        def new_rep() -> _Rep:
            return _Rep(corners, settle_n)

        def block(rep: _Rep, idx: int, repeat: int = 1) -> Block:
            nonlocal pos
            b = Block(pos, rep.n, repeat, idx, tuple(rep.segments))
            pos += b.n
            return b

        def raw_switches(coils: list[str], current: float) -> tuple[tuple[str, str, str], ...]:
            # A raw pulse or ramp is assumed to switch an MPM when it reaches the rig's switching
            # current ([DAA2x2] Fig. 9: 1.5 A is the least that moves it along x).
            if abs(current) < switch_a:
                return ()
            side = "+" if current > 0 else "-"
            return tuple(
                (act, axis, side)
                for act, _, axis in (c.partition(".") for c in coils)
                if act in corners and axis in ("x", "y")
            )

        for idx, item in enumerate(seq.items):
            loc = f"items[{idx}]"
            if isinstance(item, StepItem):
                order = self._return_order(item, loc, probs)
                if not self._corners_known(item, corners, loc, probs):
                    continue
                yield block(self._step(new_rep(), item, idx, order, pulse_n), idx)
                left = item.repeat - 1
                while left > 0:
                    before = dict(corners)
                    rep = self._step(new_rep(), item, idx, order, pulse_n)
                    if corners == before:
                        # The corners this repetition starts from are a fixed point of it: every
                        # further repetition is this one again.
                        yield block(rep, idx, left)
                        left = 0
                    else:
                        yield block(rep, idx)
                        left -= 1
            elif isinstance(item, PulseItem):
                rep = new_rep()
                n = pulse_n if item.width_ms is None else self._samples(item.width_ms, f"{loc}.width_ms", probs)
                currents = {c: (item.current_a, item.current_a) for c in item.coils}
                rep.add(n, idx, "pulse", currents, switches=raw_switches(item.coils, item.current_a))
                yield block(rep, idx)
            elif isinstance(item, RampItem):
                rep = new_rep()
                n = self._samples(item.ms, f"{loc}.ms", probs)
                if n < 2:
                    probs.append(
                        Problem(
                            loc=f"{loc}.ms",
                            message=f"a ramp's first and last sample are its end points: {item.ms:g} ms at "
                            f"{self.sample_rate_hz:g} Hz is a single sample",
                            value=item.ms,
                        )
                    )
                    n = 2
                peak = item.to_a if abs(item.to_a) >= abs(item.from_a) else item.from_a
                currents = {c: (item.from_a, item.to_a) for c in item.coils}
                rep.add(n, idx, "ramp", currents, switches=raw_switches(item.coils, peak))
                yield block(rep, idx)
            elif isinstance(item, HomeItem):
                rep = self._home(new_rep(), item, idx, self._return_order(item, loc, probs), pulse_n, probs)
                yield block(rep, idx)
            elif isinstance(item, WaitItem):
                rep = new_rep()
                rep.add(self._samples(item.ms, f"{loc}.ms", probs), idx, "wait", {})
                yield block(rep, idx)
            if pos / self.sample_rate_hz > MAX_SEQUENCE_S:
                probs.append(
                    Problem(
                        loc=loc,
                        message=f"the sequence is longer than {MAX_SEQUENCE_S / 3600:g} h",
                        limit=MAX_SEQUENCE_S,
                    )
                )
                return
        tail = new_rep()
        tail.add(TAIL_SAMPLES, -1, "tail", {})
        yield block(tail, -1)

    def _step(self, rep: _Rep, item: StepItem, idx: int, order: list[str], pulse_n: int) -> _Rep:
        """One repetition of a displacement step, from the corners ``rep`` tracks."""
        corners = rep.corners
        actuators = self.rig.actuator_ids
        ax = item.axis
        other = "y" if ax == "x" else "x"
        to_side = item.direction
        from_side = "-" if to_side == "+" else "+"
        back_a = item.return_a if from_side == "+" else -item.return_a
        drive_a = item.driving_a if to_side == "+" else -item.driving_a
        # Before a step every MPM must rest on the side it leaves from; one on the other side
        # is brought back alone (as in a return phase) so the plate stays.
        for a in order:
            if _side(corners[a], ax) != from_side:
                rep.add(pulse_n, idx, "reposition", {f"{a}.{ax}": (back_a, back_a)}, a, ((a, ax, from_side),))
        # Driving pulse on every actuator together ([DAA2x2] Fig. 3b); the holding current
        # pushes each MPM against the wall it rests on along the other axis, so it slides along
        # that straight wall ([DAA2x2] §2.1).
        currents: dict[str, tuple[float, float]] = {f"{a}.{ax}": (drive_a, drive_a) for a in actuators}
        if item.holding_a > 0:
            for a in actuators:
                h = item.holding_a if _side(corners[a], other) == "+" else -item.holding_a
                currents[f"{a}.{other}"] = (h, h)
        rep.add(pulse_n, idx, "driving", currents, switches=tuple((a, ax, to_side) for a in actuators))
        if not item.skip_return:
            # Return phase: each MPM alone ([DAA2x2] Fig. 3c–d), the others hold the plate.
            for a in order:
                rep.add(pulse_n, idx, "return", {f"{a}.{ax}": (back_a, back_a)}, a, ((a, ax, from_side),))
        return rep

    def _corners_known(self, item: StepItem, corners: dict[str, str], loc: str, problems: list[Problem]) -> bool:
        """Whether every side this step needs is known; if not, say which MPMs and how to home them."""
        ax = item.axis
        other = "y" if ax == "x" else "x"
        unknown = [
            a
            for a in self.rig.actuator_ids
            if _side(corners[a], ax) == UNKNOWN_SIDE
            or (item.holding_a > 0 and _side(corners[a], other) == UNKNOWN_SIDE)
        ]
        if unknown:
            problems.append(
                Problem(
                    loc=loc,
                    message=(
                        f"the corner of {', '.join(unknown)} is not known (as after a crash): a step needs it "
                        'to choose its return and holding currents; home the MPMs first with an item {"type": '
                        '"home", "corner": "x-y-"} before the step (any corner), or give "initial_corners"'
                    ),
                    value=",".join(unknown),
                    kind="corners",
                )
            )
        return not unknown

    def _home(
        self, rep: _Rep, item: HomeItem, idx: int, order: list[str], pulse_n: int, problems: list[Problem]
    ) -> _Rep:
        """Every MPM to ``item.corner``: a return pulse along x, then along y, each MPM alone."""
        corners = rep.corners
        for a in order:
            for axis in ("x", "y"):
                side = _side(item.corner, axis)
                coil = self.rig.coil_by_name.get(f"{a}.{axis}")
                if coil is None or coil.channel is None:
                    # Nothing can move it along this axis: it must already rest on that side.
                    if _side(corners[a], axis) != side:
                        problems.append(
                            Problem(
                                loc=f"items[{idx}].corner",
                                message=(
                                    f"{a} cannot be brought to {axis}{side}: it has no wired {axis} coil and rests "
                                    f"on {axis}{_side(corners[a], axis)}"
                                ),
                                value=item.corner,
                                kind="corners",
                            )
                        )
                    continue
                i = item.return_a if side == "+" else -item.return_a
                rep.add(pulse_n, idx, "home", {f"{a}.{axis}": (i, i)}, a, ((a, axis, side),))
        return rep

    def _return_order(self, item: StepItem | HomeItem, loc: str, problems: list[Problem]) -> list[str]:
        actuators = self.rig.actuator_ids
        order = item.return_order or actuators
        bad = [a for a in order if a not in actuators]
        if bad or sorted(order) != sorted(actuators):
            problems.append(
                Problem(
                    loc=f"{loc}.return_order",
                    message=(
                        f"unknown actuator(s) {', '.join(bad)}"
                        if bad
                        else f"must list every actuator once ({', '.join(actuators)})"
                    ),
                    value=",".join(order),
                )
            )
            return actuators
        return order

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
        rig = self.rig
        loc = f"items[{s.item_index}]"
        per_channel: dict[str, list[tuple[str, float, float]]] = {}
        for coil, (a0, a1) in s.coil_currents.items():
            cfg = rig.coil_by_name.get(coil)
            if cfg is None:
                if problems is not None:
                    problems.append(
                        Problem(loc=f"{loc}.coils", message=f"unknown coil {coil!r} on rig {rig.name}", value=coil)
                    )
                continue
            if cfg.channel is None:
                if problems is not None:
                    problems.append(
                        Problem(
                            loc=loc, message=f"coil {coil} is not wired to any channel on rig {rig.name}", value=coil
                        )
                    )
                continue
            # Coils in series carry the channel's current; the sign is the wiring's direction.
            per_channel.setdefault(cfg.channel, []).append((coil, a0 * cfg.sign, a1 * cfg.sign))
        plan: dict[int, tuple[float, float]] = {}
        for ch, driven in per_channel.items():
            wired = [c.name for c in rig.coils_on_channel(ch)]
            names = [d[0] for d in driven]
            missing = [c for c in wired if c not in names]
            if missing:
                if problems is not None:
                    problems.append(
                        Problem(
                            loc=loc,
                            message=(
                                f"channel {ch} drives {', '.join(wired)} in series: this {s.kind} pulse drives "
                                f"{', '.join(names)} without {', '.join(missing)}"
                            ),
                            value=ch,
                        )
                    )
                continue
            firsts = {round(d[1], 9) for d in driven}
            lasts = {round(d[2], 9) for d in driven}
            if len(firsts) > 1 or len(lasts) > 1:
                if problems is not None:
                    problems.append(
                        Problem(
                            loc=loc,
                            message=(
                                f"coils {', '.join(names)} in series on channel {ch} are asked for different currents"
                            ),
                            value=ch,
                        )
                    )
                continue
            conv = rig.converter_by_channel[ch]
            _, i0, i1 = driven[0]
            plan[rig.channel_index[ch]] = (conv.volts_for(i0), conv.volts_for(i1))
        return plan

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
        if not cut_on_zero:
            yield from self._fixed_chunks(size)
            return
        nch = len(self.channels)
        carry = np.zeros((nch, 0))
        carry_spans: list[tuple[int, int, int]] = []
        start = 0
        for chunk in self._fixed_chunks(size):
            shift = carry.shape[1]
            volts = np.concatenate([carry, chunk.volts], axis=1) if shift else chunk.volts
            spans = carry_spans + [(off + shift, n, item) for off, n, item in chunk.spans]
            while volts.shape[1] >= size:
                zero = np.flatnonzero(~volts[:, :size].any(axis=0))
                cut = int(zero[-1]) + 1 if zero.size else size
                head, spans = _split_spans(spans, cut)
                yield Chunk(start, volts[:, :cut], tuple(head))
                start += cut
                volts = volts[:, cut:]
            carry, carry_spans = volts, spans
        if carry.shape[1]:
            yield Chunk(start, carry, tuple(carry_spans))

    def _fixed_chunks(self, size: int) -> Iterator[Chunk]:
        """The samples in chunks of exactly ``size`` per channel (the last one shorter)."""
        plan = self.plan
        q = self.quantiser
        nch = len(self.channels)
        total = self.samples_per_channel
        levels = plan.levels
        rq0, _ = plan.ramp_q(q)
        rec_n, rec_item, rec_ref = plan.rec_n.tolist(), plan.rec_item.tolist(), plan.rec_ref.tolist()
        start = 0
        buf = np.zeros((nch, min(size, total)))
        spans: list[tuple[int, int, int]] = []
        fill = 0
        for first, count, repeat in zip(
            plan.blk_first.tolist(), plan.blk_count.tolist(), plan.blk_repeat.tolist(), strict=True
        ):
            for _ in range(repeat):
                for j in range(first, first + count):
                    n, ref = rec_n[j], rec_ref[j]
                    done = 0
                    while done < n:
                        take = min(n - done, buf.shape[1] - fill)
                        view = buf[:, fill : fill + take]
                        if ref >= 0:
                            view[:] = levels[ref][:, None]
                        else:
                            r = -1 - ref
                            for row in range(nch):
                                v0, v1 = float(plan.ramp_v0[r, row]), float(plan.ramp_v1[r, row])
                                if v0 == v1:
                                    view[row] = rq0[r, row]
                                else:
                                    view[row] = q.array(ramp_volts(v0, v1, n, done, take))
                        spans.append((fill, take, rec_item[j]))
                        fill += take
                        done += take
                        if fill == buf.shape[1]:
                            yield Chunk(start, buf, tuple(spans))
                            start += fill
                            fill = 0
                            spans = []
                            buf = np.zeros((nch, min(size, total - start))) if start < total else buf
        if fill:
            yield Chunk(start, buf[:, :fill], tuple(spans))

    def corners_after(self, played: int | None) -> dict[str, str]:
        """Each MPM's corner once the first ``played`` samples have played.

        A segment played whole moves the MPMs it switches; one cut short (a cancel, an e-stop,
        a fault mid-pulse) may or may not have: the sides it would change are unknown
        (:data:`~daqctl.rig.config.UNKNOWN_SIDE`) until a ``home`` or a raw pulse makes them known.
        ``played=None`` (the card could not say how much played): every side the sequence
        could have changed is unknown.
        """
        corners = dict(self.initial_corners)
        if played is None:
            for b in self.blocks():
                for s in b.segments:
                    s.apply_unknown(corners)
            return corners
        for b in self.blocks():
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

    def pulses_in(self, played: int) -> int:
        """Pulses that played whole within the first ``played`` samples."""
        pulses = 0
        for b in self.blocks():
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

    def volts(self) -> Volts:
        """The whole buffer at once (short sequences, tests, plots)."""
        return np.concatenate([c.volts for c in self.chunks()], axis=1)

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


def _split_spans(
    spans: list[tuple[int, int, int]], cut: int
) -> tuple[list[tuple[int, int, int]], list[tuple[int, int, int]]]:
    """Spans (offset, length, item) before sample ``cut``, and those after it re-based to 0."""
    head: list[tuple[int, int, int]] = []
    tail: list[tuple[int, int, int]] = []
    for off, n, item in spans:
        if off + n <= cut:
            head.append((off, n, item))
        elif off >= cut:
            tail.append((off - cut, n, item))
        else:
            head.append((off, cut - off, item))
            tail.append((0, off + n - cut, item))
    return head, tail


def ramp_volts(v0: float, v1: float, n: int, first: int, count: int) -> Volts:
    """Samples ``first … first + count - 1`` of an ``n``-sample ramp from ``v0`` to ``v1`` (both ends are samples).

    The interlocks' kernel computes each sample with this very expression, so what they
    check is bit for bit what is rendered.
    """
    k = np.arange(first, first + count, dtype=np.float64)
    out: Volts = v0 + (v1 - v0) * (k / max(n - 1, 1))
    return out


class Quantiser:
    """Rounds volts to the DAC's codes as the card does (two's complement, 1 LSB = range / 2**bits).

    Values are range-checked at compile time; the clamp only maps the nominal +max_v, which
    has no code of its own, to the top code (+9.999695 V on ±10 V, 16 bit).
    """

    def __init__(self, lsb_v: float, bits: int) -> None:
        self.lsb = lsb_v
        self.max_code = 2 ** (bits - 1) - 1
        self.min_code = -(2 ** (bits - 1))

    def scalar(self, v: float) -> float:
        """Quantise one level."""
        code = min(max(round(float(v) / self.lsb), self.min_code), self.max_code)
        return float(code * self.lsb + 0.0)  # + 0.0: -0.0 → 0.0, so a zero sample is exactly zero

    def array(self, v: np.ndarray) -> np.ndarray:
        """Quantise a ramp, sample by sample."""
        codes = np.rint(v / self.lsb)
        np.clip(codes, self.min_code, self.max_code, out=codes)
        out = codes * self.lsb
        out += 0.0
        return out


class _PlanBuilder:
    """Interns each distinct level once and lists the records of every block."""

    def __init__(self, cs: CompiledSequence) -> None:
        self.cs = cs
        self.nch = len(cs.channels)
        self._levels: dict[tuple[tuple[int, float], ...], int] = {}
        self._ramps: dict[tuple[tuple[int, float, float], ...], int] = {}
        self.levels: list[list[float]] = []
        self.ramp_v0: list[list[float]] = []
        self.ramp_v1: list[list[float]] = []
        self.rec: list[tuple[int, int, int, int]] = []
        self._commanded: dict[tuple[tuple[str, tuple[float, float]], ...], int] = {}
        self.commanded: list[dict[str, float]] = []
        self.blk: list[tuple[int, int, int]] = []
        self._plans: dict[tuple[str, tuple[tuple[str, tuple[float, float]], ...]], dict[int, tuple[float, float]]] = {}

    def channel_plan(self, s: Segment, problems: list[Problem]) -> dict[int, tuple[float, float]]:
        # Segments with the same currents wire the same way: most of a step's are repeats.
        key = (s.kind, tuple(sorted(s.coil_currents.items())))
        plan = self._plans.get(key)
        if plan is None:
            mine: list[Problem] = []
            plan = self.cs.channel_plan(s, mine)
            if mine:
                problems.extend(mine)
            else:
                self._plans[key] = plan
        return plan

    def commanded_ref(self, s: Segment) -> int:
        key = tuple(sorted(s.coil_currents.items()))
        ref = self._commanded.get(key)
        if ref is None:
            ref = self._commanded[key] = len(self.commanded)
            self.commanded.append({c: max(abs(a0), abs(a1)) for c, (a0, a1) in key})
        return ref

    def ref(self, plan: dict[int, tuple[float, float]]) -> int:
        if all(v0 == v1 for v0, v1 in plan.values()):
            key = tuple(sorted((row, v0) for row, (v0, _) in plan.items()))
            ref = self._levels.get(key)
            if ref is None:
                row_v = [0.0] * self.nch
                for row, v in key:
                    row_v[row] = self.cs.quantiser.scalar(v)
                ref = self._levels[key] = len(self.levels)
                self.levels.append(row_v)
            return ref
        rkey = tuple(sorted((row, v0, v1) for row, (v0, v1) in plan.items()))
        r = self._ramps.get(rkey)
        if r is None:
            v0s, v1s = [0.0] * self.nch, [0.0] * self.nch
            for row, v0, v1 in rkey:
                v0s[row], v1s[row] = v0, v1
            r = self._ramps[rkey] = len(self.ramp_v0)
            self.ramp_v0.append(v0s)
            self.ramp_v1.append(v1s)
        return -1 - r

    def build(self) -> Plan:
        nch = self.nch
        rec = np.array(self.rec, dtype=np.int64).reshape(-1, 4)
        blk = np.array(self.blk, dtype=np.int64).reshape(-1, 3)
        return Plan(
            levels=np.array(self.levels, dtype=np.float64).reshape(-1, nch),
            ramp_v0=np.array(self.ramp_v0, dtype=np.float64).reshape(-1, nch),
            ramp_v1=np.array(self.ramp_v1, dtype=np.float64).reshape(-1, nch),
            rec_n=np.ascontiguousarray(rec[:, 0]),
            rec_item=np.ascontiguousarray(rec[:, 1]),
            rec_ref=np.ascontiguousarray(rec[:, 2]),
            blk_first=np.ascontiguousarray(blk[:, 0]),
            blk_count=np.ascontiguousarray(blk[:, 1]),
            blk_repeat=np.ascontiguousarray(blk[:, 2]),
            commanded=tuple(self.commanded),
            rec_commanded=np.ascontiguousarray(rec[:, 3]),
        )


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
    start_corners = rig.initial_corners()
    if corners:
        start_corners.update({k: v for k, v in corners.items() if k in start_corners})
    for a, c in (sequence.initial_corners or {}).items():
        if a not in start_corners:
            problems.append(Problem(loc=f"initial_corners.{a}", message=f"unknown actuator {a!r}", value=a))
        else:
            start_corners[a] = c
    cs = CompiledSequence(rig, sequence, start_corners)
    builder = _PlanBuilder(cs)
    lo, hi = rig.daq.min_v, rig.daq.max_v
    pulses = ramps = steps = 0
    total = 0
    final_corners = dict(start_corners)
    for b in cs.blocks(problems):
        builder.blk.append((len(builder.rec), len(b.segments), b.repeat))
        for s in b.segments:
            s.apply(final_corners)  # once: a repeated block's corners are a fixed point of it
            plan = builder.channel_plan(s, problems)
            for row, (v0, v1) in plan.items():
                for v in (v0, v1):
                    if not (lo - _EPS_V <= v <= hi + _EPS_V) or not math.isfinite(v):
                        ch = cs.channels[row]
                        problems.append(
                            Problem(
                                loc=f"items[{s.item_index}]",
                                message=f"channel {ch} would need {v:.4g} V, outside the card's [{lo:g}, {hi:g}] V",
                                value=round(v, 6),
                                limit=[lo, hi],
                                kind="range",
                            )
                        )
            builder.rec.append((s.n, s.item_index, builder.ref(plan), builder.commanded_ref(s)))
            if s.kind in PULSE_KINDS:
                pulses += b.repeat
            elif s.kind == "ramp":
                ramps += b.repeat
            if s.kind == "driving":
                steps += b.repeat
        total = b.start + b.n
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
    cs._summary = Summary(
        duration_s=total / cs.sample_rate_hz,
        samples_per_channel=total,
        sample_rate_hz=cs.sample_rate_hz,
        pulse_count=pulses,
        ramp_count=ramps,
        step_count=steps,
        peak_current_a=_played_peaks(cs),
        initial_corners=dict(start_corners),
        final_corners=final_corners,
        channels=cs.channels,
    )
    return cs


def _played_peaks(cs: CompiledSequence) -> dict[str, float]:
    """Largest |current| of each wired coil over the samples the card will play.

    Each constant level once, and each ramp at its ends (quantisation is monotone, so a
    linear ramp's extreme samples are its first and last); undriven samples are 0 V and
    carry the converter's offset.
    """
    plan = cs.plan
    rq0, rq1 = plan.ramp_q(cs.quantiser)
    volts = np.concatenate([plan.levels, rq0, rq1], axis=0)
    rig = cs.rig
    out: dict[str, float] = {}
    for coil in rig.coils:
        if coil.channel is None:
            continue
        conv = rig.converter_by_channel[coil.channel]
        current = conv.gain_a_per_v * volts[:, rig.channel_index[coil.channel]] + conv.offset_a
        out[coil.name] = float(np.abs(current).max())
    return out


def _dedupe(problems: list[Problem]) -> list[Problem]:
    seen: set[tuple[str, str]] = set()
    out = []
    for p in problems:
        key = (p.loc, p.message)
        if key not in seen:
            seen.add(key)
            out.append(p)
    return out

"""Sequence compiler: a sequence document and a rig → hardware-timed voltage samples.

The compiler works in three layers, each lazy so that memory stays flat however
long the sequence is:

1. **expansion** (:meth:`CompiledSequence.segments`): items become *segments* of
   whole samples, each holding a constant or linearly ramped current on some
   coils. A ``step`` expands as in seed 001 Fig. 3 / Fig. 7: individual
   repositioning pulses for MPMs on the wrong side, one driving (+ holding)
   pulse on every actuator, then one return pulse per actuator.
2. **wiring**: coil currents become channel currents (coils in series on one
   channel must all be driven, with consistent currents), then channel voltages
   through each converter's calibration (``V = (I - offset) / gain``). A channel
   that no item drives is at exactly 0 V.
3. **samples** (:meth:`CompiledSequence.chunks`): bounded ``(channels, n)``
   float64 chunks, quantised to the DAC's codes, ending with an all-zero sample.

:func:`compile_sequence` runs layers 1–2 once to find every problem and the
summary; nothing is allocated per sample until :meth:`~CompiledSequence.chunks`.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from daqctl.config import Rig
from daqctl.drivers.base import Volts
from daqctl.errors import Problem, SequenceError
from daqctl.sequence import PulseItem, RampItem, Sequence, StepItem, WaitItem

SegmentKind = Literal["driving", "return", "reposition", "pulse", "ramp", "wait", "settle", "tail"]
#: Kinds that count as one current pulse in the summary.
PULSE_KINDS = frozenset({"driving", "return", "reposition", "pulse"})
#: Longest sequence accepted, s (a typo of a few zeros should not book the rig for a year).
MAX_SEQUENCE_S = 24 * 3600.0
#: Samples of 0 V appended after the last item.
TAIL_SAMPLES = 1
_EPS_V = 1e-9


@dataclass(frozen=True)
class Segment:
    """A run of whole samples with a constant or linear current on some coils.

    Attributes:
        start: Index of the first sample in the sequence.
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

    @property
    def is_ramp(self) -> bool:
        """Whether any coil's current changes within the segment."""
        return any(a != b for a, b in self.coil_currents.values())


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
    peak_current_a: dict[str, float]
    initial_corners: dict[str, str]
    final_corners: dict[str, str]
    channels: tuple[str, ...]


def _side(corner: str, axis: str) -> str:
    return corner[1] if axis == "x" else corner[3]


def with_side(corner: str, axis: str, side: str) -> str:
    return f"x{side}y{corner[3]}" if axis == "x" else f"{corner[:2]}y{side}"


class CompiledSequence:
    """A sequence compiled for one rig: its summary and a lazy stream of sample chunks.

    Build it with :func:`compile_sequence`, which guarantees the wiring, range and
    timing are valid; the interlocks then check it before it reaches a driver.
    """

    def __init__(self, rig: Rig, sequence: Sequence, initial_corners: dict[str, str]) -> None:
        self.rig = rig
        self.sequence = sequence
        self.sample_rate_hz = rig.daq.sample_rate_hz
        self.channels: tuple[str, ...] = tuple(rig.daq.channels)
        self.initial_corners = dict(initial_corners)
        self._summary: Summary | None = None

    @property
    def summary(self) -> Summary:
        """The summary computed when the sequence was compiled."""
        assert self._summary is not None, "use compile_sequence()"
        return self._summary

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

    def segments(self, problems: list[Problem] | None = None) -> Iterator[Segment]:
        """Expand the items into segments, in time order, tracking every MPM's corner.

        Args:
            problems: Where to collect item-level problems (unknown actuators, bad
                timing); compile_sequence passes a list, later passes find none.
        """
        probs: list[Problem] = [] if problems is None else problems
        seq = self.sequence
        actuators = self.rig.actuator_ids
        # The corners as the segments yielded so far leave them: the reposition and holding
        # decisions of a step read them.
        corners = dict(self.initial_corners)
        pos = 0
        pulse_n = self._samples(seq.pulse_ms, "pulse_ms", probs)
        settle_n = 0 if seq.settle_ms == 0 else self._samples(seq.settle_ms, "settle_ms", probs)
        switch_a = self.rig.array.switch_current_a

        def seg(
            n: int,
            idx: int,
            kind: SegmentKind,
            currents: dict[str, tuple[float, float]],
            actuator: str | None = None,
            switches: tuple[tuple[str, str, str], ...] = (),
        ) -> Segment:
            nonlocal pos
            s = Segment(pos, n, idx, kind, currents, actuator, switches)
            s.apply(corners)
            pos += n
            return s

        def raw_switches(coils: list[str], current: float) -> tuple[tuple[str, str, str], ...]:
            # A raw pulse or ramp is assumed to switch an MPM when it reaches the rig's switching
            # current (seed 001 Fig. 9: 1.5 A is the least that moves it along x).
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
                order = item.return_order or actuators
                bad = [a for a in order if a not in actuators]
                if bad or sorted(order) != sorted(actuators):
                    probs.append(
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
                    order = actuators
                ax = item.axis
                other = "y" if ax == "x" else "x"
                to_side = item.direction
                from_side = "-" if to_side == "+" else "+"
                back_a = item.return_a if from_side == "+" else -item.return_a
                drive_a = item.driving_a if to_side == "+" else -item.driving_a
                for _ in range(item.repeat):
                    # Before a step every MPM must rest on the side it leaves from; one on the
                    # other side is brought back alone (as in a return phase) so the plate stays.
                    for a in order:
                        if _side(corners[a], ax) != from_side:
                            yield seg(
                                pulse_n, idx, "reposition", {f"{a}.{ax}": (back_a, back_a)}, a, ((a, ax, from_side),)
                            )
                            if settle_n:
                                yield seg(settle_n, idx, "settle", {})
                    # Driving pulse on every actuator together (seed 001 Fig. 3b); the holding
                    # current pushes each MPM against the wall it rests on along the other axis,
                    # so it slides along that straight wall (seed 001 §2.1).
                    currents: dict[str, tuple[float, float]] = {f"{a}.{ax}": (drive_a, drive_a) for a in actuators}
                    if item.holding_a > 0:
                        for a in actuators:
                            h = item.holding_a if _side(corners[a], other) == "+" else -item.holding_a
                            currents[f"{a}.{other}"] = (h, h)
                    yield seg(pulse_n, idx, "driving", currents, switches=tuple((a, ax, to_side) for a in actuators))
                    if settle_n:
                        yield seg(settle_n, idx, "settle", {})
                    if item.skip_return:
                        continue
                    # Return phase: each MPM alone (seed 001 Fig. 3c–d), the others hold the plate.
                    for a in order:
                        yield seg(pulse_n, idx, "return", {f"{a}.{ax}": (back_a, back_a)}, a, ((a, ax, from_side),))
                        if settle_n:
                            yield seg(settle_n, idx, "settle", {})
            elif isinstance(item, PulseItem):
                n = pulse_n if item.width_ms is None else self._samples(item.width_ms, f"{loc}.width_ms", probs)
                currents = {c: (item.current_a, item.current_a) for c in item.coils}
                yield seg(n, idx, "pulse", currents, switches=raw_switches(item.coils, item.current_a))
            elif isinstance(item, RampItem):
                n = self._samples(item.ms, f"{loc}.ms", probs)
                peak = item.to_a if abs(item.to_a) >= abs(item.from_a) else item.from_a
                currents = {c: (item.from_a, item.to_a) for c in item.coils}
                yield seg(n, idx, "ramp", currents, switches=raw_switches(item.coils, peak))
            elif isinstance(item, WaitItem):
                yield seg(self._samples(item.ms, f"{loc}.ms", probs), idx, "wait", {})
            if pos / self.sample_rate_hz > MAX_SEQUENCE_S:
                probs.append(
                    Problem(
                        loc=loc,
                        message=f"the sequence is longer than {MAX_SEQUENCE_S / 3600:g} h",
                        limit=MAX_SEQUENCE_S,
                    )
                )
                return
        yield seg(TAIL_SAMPLES, -1, "tail", {})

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

    def chunks(self, chunk_samples: int | None = None) -> Iterator[Chunk]:
        """Yield the quantised samples in chunks of at most ``chunk_samples`` per channel.

        A constant level is quantised once per segment (a scalar) and filled; only ramps
        are quantised sample by sample. Undriven channels are exactly 0 V.
        """
        size = chunk_samples or self.rig.daq.chunk_samples
        nch = len(self.channels)
        q = Quantiser(self.rig.daq.lsb_v, self.rig.daq.resolution_bits)
        total = self.samples_per_channel
        start = 0
        buf = np.zeros((nch, min(size, total)))
        spans: list[tuple[int, int, int]] = []
        fill = 0
        for s in self.segments():
            plan = {row: (q.scalar(v0), q.scalar(v1), v0, v1) for row, (v0, v1) in self.channel_plan(s).items()}
            done = 0
            while done < s.n:
                take = min(s.n - done, buf.shape[1] - fill)
                view = buf[:, fill : fill + take]
                view[:] = 0.0
                for row, (q0, _q1, v0, v1) in plan.items():
                    if v0 == v1:
                        view[row] = q0
                    else:
                        k = np.arange(done, done + take, dtype=np.float64)
                        view[row] = q.array(v0 + (v1 - v0) * (k / max(s.n - 1, 1)))
                spans.append((fill, take, s.item_index))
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

    def corners_after(self, played: int) -> dict[str, str]:
        """Each MPM's corner once the first ``played`` samples have played (whole pulses only)."""
        corners = dict(self.initial_corners)
        for s in self.segments():
            if s.start + s.n > played:
                break
            s.apply(corners)
        return corners

    def pulses_in(self, played: int) -> int:
        """Pulses that played whole within the first ``played`` samples."""
        return sum(1 for s in self.segments() if s.kind in PULSE_KINDS and s.start + s.n <= played)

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

    def array(self, v: Volts) -> Volts:
        """Quantise a ramp, sample by sample."""
        codes = np.rint(v / self.lsb)
        np.clip(codes, self.min_code, self.max_code, out=codes)
        out = codes * self.lsb
        out += 0.0
        return out


def compile_sequence(rig: Rig, sequence: Sequence, corners: dict[str, str] | None = None) -> CompiledSequence:
    """Compile ``sequence`` for ``rig``, finding every problem before any sample exists.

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
    lo, hi = rig.daq.min_v, rig.daq.max_v
    peak: dict[str, float] = {c.name: 0.0 for c in rig.coils if c.channel is not None}
    pulses = ramps = steps = 0
    total = 0
    final_corners = dict(start_corners)
    for s in cs.segments(problems):
        s.apply(final_corners)
        plan = cs.channel_plan(s, problems)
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
                        )
                    )
        for coil, (a0, a1) in s.coil_currents.items():
            if coil in peak:
                peak[coil] = max(peak[coil], abs(a0), abs(a1))
        if s.kind in PULSE_KINDS:
            pulses += 1
        elif s.kind == "ramp":
            ramps += 1
        if s.kind == "driving":
            steps += 1
        total = s.start + s.n
        if len(problems) > 200:
            problems.append(Problem(loc="", message="too many problems; stopped here"))
            break
    if problems:
        raise SequenceError(
            f"sequence cannot be compiled on rig {rig.name} ({len(problems)} problem(s))",
            _dedupe(problems),
            code="sequence.compile",
        )
    cs._summary = Summary(
        duration_s=total / cs.sample_rate_hz,
        samples_per_channel=total,
        sample_rate_hz=cs.sample_rate_hz,
        pulse_count=pulses,
        ramp_count=ramps,
        step_count=steps,
        peak_current_a=peak,
        initial_corners=dict(start_corners),
        final_corners=final_corners,
        channels=cs.channels,
    )
    return cs


def _dedupe(problems: list[Problem]) -> list[Problem]:
    seen: set[tuple[str, str]] = set()
    out = []
    for p in problems:
        key = (p.loc, p.message)
        if key not in seen:
            seen.add(key)
            out.append(p)
    return out

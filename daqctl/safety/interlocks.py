"""Safety interlocks: every limit checked on the whole compiled sequence before a sample is written.

Per coil, on the very levels the card will play: current, the card's range, pulse width
(lag tails and short gaps included), a leaky I²t accumulator carried across sequences,
and duty cycle; a latched emergency stop refuses every sequence until it is reset. The
result of a successful check is a :class:`CheckedSequence`, the only thing
:func:`daqctl.control.player.play` accepts: no sample can reach a channel without passing
here. What each limit judges, and how it stays cheap: ``docs/internals/safety.md``.
"""

from __future__ import annotations

import dataclasses
import math
import threading

from daqctl.errors import InterlockTripped, Problem
from daqctl.rig import Rig
from daqctl.safety._breaches import commanded_currents, output_range, scan_breaches, unique
from daqctl.safety._checked import CheckedSequence, ScanStart
from daqctl.safety._coil_scan import scan
from daqctl.safety._estop import EStopLatch
from daqctl.safety._thermal import CoilHeat, HeatState, PlayingHeat, ThermalState, cool
from daqctl.sequences import CompiledSequence

__all__ = ["CheckedSequence", "CoilHeat", "HeatState", "Interlocks", "PlayingHeat", "ScanStart", "cool"]


class Interlocks:
    """The rig's safety state: thermal accumulators, duty history and the e-stop latch.

    Thread-safe: the e-stop may be latched from any thread while a check or a play runs.
    """

    def __init__(self, rig: Rig) -> None:
        self.rig = rig
        lock = threading.Lock()
        self._thermal = ThermalState(rig, lock)
        self._estop = EStopLatch(reset_lock=lock)
        self.trips = 0

    # ---- e-stop -------------------------------------------------------------------------

    @property
    def estop_latched(self) -> bool:
        """Whether the emergency stop is latched."""
        return self._estop.latched

    @property
    def estop_reason(self) -> str | None:
        """Why the e-stop was latched, if it is."""
        return self._estop.reason

    def latch_estop(self, reason: str) -> None:
        """Latch the emergency stop (idempotent; the first reason is kept).

        Takes no lock: it is on the e-stop path, and the state lock may be held by a check's
        bookkeeping; one attribute store is atomic, and :meth:`require_clear` reads it lock-free
        too. Two e-stops at the same instant may keep either reason, never neither.
        """
        self._estop.latch(reason)

    def reset_estop(self) -> None:
        """Clear the emergency stop (an operator's explicit act)."""
        self._estop.reset()

    def require_clear(self) -> None:
        """Raise :class:`~daqctl.errors.EStopLatched` if the e-stop is latched."""
        self._estop.require_clear()

    # ---- thermal state ------------------------------------------------------------------

    def i2t_now(self, now_s: float) -> dict[str, float]:
        """Each coil's accumulator at ``now_s`` (idle since its last sequence), A²·s."""
        return self._thermal.i2t_now(now_s)

    def headroom(self, now_s: float) -> dict[str, float]:
        """Fraction of each coil's I²t budget left at ``now_s``."""
        return self._thermal.headroom(now_s)

    def commit(self, checked: CheckedSequence, start_s: float, end_s: float, completed: bool) -> None:
        """Record what a played sequence did to the coils.

        Args:
            checked: The sequence that was played.
            start_s: Device time of its first sample.
            end_s: Device time it ended (or was aborted).
            completed: ``False`` after an abort: the accumulator is then set to the
                sequence's *peak* at ``end_s`` (over-estimating the heating: the safe side),
                and the pulses are recounted up to the abort.
        """
        compiled = checked.compiled
        rate = compiled.sample_rate_hz
        if completed:
            pulses = checked.on_intervals_s
            last_end = checked.last_end_s
        else:
            played = min(compiled.samples_per_channel, max(0, math.ceil((end_s - start_s) * rate)))
            pulses, last_end = {}, {}
            for name, start in checked._start.items():
                result = scan(self.rig, compiled, name, start, played)
                pulses[name] = result.pulses_s(rate)
                last_end[name] = result.last_end / rate
        self._thermal.record(checked, start_s, end_s, completed, pulses, last_end)

    def heat(self) -> HeatState:
        """Every coil's thermal state, to persist (device time)."""
        return self._thermal.heat()

    def heat_while_playing(self, checked: CheckedSequence, start_s: float, *, slack_s: float = 0.0) -> HeatState:
        """The state to persist before ``checked`` plays from ``start_s``: a crash during it never under-counts.

        The committed state as it is, plus the sequence's bounds (:class:`PlayingHeat`): its
        accumulator peak from its planned end on (the ``commit(completed=False)`` over-estimate),
        its highest duty, and its highest level per coil (what the card may hold after a crash).
        ``slack_s``: how much later than ``start_s`` it may start.
        """
        end_s = start_s + slack_s + checked.compiled.summary.duration_s
        bound = {n: max(checked.i2t_peak[n], checked.i2t_end[n]) for n in checked.i2t_peak}
        peaks = checked.compiled.summary.peak_current_a
        current = {n: float(peaks.get(n, 0.0)) for n in checked.i2t_peak}
        playing = PlayingHeat(start_s, end_s, bound, dict(checked.duty_peak), current)
        return dataclasses.replace(self.heat(), playing=playing)

    def restore(self, heat: HeatState, now_s: float, *, held_until_s: float | None = None) -> None:
        """Take a persisted state (device time), ``now_s`` being the present.

        A :attr:`HeatState.playing` left behind means the process died while a sequence may
        have played: its bounds are taken (see :class:`PlayingHeat`). Times in the future (a
        clock set back) never cool. Coils the state does not name keep their idle state.

        ``held_until_s``: a real card holds the last sample generated after its driver died
        (NI, "Initialized States for Terminals and Output Channels": the 673x keeps its last
        value), so each coil may have carried its highest level (:attr:`PlayingHeat.current_a`)
        from the crash, any time from the sequence's start to its end, until the outputs were
        seen at 0 V (a watchdog's record) or, when nothing recorded it, until now (the open
        that precedes this writes 0 V). ``None``: the outputs died with the process (the
        simulator). Held at ``I``, ``dH/dt = I² − H/τ`` (the module's leaky accumulator), so
        :func:`cool` with ``I`` in place of the idle current; that is monotone in the crash
        time, whose worst value is then at one end of its range.
        """
        self._thermal.restore(heat, now_s, held_until_s)

    # ---- the check ----------------------------------------------------------------------

    def check(self, compiled: CompiledSequence, now_s: float, *, validation_only: bool = False) -> CheckedSequence:
        """Check every limit on the whole sequence, starting from the state at ``now_s``.

        Args:
            compiled: The sequence.
            now_s: Device time the thermal state is cooled to (the earliest the sequence can start).
            validation_only: Check the limits even while the e-stop is latched, so that a lab
                can pre-check a sequence during a stop; the result is never playable.

        Raises:
            EStopLatched: the e-stop is latched (unless ``validation_only``).
            InterlockTripped: one problem per violation, naming item index, coil, value and limit.
        """
        if not validation_only:
            self.require_clear()
        # Every limit is judged before any refusal, so one answer lists every problem: an item
        # asking too much current does not hide a pulse too long or a budget run out elsewhere.
        commanded = commanded_currents(self.rig, compiled, self._thermal.coils)
        ranges = output_range(self.rig, compiled)
        over = {(p.loc, p.coil) for p in commanded}
        starts = self._thermal.starts(compiled.sample_rate_hz, now_s)
        rate = compiled.sample_rate_hz
        total = compiled.samples_per_channel
        i2t_end: dict[str, float] = {}
        i2t_peak: dict[str, float] = {}
        duty: dict[str, float] = {}
        pulses: dict[str, list[tuple[float, float]]] = {}
        last_end: dict[str, float] = {}
        found: list[tuple[int, int, int, Problem]] = []
        for order, (name, start) in enumerate(starts.items()):
            result = scan(self.rig, compiled, name, start, total)
            i2t_end[name], i2t_peak[name] = float(result.i2t_end), float(result.i2t_peak)
            duty[name] = float(result.duty_peak)
            last_end[name] = result.last_end / rate
            pulses[name] = result.pulses_s(rate)
            found += [(item, order, kind, p) for item, kind, p in scan_breaches(self.rig, name, result, rate, over)]
        if commanded or ranges or found:
            self.trips += 1
            located = [(int(p.loc[6:-1]), -1, -1, p.problem) for p in commanded] + found
            problems = [p for *_, p in sorted(located, key=lambda f: f[:3])] + ranges
            code = "interlock.current" if commanded or ranges else "interlock.tripped"
            raise InterlockTripped(f"interlock: {len(problems)} problem(s)", unique(problems), code=code)
        return CheckedSequence(
            compiled=compiled,
            i2t_end=i2t_end,
            i2t_peak=i2t_peak,
            i2t_headroom={n: 1.0 - i2t_peak[n] / self.rig.coil_limits(n).i2t_budget_a2s for n in i2t_peak},
            duty_peak=duty,
            on_intervals_s=pulses,
            checked_at_s=now_s,
            last_end_s=last_end,
            playable=not validation_only,
            _start=starts,
        )

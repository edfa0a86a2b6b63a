"""Safety interlocks: every limit checked on the whole compiled sequence before a sample is written.

Checks, per coil, on the very levels the card will play (quantised volts turned
back into coil current through the converter's calibration, ``I = gain·V + offset``,
its idle current at 0 V included):

* ``|I|`` against the coil's ``max_current_a`` (and its converter's);
* the output range of the card;
* pulse width: the longest run of flowing current (``|I|`` above
  :data:`~daqctl.rig.config.FLOW_THRESHOLD_A`) against ``max_pulse_ms``, each run counted
  until the converter's first-order lag has brought the current back under the
  threshold (its lag tail), and a gap shorter than the coil's minimum off-time
  (:meth:`~daqctl.rig.config.Rig.min_off_ms`, never below what the lag sets) not ending a
  pulse: through the lag the coil never stops carrying current;
* heating: a leaky I²t accumulator per coil, ``dH/dt = I² − H/τ``, discretised
  exactly per sample as ``H[k] = a·H[k−1] + I[k]²·Δt`` with ``a = exp(−Δt/τ)``,
  carried across sequences and, between them, fed by the converter's idle current
  (``H → I₀²·τ``) and cooled by the device clock. It is judged on the commanded
  current: the lag's slower rise and tail together carry less than that
  (``∫i² ≈ I²·(T − τ_lag)`` for a pulse of width ``T``), so this errs on the safe side;
* duty cycle: the largest fraction of any ``duty_window_s`` window with current
  flowing (pulses as above, lag tails included), across sequence boundaries.

Checking costs what the sequence has segments, not what it lasts: constant levels
are judged in closed form and repeated blocks are walked without being expanded
(:mod:`daqctl.safety._scan`).

A latched emergency stop refuses every sequence until :meth:`Interlocks.reset`.

The result of a successful check is a :class:`CheckedSequence`, the only thing
:func:`daqctl.control.player.play` accepts: no sample can reach a channel without
passing here.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from dataclasses import dataclass, field

import numpy as np

from daqctl.errors import EStopLatched, InterlockTripped, Problem
from daqctl.rig.config import FLOW_THRESHOLD_A, CoilLimits, Rig
from daqctl.safety._scan import (
    NO_TRIP,
    TRIP_AT,
    TRIP_CURRENT,
    TRIP_DUTY,
    TRIP_I2T,
    TRIP_WIDTH,
    WIDTH_GAPS,
    scan_coil,
)
from daqctl.sequences.compiler import CompiledSequence


@dataclass(frozen=True)
class _ScanStart:
    """A coil's state at the start of a checked sequence: what an abort's recount starts from."""

    i2t: float
    hist_s: np.ndarray
    hist_e: np.ndarray
    #: Commanded end of the last of them, samples (≤ its end in ``hist_e``, where its lag tail ends).
    hist_end: int = 0


@dataclass(frozen=True)
class CheckedSequence:
    """A compiled sequence that passed every interlock for a given starting state."""

    compiled: CompiledSequence
    #: Accumulator per coil at the end of the sequence, A²·s.
    i2t_end: dict[str, float]
    #: Highest accumulator per coil during the sequence, A²·s.
    i2t_peak: dict[str, float]
    #: Fraction of each coil's I²t budget left at its closest (1 − peak / budget).
    i2t_headroom: dict[str, float]
    #: Highest duty over any window, per coil.
    duty_peak: dict[str, float]
    #: Pulses of each coil (s from the sequence's start; a negative start: a pulse of an earlier
    #: sequence this one continues) within the last duty window, to carry forward.
    on_intervals_s: dict[str, list[tuple[float, float]]]
    checked_at_s: float
    #: Commanded end of each coil's last pulse, s from the sequence's start (its tail ends later).
    last_end_s: dict[str, float] = field(default_factory=dict)
    #: ``False`` for a validation-only check (made even while the e-stop is latched):
    #: :func:`~daqctl.control.player.play` refuses it, so only a check with the e-stop clear plays.
    playable: bool = True
    _start: dict[str, _ScanStart] = field(default_factory=dict, repr=False)


@dataclass
class _CoilState:
    """One coil's thermal state: the accumulator at ``t_s`` and its recent pulses (device time)."""

    i2t: float
    t_s: float
    on_s: list[tuple[float, float]] = field(default_factory=list)
    #: Commanded end of the last pulse in ``on_s`` (its tail ends later); ``None``: not known
    #: (a restored state), and a gap is then measured from where its tail ended.
    last_end_s: float | None = None


@dataclass(frozen=True)
class CoilHeat:
    """One coil's heat as it outlives a process: the accumulator at ``at_s`` and the recent pulses."""

    i2t_a2s: float
    at_s: float
    pulses_s: tuple[tuple[float, float], ...] = ()


@dataclass(frozen=True)
class PlayingHeat:
    """What a sequence that may be playing can have added, bounded before its first sample.

    If the process dies while it plays, nobody commits it; the next start takes these
    bounds instead: each coil's accumulator at most the sequence's peak (``i2t_a2s``, valid
    from ``end_s``: it cools only after the sequence would have ended), and at most
    ``duty`` of any duty window carrying current, up to the crash. On a real card the
    outputs then hold the last sample generated until something writes 0 V (the card has
    no watchdog of its own): ``current_a`` is the most each coil can carry meanwhile, the
    sequence's highest level (see :meth:`Interlocks.restore`).
    """

    start_s: float
    end_s: float
    i2t_a2s: dict[str, float]
    duty: dict[str, float]
    current_a: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class HeatState:
    """The thermal state of every coil (times on one clock: the device's, or the wall's when stored)."""

    coils: dict[str, CoilHeat]
    playing: PlayingHeat | None = None

    def shifted(self, dt_s: float) -> HeatState:
        """The same state with every time moved by ``dt_s`` (device clock ↔ wall clock)."""
        playing = self.playing
        return HeatState(
            coils={
                n: CoilHeat(c.i2t_a2s, c.at_s + dt_s, tuple((a + dt_s, b + dt_s) for a, b in c.pulses_s))
                for n, c in self.coils.items()
            },
            playing=None
            if playing is None
            else dataclasses.replace(playing, start_s=playing.start_s + dt_s, end_s=playing.end_s + dt_s),
        )


def cool(i2t: float, dt_s: float, idle_a: float, tau_s: float) -> float:
    """The accumulator ``dt_s`` later with the coil carrying its idle current ``idle_a`` meanwhile.

    ``dH/dt = I₀² − H/τ`` from ``H``: ``H·e^(−t/τ) + I₀²·τ·(1 − e^(−t/τ))``.
    """
    decay = math.exp(-max(0.0, dt_s) / tau_s)
    return i2t * decay + idle_a * idle_a * tau_s * (1.0 - decay)


class Interlocks:
    """The rig's safety state: thermal accumulators, duty history and the e-stop latch.

    Thread-safe: the e-stop may be latched from any thread while a check or a play runs.
    """

    def __init__(self, rig: Rig) -> None:
        self.rig = rig
        self._lock = threading.Lock()
        wired = [c for c in rig.coils if c.channel is not None]
        self._idle_a = {c.name: rig.converter_by_channel[c.channel].offset_a for c in wired if c.channel}
        # Before anything is known the coils have idled for ever: H = I₀²·τ, no pulses.
        self._state: dict[str, _CoilState] = {
            c.name: _CoilState(self._idle_a[c.name] ** 2 * rig.coil_limits(c.name).cooling_tau_s, 0.0) for c in wired
        }
        self._estop_reason: str | None = None
        self.trips = 0

    # ---- e-stop -------------------------------------------------------------------------

    @property
    def estop_latched(self) -> bool:
        """Whether the emergency stop is latched."""
        return self._estop_reason is not None

    @property
    def estop_reason(self) -> str | None:
        """Why the e-stop was latched, if it is."""
        return self._estop_reason

    def latch_estop(self, reason: str) -> None:
        """Latch the emergency stop (idempotent; the first reason is kept).

        Takes no lock: it is on the e-stop path, and the state lock may be held by a check's
        bookkeeping; one attribute store is atomic, and :meth:`require_clear` reads it lock-free
        too. Two e-stops at the same instant may keep either reason, never neither.
        """
        if self._estop_reason is None:
            self._estop_reason = reason

    def reset_estop(self) -> None:
        """Clear the emergency stop (an operator's explicit act)."""
        with self._lock:
            self._estop_reason = None

    def require_clear(self) -> None:
        """Raise :class:`EStopLatched` if the e-stop is latched."""
        reason = self._estop_reason
        if reason is not None:
            raise EStopLatched(
                f"emergency stop latched ({reason}): reset it before playing",
                [Problem(loc="estop", message=f"emergency stop latched: {reason}")],
                code="interlock.estop",
            )

    # ---- thermal state ------------------------------------------------------------------

    def i2t_now(self, now_s: float) -> dict[str, float]:
        """Each coil's accumulator at ``now_s`` (idle since its last sequence), A²·s."""
        with self._lock:
            return {
                name: cool(st.i2t, now_s - st.t_s, self._idle_a[name], self.rig.coil_limits(name).cooling_tau_s)
                for name, st in self._state.items()
            }

    def headroom(self, now_s: float) -> dict[str, float]:
        """Fraction of each coil's I²t budget left at ``now_s``."""
        return {name: 1.0 - h / self.rig.coil_limits(name).i2t_budget_a2s for name, h in self.i2t_now(now_s).items()}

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
                *_, out_s, out_e, last = self._scan(compiled, name, start, played)
                pulses[name] = [(a / rate, b / rate) for a, b in zip(out_s.tolist(), out_e.tolist(), strict=True)]
                last_end[name] = last / rate
        duration_s = compiled.samples_per_channel / rate
        delay_s = max(0.0, start_s - checked.checked_at_s)
        with self._lock:
            for name, st in self._state.items():
                tau = self.rig.coil_limits(name).cooling_tau_s
                if completed:
                    # The check started the sequence at checked_at_s; it started delay_s later, and the
                    # coil cooled meanwhile. The accumulator is linear in its start: H_end moves by
                    # e^(−T/τ) times the change of H at the start.
                    h0 = checked._start[name].i2t if name in checked._start else 0.0
                    moved = cool(h0, delay_s, self._idle_a[name], tau) - h0
                    st.i2t = checked.i2t_end[name] + math.exp(-duration_s / tau) * moved
                else:
                    st.i2t = max(checked.i2t_peak[name], checked.i2t_end[name])
                st.t_s = end_s
                history = list(st.on_s)
                for a, b in pulses.get(name, []):
                    if b <= 0:
                        continue  # an earlier sequence's, already in the history
                    if a < 0 and history:  # the history's last pulse, continued by this sequence
                        history[-1] = (history[-1][0], start_s + b)
                    else:
                        history.append((start_s + a, start_s + b))
                st.on_s = _recent(history, end_s - self.rig.coil_limits(name).duty_window_s)
                if last_end.get(name, 0.0) > 0 and st.on_s:  # its last pulse is (or continues into) this one's
                    st.last_end_s = start_s + last_end[name]

    def heat(self) -> HeatState:
        """Every coil's thermal state, to persist (device time)."""
        with self._lock:
            return HeatState({n: CoilHeat(st.i2t, st.t_s, tuple(st.on_s)) for n, st in self._state.items()})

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
        playing = heat.playing
        with self._lock:
            for name, st in self._state.items():
                saved = heat.coils.get(name)
                lim = self.rig.coil_limits(name)
                idle = self._idle_a[name]
                if saved is not None:
                    st.i2t = cool(saved.i2t_a2s, now_s - saved.at_s, idle, lim.cooling_tau_s)
                    st.on_s = [(a, min(b, now_s)) for a, b in saved.pulses_s if a < now_s]
                    st.last_end_s = None
                else:
                    st.i2t = cool(st.i2t, now_s - st.t_s, idle, lim.cooling_tau_s)
                st.t_s = now_s
                if playing is None or name not in playing.i2t_a2s:
                    continue
                peak = playing.i2t_a2s[name]
                tau = lim.cooling_tau_s
                st.i2t = max(st.i2t, cool(peak, now_s - playing.end_s, idle, tau))
                duty = playing.duty.get(name, 0.0)
                crash_s = min(playing.end_s, now_s)
                if duty > 0 and crash_s > playing.start_s:
                    # At most ``duty`` of any window carried current, up to the crash: put it
                    # where it weighs most, right before it.
                    on_from = max(playing.start_s, crash_s - duty * lim.duty_window_s)
                    st.on_s = _merged([*st.on_s, (on_from, crash_s)])
                held_a = playing.current_a.get(name, 0.0)
                if held_until_s is None or held_a <= 0.0:
                    continue
                zero_s = min(max(held_until_s, playing.start_s), now_s)
                worst = max(
                    cool(cool(peak, zero_s - crash, held_a, tau), now_s - zero_s, idle, tau)
                    for crash in (playing.start_s, min(playing.end_s, zero_s))
                )
                st.i2t = max(st.i2t, worst)
                if held_a > FLOW_THRESHOLD_A and zero_s > playing.start_s:
                    # Flowing from a crash as early as the start until the zero.
                    st.on_s = _merged([*st.on_s, (playing.start_s, zero_s)])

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
        commanded = self._commanded_currents(compiled)
        ranges = self._output_range(compiled)
        over = {(p.loc, p.coil) for p in commanded}
        starts = self._starts(compiled, now_s)
        rate = compiled.sample_rate_hz
        total = compiled.samples_per_channel
        i2t_end: dict[str, float] = {}
        i2t_peak: dict[str, float] = {}
        duty: dict[str, float] = {}
        pulses: dict[str, list[tuple[float, float]]] = {}
        last_end: dict[str, float] = {}
        found: list[tuple[int, int, int, Problem]] = []
        for order, (name, start) in enumerate(starts.items()):
            h_end, h_peak, duty_peak, trip_item, trip_value, out_s, out_e, last = self._scan(
                compiled, name, start, total
            )
            i2t_end[name], i2t_peak[name], duty[name] = float(h_end), float(h_peak), float(duty_peak)
            last_end[name] = last / rate
            pulses[name] = [(a / rate, b / rate) for a, b in zip(out_s.tolist(), out_e.tolist(), strict=True)]
            for kind in (TRIP_CURRENT, TRIP_I2T, TRIP_WIDTH, TRIP_DUTY):
                item = int(trip_item[kind])
                if item == NO_TRIP or (kind == TRIP_CURRENT and (f"items[{item}]", name) in over):
                    continue  # (a current the item commands is said once, by the commanded check)
                at = int(trip_value[TRIP_AT + kind])
                p = self._problem(name, kind, item, float(trip_value[kind]), rate, int(trip_value[WIDTH_GAPS]), at)
                found.append((item, order, kind, p))
        if commanded or ranges or found:
            self.trips += 1
            located = [(int(p.loc[6:-1]), -1, -1, p.problem) for p in commanded] + found
            problems = [p for *_, p in sorted(located, key=lambda f: f[:3])] + ranges
            code = "interlock.current" if commanded or ranges else "interlock.tripped"
            raise InterlockTripped(f"interlock: {len(problems)} problem(s)", _unique(problems), code=code)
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

    def _commanded_currents(self, compiled: CompiledSequence) -> list[_Commanded]:
        """Every item asking a coil for more than its limit (each distinct set of currents judged once)."""
        plan = compiled.plan
        problems: list[_Commanded] = []
        for ref, currents in enumerate(plan.commanded):
            over = [
                (coil, peak, lim)
                for coil, peak in currents.items()
                if coil in self._state and peak > (lim := self.rig.coil_limits(coil).max_current_a) + 1e-9
            ]
            if not over:
                continue
            items = np.unique(plan.rec_item[plan.rec_commanded == ref]).tolist()
            for item in items:
                for coil, peak, lim in over:
                    message = f"coil {coil} current {peak:g} A exceeds its limit {lim:g} A (item {item + 1} asks it)"
                    problem = Problem(loc=f"items[{item}]", message=message, value=peak, limit=lim, kind="current")
                    problems.append(_Commanded(problem.loc, coil, problem))
        problems.sort(key=lambda p: int(p.loc[6:-1]))
        return problems

    def _output_range(self, compiled: CompiledSequence) -> list[Problem]:
        """The card's range, on every quantised level and ramp end (a ramp's samples lie between its ends)."""
        plan = compiled.plan
        lo, hi = self.rig.daq.min_v, self.rig.daq.max_v
        rq0, rq1 = plan.ramp_q(compiled.quantiser)
        volts = np.concatenate([plan.levels, rq0, rq1], axis=0)
        problems = []
        for row in np.flatnonzero((volts < lo).any(axis=0) | (volts > hi).any(axis=0)).tolist():
            worst = float(np.abs(volts[:, row]).max())
            problems.append(
                Problem(
                    loc="items",
                    message=f"channel {compiled.channels[row]} outside [{lo:g}, {hi:g}] V",
                    value=worst,
                    limit=[lo, hi],
                    kind="range",
                )
            )
        return problems

    def _starts(self, compiled: CompiledSequence, now_s: float) -> dict[str, _ScanStart]:
        """Each coil's accumulator cooled to ``now_s`` and its recent pulses, in samples before it."""
        rate = compiled.sample_rate_hz
        i2t = self.i2t_now(now_s)
        out = {}
        with self._lock:
            for name, st in self._state.items():
                window = self.rig.coil_limits(name).duty_window_s
                recent = _recent(st.on_s, now_s - window)
                last_s = recent[-1][1] if recent else now_s
                if recent and st.last_end_s is not None:
                    last_s = min(last_s, st.last_end_s)
                out[name] = _ScanStart(
                    i2t=i2t[name],
                    hist_s=np.array([min(0, round((a - now_s) * rate)) for a, _ in recent], dtype=np.int64),
                    hist_e=np.array([min(0, round((b - now_s) * rate)) for _, b in recent], dtype=np.int64),
                    hist_end=min(0, round((last_s - now_s) * rate)),
                )
        return out

    def _scan(
        self, compiled: CompiledSequence, name: str, start: _ScanStart, until: int
    ) -> tuple[float, float, float, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
        """One coil through :func:`~daqctl.safety._scan.scan_coil` over the first ``until`` samples."""
        rig = self.rig
        coil = rig.coil_by_name[name]
        assert coil.channel is not None
        conv = rig.converter_by_channel[coil.channel]
        row = rig.channel_index[coil.channel]
        lim: CoilLimits = rig.coil_limits(name)
        plan = compiled.plan
        q = compiled.quantiser
        rate = compiled.sample_rate_hz
        window = max(1, round(lim.duty_window_s * rate))
        level_a = coil.sign * (conv.gain_a_per_v * plan.levels[:, row] + conv.offset_a)
        # Room for every pulse one duty window can hold (each takes a sample and a gap), or for
        # every pulse the plan can make at all, whichever is fewer.
        per_rec = np.where(plan.rec_ref >= 0, 1, plan.rec_n // 2 + 1)
        cum = np.concatenate([[0], np.cumsum(per_rec)])
        pulses_max = int(np.sum((cum[plan.blk_first + plan.blk_count] - cum[plan.blk_first]) * plan.blk_repeat))
        capacity = min(window // 2 + 3, pulses_max + 3) + len(start.hist_s) + 2
        result: tuple[float, float, float, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int] = scan_coil(
            np.ascontiguousarray(level_a),
            np.ascontiguousarray(plan.ramp_v0[:, row]),
            np.ascontiguousarray(plan.ramp_v1[:, row]),
            plan.rec_n,
            plan.rec_ref,
            plan.rec_item,
            plan.blk_first,
            plan.blk_count,
            plan.blk_repeat,
            until,
            conv.gain_a_per_v,
            conv.offset_a,
            float(coil.sign),
            q.lsb,
            float(q.min_code),
            float(q.max_code),
            1.0 / rate,
            lim.cooling_tau_s,
            start.i2t,
            # The DAC rounds to the nearest code: a commanded value exactly at the limit may come
            # out half a code above it.
            lim.max_current_a + abs(conv.gain_a_per_v) * q.lsb * 0.5 + 1e-9,
            lim.i2t_budget_a2s,
            lim.max_pulse_ms * 1e-3 * rate + 0.5,
            rig.min_off_ms(name) * 1e-3 * rate,
            window,
            lim.max_duty,
            FLOW_THRESHOLD_A,
            conv.lag_ms * 1e-3 * rate,
            coil.sign * conv.offset_a,
            start.hist_s,
            start.hist_e,
            start.hist_end,
            capacity,
        )
        return result

    def _problem(self, name: str, kind: int, item: int, value: float, rate: float, gaps: int, at: int) -> Problem:
        """One breach, located: the item (``loc`` from 0; the message counts from 1, as the page does) and the time."""
        lim = self.rig.coil_limits(name)
        loc = f"items[{item}]"
        # A pulse begun in an earlier sequence (and continued here) started before this one: t = 0.
        when = f"{max(at, 0) / rate:.6g} s into the sequence, in item {item + 1}"
        if kind == TRIP_CURRENT:
            return Problem(
                loc=loc,
                message=f"coil {name} current {value:.4g} A exceeds its limit {lim.max_current_a:g} A, {when}",
                value=round(value, 6),
                limit=lim.max_current_a,
                kind="current",
            )
        if kind == TRIP_I2T:
            return Problem(
                loc=loc,
                message=(
                    f"coil {name} I²t {value:.4g} A²s exceeds its budget "
                    f"{lim.i2t_budget_a2s:g} A²s (τ {lim.cooling_tau_s:g} s): the budget runs out {when}"
                ),
                value=round(value, 6),
                limit=lim.i2t_budget_a2s,
                kind="i2t",
            )
        if kind == TRIP_WIDTH:
            width_ms = value / rate * 1e3
            min_off = self.rig.min_off_ms(name)
            coil = self.rig.coil_by_name[name]
            lagged = coil.channel is not None and self.rig.converter_by_channel[coil.channel].lag_ms > 0
            bridged = (
                f" ({gaps} gap(s) shorter than its {min_off:.3g} ms minimum off-time do not end a pulse: "
                "through the converter's lag the coil still carries current)"
                if gaps
                else ""
            )
            if lagged:
                bridged += f"; counted until the converter's lag brings its current under {FLOW_THRESHOLD_A * 1e3:g} mA"
            return Problem(
                loc=loc,
                message=(
                    f"coil {name} carries current for {width_ms:.4g} ms without a break, "
                    f"longer than its {lim.max_pulse_ms:g} ms limit{bridged}; the pulse starts {when}"
                ),
                value=round(width_ms, 6),
                limit=lim.max_pulse_ms,
                kind="width",
            )
        return Problem(
            loc=loc,
            message=(
                f"coil {name} duty {value:.1%} over {lim.duty_window_s:g} s exceeds {lim.max_duty:.0%} "
                f"(the window ending {when})"
            ),
            value=round(value, 6),
            limit=lim.max_duty,
            kind="duty",
        )


@dataclass(frozen=True)
class _Commanded:
    """A current an item commands over a coil's limit: the problem, and the coil it names."""

    loc: str
    coil: str
    problem: Problem


def _recent(pulses: list[tuple[float, float]], since_s: float) -> list[tuple[float, float]]:
    """The pulses ending after ``since_s``, and the last one in any case (a short gap may continue it)."""
    out = [p for p in pulses[:-1] if p[1] > since_s]
    if pulses:
        out.append(pulses[-1])
    return out


def _merged(pulses: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Pulses in time order, overlapping ones joined."""
    out: list[tuple[float, float]] = []
    for a, b in sorted(pulses):
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return out


def _unique(problems: list[Problem]) -> list[Problem]:
    seen: set[tuple[str, str]] = set()
    out = []
    for p in problems:
        if (p.loc, p.message) not in seen:
            seen.add((p.loc, p.message))
            out.append(p)
    return out

"""The coils' thermal state: each coil's I²t accumulator and its recent pulses, on the device clock.

Carried across sequences: cooled (fed by the converter's idle current) between them,
updated when one has played (or was aborted: the safe side), persisted and restored
with a sequence's bounds after a crash. The physics is in ``docs/internals/safety.md``.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from dataclasses import dataclass, field

import numpy as np

from daqctl.rig import FLOW_THRESHOLD_A, Rig
from daqctl.safety._checked import CheckedSequence, ScanStart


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
    sequence's highest level (see :meth:`~daqctl.safety.interlocks.Interlocks.restore`).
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


class ThermalState:
    """Every wired coil's accumulator and duty history, under ``lock`` (a check may run on any thread)."""

    def __init__(self, rig: Rig, lock: threading.Lock) -> None:
        self.rig = rig
        self.lock = lock
        wired = [c for c in rig.coils if c.channel is not None]
        #: Each wired coil's current with 0 V in (its converter's offset), A.
        self.idle_a = {c.name: rig.converter_by_channel[c.channel].offset_a for c in wired if c.channel}
        # Before anything is known the coils have idled for ever: H = I₀²·τ, no pulses.
        self._coils: dict[str, _CoilState] = {
            c.name: _CoilState(self.idle_a[c.name] ** 2 * rig.coil_limits(c.name).cooling_tau_s, 0.0) for c in wired
        }

    @property
    def coils(self) -> frozenset[str]:
        """The wired coils: the ones with a thermal state."""
        return frozenset(self._coils)

    def i2t_now(self, now_s: float) -> dict[str, float]:
        """Each coil's accumulator at ``now_s`` (idle since its last sequence), A²·s."""
        with self.lock:
            return {
                name: cool(st.i2t, now_s - st.t_s, self.idle_a[name], self.rig.coil_limits(name).cooling_tau_s)
                for name, st in self._coils.items()
            }

    def headroom(self, now_s: float) -> dict[str, float]:
        """Fraction of each coil's I²t budget left at ``now_s``."""
        return {name: 1.0 - h / self.rig.coil_limits(name).i2t_budget_a2s for name, h in self.i2t_now(now_s).items()}

    def starts(self, rate_hz: float, now_s: float) -> dict[str, ScanStart]:
        """Each coil's accumulator cooled to ``now_s`` and its recent pulses, in samples before it."""
        i2t = self.i2t_now(now_s)
        out = {}
        with self.lock:
            for name, st in self._coils.items():
                window = self.rig.coil_limits(name).duty_window_s
                recent = recent_pulses(st.on_s, now_s - window)
                last_s = recent[-1][1] if recent else now_s
                if recent and st.last_end_s is not None:
                    last_s = min(last_s, st.last_end_s)
                out[name] = ScanStart(
                    i2t=i2t[name],
                    hist_s=np.array([min(0, round((a - now_s) * rate_hz)) for a, _ in recent], dtype=np.int64),
                    hist_e=np.array([min(0, round((b - now_s) * rate_hz)) for _, b in recent], dtype=np.int64),
                    hist_end=min(0, round((last_s - now_s) * rate_hz)),
                )
        return out

    def record(
        self,
        checked: CheckedSequence,
        start_s: float,
        end_s: float,
        completed: bool,
        pulses: dict[str, list[tuple[float, float]]],
        last_end: dict[str, float],
    ) -> None:
        """What ``checked`` did to the coils from ``start_s`` to ``end_s`` (see :meth:`Interlocks.commit`).

        ``pulses`` and ``last_end``: each coil's pulses and last commanded end, s from its start.
        """
        duration_s = checked.compiled.samples_per_channel / checked.compiled.sample_rate_hz
        delay_s = max(0.0, start_s - checked.checked_at_s)
        with self.lock:
            for name, st in self._coils.items():
                tau = self.rig.coil_limits(name).cooling_tau_s
                if completed:
                    # The check started the sequence at checked_at_s; it started delay_s later, and the
                    # coil cooled meanwhile. The accumulator is linear in its start: H_end moves by
                    # e^(−T/τ) times the change of H at the start.
                    h0 = checked._start[name].i2t if name in checked._start else 0.0
                    moved = cool(h0, delay_s, self.idle_a[name], tau) - h0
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
                st.on_s = recent_pulses(history, end_s - self.rig.coil_limits(name).duty_window_s)
                if last_end.get(name, 0.0) > 0 and st.on_s:  # its last pulse is (or continues into) this one's
                    st.last_end_s = start_s + last_end[name]

    def heat(self) -> HeatState:
        """Every coil's thermal state, to persist (device time)."""
        with self.lock:
            return HeatState({n: CoilHeat(st.i2t, st.t_s, tuple(st.on_s)) for n, st in self._coils.items()})

    def restore(self, heat: HeatState, now_s: float, held_until_s: float | None) -> None:
        """Take a persisted state (see :meth:`~daqctl.safety.interlocks.Interlocks.restore`)."""
        playing = heat.playing
        with self.lock:
            for name, st in self._coils.items():
                saved = heat.coils.get(name)
                lim = self.rig.coil_limits(name)
                idle = self.idle_a[name]
                if saved is not None:
                    st.i2t = cool(saved.i2t_a2s, now_s - saved.at_s, idle, lim.cooling_tau_s)
                    st.on_s = [(a, min(b, now_s)) for a, b in saved.pulses_s if a < now_s]
                    st.last_end_s = None
                else:
                    st.i2t = cool(st.i2t, now_s - st.t_s, idle, lim.cooling_tau_s)
                st.t_s = now_s
                if playing is not None and name in playing.i2t_a2s:
                    self._take_playing_bounds(name, st, playing, now_s, held_until_s)

    def _take_playing_bounds(
        self, name: str, st: _CoilState, playing: PlayingHeat, now_s: float, held_until_s: float | None
    ) -> None:
        """One coil's share of a sequence that may have played when the process died (:class:`PlayingHeat`)."""
        lim = self.rig.coil_limits(name)
        idle = self.idle_a[name]
        peak = playing.i2t_a2s[name]
        tau = lim.cooling_tau_s
        st.i2t = max(st.i2t, cool(peak, now_s - playing.end_s, idle, tau))
        duty = playing.duty.get(name, 0.0)
        crash_s = min(playing.end_s, now_s)
        if duty > 0 and crash_s > playing.start_s:
            # At most ``duty`` of any window carried current, up to the crash: put it
            # where it weighs most, right before it.
            on_from = max(playing.start_s, crash_s - duty * lim.duty_window_s)
            st.on_s = merged_pulses([*st.on_s, (on_from, crash_s)])
        held_a = playing.current_a.get(name, 0.0)
        if held_until_s is None or held_a <= 0.0:
            return
        zero_s = min(max(held_until_s, playing.start_s), now_s)
        worst = max(
            cool(cool(peak, zero_s - crash, held_a, tau), now_s - zero_s, idle, tau)
            for crash in (playing.start_s, min(playing.end_s, zero_s))
        )
        st.i2t = max(st.i2t, worst)
        if held_a > FLOW_THRESHOLD_A and zero_s > playing.start_s:
            # Flowing from a crash as early as the start until the zero.
            st.on_s = merged_pulses([*st.on_s, (playing.start_s, zero_s)])


def recent_pulses(pulses: list[tuple[float, float]], since_s: float) -> list[tuple[float, float]]:
    """The pulses ending after ``since_s``, and the last one in any case (a short gap may continue it)."""
    out = [p for p in pulses[:-1] if p[1] > since_s]
    if pulses:
        out.append(pulses[-1])
    return out


def merged_pulses(pulses: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Pulses in time order, overlapping ones joined."""
    out: list[tuple[float, float]] = []
    for a, b in sorted(pulses):
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return out

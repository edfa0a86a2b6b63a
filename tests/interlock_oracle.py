"""An independent per-sample oracle of the interlocks, for tests: plain numpy over the samples played.

It shares nothing with :mod:`daqctl.interlocks` but the rig's definitions (the flow
threshold, each coil's minimum off-time and limits): the current is rebuilt from the
card's volts, the accumulator is filtered sample by sample, pulses are found and
merged across short gaps, and the duty is a sliding-window sum.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from daqctl.config import FLOW_THRESHOLD_A, Rig


@dataclass(frozen=True)
class CoilVerdict:
    """What one coil's current does, judged on every sample."""

    i2t_peak: float
    i2t_end: float
    longest_pulse: int  # samples, short gaps included
    duty_peak: float
    peak_a: float


def judge(rig: Rig, volts: np.ndarray) -> dict[str, CoilVerdict]:
    """Each wired coil's verdict for ``volts`` (rows as ``rig.daq.channels``), from a cold, idle start."""
    rate = rig.daq.sample_rate_hz
    dt = 1.0 / rate
    out = {}
    for coil in rig.coils:
        if coil.channel is None:
            continue
        conv = rig.converter_by_channel[coil.channel]
        lim = rig.coil_limits(coil.name)
        current = coil.sign * (conv.gain_a_per_v * volts[rig.channel_index[coil.channel]] + conv.offset_a)
        tau = lim.cooling_tau_s
        a = math.exp(-dt / tau)
        h0 = conv.offset_a**2 * tau  # idle for ever before
        h = lfilter([dt], [1.0, -a], current * current, zi=[a * h0])[0]
        flowing = np.abs(current) > FLOW_THRESHOLD_A
        edges = np.flatnonzero(np.diff(np.concatenate([[0], flowing.astype(np.int8), [0]])))
        starts, ends = list(edges[::2]), list(edges[1::2])
        min_off = rig.min_off_ms(coil.name) * 1e-3 * rate
        merged: list[list[int]] = []
        for s, e in zip(starts, ends, strict=True):
            if merged and (s - merged[-1][1] < min_off):
                merged[-1][1] = e
            else:
                merged.append([s, e])
        on = np.zeros(len(current) + 1)
        for s, e in merged:
            on[s] += 1
            on[e] -= 1
        on = np.cumsum(on)[:-1]
        window = max(1, round(lim.duty_window_s * rate))
        c = np.concatenate([[0.0], np.cumsum(on)])
        k = np.arange(len(current))
        sums = c[k + 1] - c[np.maximum(0, k + 1 - window)]
        out[coil.name] = CoilVerdict(
            i2t_peak=float(max(h0, h.max())),
            i2t_end=float(h[-1]),
            longest_pulse=max((e - s for s, e in merged), default=0),
            duty_peak=float(sums.max() / window) if len(sums) else 0.0,
            peak_a=float(np.abs(current).max()),
        )
    return out


def breaches(rig: Rig, verdicts: dict[str, CoilVerdict], *, margin: float = 1e-6) -> set[tuple[str, str]]:
    """(coil, limit) of every limit clearly exceeded; borderline cases (within ``margin``) are left out."""
    lsb = rig.daq.lsb_v
    rate = rig.daq.sample_rate_hz
    out = set()
    for name, v in verdicts.items():
        lim = rig.coil_limits(name)
        coil = rig.coil_by_name[name]
        assert coil.channel is not None
        gain = abs(rig.converter_by_channel[coil.channel].gain_a_per_v)
        if v.peak_a > lim.max_current_a + gain * lsb / 2 + margin:
            out.add((name, "current"))
        if v.i2t_peak > lim.i2t_budget_a2s * (1 + margin):
            out.add((name, "i2t"))
        if v.longest_pulse > lim.max_pulse_ms * 1e-3 * rate + 0.5:
            out.add((name, "width"))
        if v.duty_peak > lim.max_duty + margin:
            out.add((name, "duty"))
    return out


def borderline(rig: Rig, verdicts: dict[str, CoilVerdict], *, margin: float = 1e-6) -> bool:
    """Whether some value sits so close to its limit that rounding may fall either way."""
    for name, v in verdicts.items():
        lim = rig.coil_limits(name)
        if abs(v.i2t_peak - lim.i2t_budget_a2s) <= margin * lim.i2t_budget_a2s:
            return True
        if abs(v.duty_peak - lim.max_duty) <= margin:
            return True
    return False

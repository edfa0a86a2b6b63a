"""An independent per-sample oracle of the interlocks, for tests: plain numpy over the samples played.

It shares nothing with :mod:`daqctl.safety.interlocks` or :mod:`daqctl.rig.config`'s derived values
but the rig's declared data (converters, coils, limits as written): the flow threshold is
the documented definition (a coil carries current above 10 mA), the lag tail and the
minimum off-time are derived here from each converter's first-order lag, the current is
rebuilt from the card's volts, the accumulator is filtered sample by sample, pulses are
found, extended by their tails and merged across short gaps, and the duty is a
sliding-window sum.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from daqctl.rig.config import Rig

#: A coil carries current when |I| is above this, A (docs/safety.md's definition: 10 mA).
FLOW_A = 0.010


def lag_tails(current: np.ndarray, idle_a: float, lag_samples: float) -> np.ndarray:
    """Per sample: how many samples the converter's output stays above the threshold once the card leaves it.

    A first-order lag of time constant τ settles on the idle current ``I₀`` (0 V in) as
    ``i(k) − I₀ = (I − I₀)·exp(−k/τ)`` from the sample the card leaves ``I`` (``k = 0``, 1, …);
    it still carries the pulse while that excess is above the threshold. Counted here by
    evaluating the decay at every sample, not by inverting it.
    """
    tails = np.zeros(len(current), dtype=np.int64)
    if lag_samples <= 0:
        return tails
    excess = np.abs(current - idle_a)
    horizon = math.ceil(lag_samples * math.log(max(float(excess.max(initial=0.0)), FLOW_A) / FLOW_A)) + 2
    decay = np.exp(-np.arange(horizon) / lag_samples)
    for level in np.unique(excess[excess > FLOW_A]):
        tails[excess == level] = int(np.count_nonzero(level * decay > FLOW_A))
    return tails


def min_off_samples(rig: Rig, name: str) -> float:
    """The coil's minimum off-time in samples: the rig's if it declares one, else the lag's worst tail.

    The worst tail is that of the largest current the coil may carry decaying to the far
    side of the idle current: ``τ·ln((I_max + |I₀|) / threshold)``.
    """
    rate = rig.daq.sample_rate_hz
    coil = rig.coil_by_name[name]
    declared = coil.limits.min_off_ms if coil.limits is not None else None
    if declared is None:
        declared = rig.limits.min_off_ms
    if declared is not None:
        return declared * 1e-3 * rate
    assert coil.channel is not None
    conv = rig.converter_by_channel[coil.channel]
    worst = min(rig.coil_limits(name).max_current_a, conv.max_current_a) + abs(conv.offset_a)
    return conv.lag_ms * 1e-3 * rate * math.log(max(worst / FLOW_A, 1.0))


@dataclass(frozen=True)
class CoilVerdict:
    """What one coil's current does, judged on every sample."""

    i2t_peak: float
    i2t_end: float
    longest_pulse: int  # samples, short gaps and the lag tail included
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
        flowing = np.abs(current) > FLOW_A
        # Where each sample's lag tail ends: the pulse flows until the last of them.
        tail_end = np.arange(1, len(current) + 1) + lag_tails(
            current, coil.sign * conv.offset_a, conv.lag_ms * 1e-3 * rate
        )
        edges = np.flatnonzero(np.diff(np.concatenate([[0], flowing.astype(np.int8), [0]])))
        starts, ends = list(edges[::2]), list(edges[1::2])
        min_off = min_off_samples(rig, coil.name)
        merged: list[list[int]] = []  # [start, commanded end, end of its tails]
        for s, e in zip(starts, ends, strict=True):
            flows = int(tail_end[s:e].max())
            if merged and (s - merged[-1][1] < min_off or s < merged[-1][2]):
                merged[-1][1] = e
                merged[-1][2] = max(merged[-1][2], flows)
            else:
                merged.append([s, e, flows])
        horizon = max([len(current)] + [m[2] for m in merged])
        on = np.zeros(horizon + 1)
        for s, _, f in merged:
            on[s] += 1
            on[f] -= 1
        on = np.cumsum(on)[:-1]
        window = max(1, round(lim.duty_window_s * rate))
        c = np.concatenate([[0.0], np.cumsum(on)])
        k = np.arange(horizon)
        sums = c[k + 1] - c[np.maximum(0, k + 1 - window)]
        out[coil.name] = CoilVerdict(
            i2t_peak=float(max(h0, h.max())),
            i2t_end=float(h[-1]),
            longest_pulse=max((f - s for s, _, f in merged), default=0),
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

"""Every coil's commanded current over time, from a compiled sequence's segments (for plots in a browser).

Why from the segments and not the samples: a segment is a run of samples with a constant or
linear current, so a sequence of a few hundred pulses is a few hundred points per coil, exact,
without generating a sample. A long sequence (more segments than a plot has pixels) is
reduced to a min/max envelope per time bucket, still exact: no pulse narrower than a bucket
disappears from it.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, Field

from daqctl.sequences.compiler import CompiledSequence

#: Up to this many segments the points are exact; beyond it, an envelope of ENVELOPE_BUCKETS.
MAX_EXACT_SEGMENTS = 4000
ENVELOPE_BUCKETS = 1500


class CoilTrace(BaseModel):
    """One coil's current: points joined by straight lines (exact), or a min/max band per bucket."""

    t_s: list[float] = Field(description="time of each point (exact) or the start of each bucket (envelope)")
    current_a: list[float] = Field(description="current at each point, or the bucket's maximum (envelope)")
    min_a: list[float] | None = Field(default=None, description="envelope only: the bucket's minimum")


class Waveform(BaseModel):
    """The commanded current of every wired coil that the sequence drives (the others carry 0 A)."""

    duration_s: float
    sample_rate_hz: float
    envelope: bool = Field(description="true: each trace is a min/max band per bucket")
    coils: dict[str, CoilTrace]
    items: list[list[float]] = Field(description="[start_s, end_s, item index] of each item's segments, merged")


def waveform(compiled: CompiledSequence) -> Waveform:
    """The per-coil current of ``compiled`` (in each coil's own frame, as the sequence commands it)."""
    segments = list(compiled.segments())
    rate = compiled.sample_rate_hz
    wired = [c.name for c in compiled.rig.coils if c.channel is not None]
    driven = [c for c in wired if any(c in s.coil_currents for s in segments)] or wired
    starts = np.array([s.start for s in segments], dtype=np.int64)
    ends = starts + np.array([s.n for s in segments], dtype=np.int64)
    first = {c: np.array([s.coil_currents.get(c, (0.0, 0.0))[0] for s in segments]) for c in driven}
    last = {c: np.array([s.coil_currents.get(c, (0.0, 0.0))[1] for s in segments]) for c in driven}
    total = int(ends[-1]) if len(ends) else 0
    items: list[list[float]] = []
    for s in segments:
        if s.item_index < 0:
            continue
        if items and items[-1][2] == s.item_index:
            items[-1][1] = (s.start + s.n) / rate
        else:
            items.append([s.start / rate, (s.start + s.n) / rate, float(s.item_index)])
    if len(segments) <= MAX_EXACT_SEGMENTS:
        coils = {c: _exact(starts, ends, first[c], last[c], rate) for c in driven}
        return Waveform(duration_s=total / rate, sample_rate_hz=rate, envelope=False, coils=coils, items=items)
    coils = {c: _envelope(starts, total, first[c], last[c], rate) for c in driven}
    return Waveform(duration_s=total / rate, sample_rate_hz=rate, envelope=True, coils=coils, items=items)


def _exact(starts: np.ndarray, ends: np.ndarray, a0: np.ndarray, a1: np.ndarray, rate: float) -> CoilTrace:
    """Two points per segment (its first and last level), merging runs of 0 A."""
    t: list[float] = []
    a: list[float] = []
    for k in range(len(starts)):
        if a0[k] == 0.0 and a1[k] == 0.0 and a and a[-1] == 0.0:
            t[-1] = float(ends[k]) / rate  # extend the run of 0 A
            continue
        t += [float(starts[k]) / rate, float(ends[k]) / rate]
        a += [float(a0[k]), float(a1[k])]
    return CoilTrace(t_s=t, current_a=a)


def _envelope(starts: np.ndarray, total: int, a0: np.ndarray, a1: np.ndarray, rate: float) -> CoilTrace:
    """Min and max of the current within each of ENVELOPE_BUCKETS equal spans of time."""
    lo_seg = np.minimum(a0, a1)
    hi_seg = np.maximum(a0, a1)
    edges = np.linspace(0, total, ENVELOPE_BUCKETS + 1)
    # The segments a bucket overlaps: from the one holding its start to the one holding its end.
    first = np.searchsorted(starts, edges[:-1], side="right") - 1
    last = np.searchsorted(starts, edges[1:], side="left") - 1
    first = np.clip(first, 0, len(starts) - 1)
    last = np.clip(np.maximum(last, first), 0, len(starts) - 1)
    lo = np.minimum(np.minimum.reduceat(lo_seg, first), lo_seg[last])
    hi = np.maximum(np.maximum.reduceat(hi_seg, first), hi_seg[last])
    # reduceat spans [first[i], first[i+1]); clip to the bucket's own last segment where it overran.
    overran = np.append(first[1:], len(starts)) - 1 > last
    if overran.any():
        for i in np.flatnonzero(overran):
            lo[i] = lo_seg[first[i] : last[i] + 1].min()
            hi[i] = hi_seg[first[i] : last[i] + 1].max()
    return CoilTrace(t_s=(edges[:-1] / rate).tolist(), current_a=hi.tolist(), min_a=lo.tolist())

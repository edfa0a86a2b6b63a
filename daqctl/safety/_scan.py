# mypy: disable-error-code="misc,untyped-decorator"
# (numba's @njit is untyped: "untyped-decorator" and "misc" are the only codes relaxed here.)
"""The interlocks' scan of one coil over a compiled plan: one numba-compiled loop over its records.

Compiled, and over records, so that checking costs what the sequence has segments, not
what it lasts: a constant level is judged in closed form, only a ramp sample by sample
(:func:`_ramp`) on the very codes the card will play; pulses go through a tracker
(:func:`_flowing`, :func:`_close`). What each limit judges, with its equations:
``docs/internals/safety.md``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

#: Indices into the integer state of one scan.
RUN_OPEN = 0  # 1 while a pulse is open
RUN_START = 1  # its first sample
RUN_END = 2  # one past its last sample commanded above the threshold
RUN_ITEM = 3  # item it started in (CARRIED: an earlier sequence's)
HEAD = 4  # ring buffer of closed pulses within the duty window: first entry
COUNT = 5  # entries
ON_TOTAL = 6  # their summed length, samples
RUN_GAPS = 7  # gaps shorter than the minimum off-time inside the open pulse
RUN_FLOWS = 8  # one past the last sample the lagged current is above the threshold (≥ RUN_END)
LAST_END = 9  # commanded end (RUN_END) of the last pulse closed
_STATE = 10

#: Indices of the limits a scan reports the first breach of.
TRIP_CURRENT = 0
TRIP_I2T = 1
TRIP_WIDTH = 2
TRIP_DUTY = 3
#: Slot of the values array holding the gaps the width breach's pulse spans.
WIDTH_GAPS = 4
#: Slots ``TRIP_AT + kind`` of the values array: the sample of the sequence each first breach is
#: at (current: the first sample over; I²t: the first sample the accumulator is over its budget;
#: width: the start of the pulse too long; duty: the end of the pulse that filled the window).
TRIP_AT = 5
NO_TRIP = -2
#: Item of a pulse carried over from an earlier sequence (accepted then; judged again only if extended).
CARRIED = -1


class CoilDrive(NamedTuple):
    """How the card's codes become one coil's current, and when that current counts as flowing."""

    gain: float  # the converter's gain, A/V
    offset: float  # its current with 0 V in, A
    sign: float  # the coil's direction on its channel (±1)
    lsb: float  # one DAC code, V
    min_code: float
    max_code: float
    flow_a: float  # |I| above which the coil carries current
    lag_n: float  # the converter's lag time constant, samples (0: the current follows the card)
    idle_a: float  # the coil's current with 0 V in (the offset, signed as the coil), A


class CoilBounds(NamedTuple):
    """One coil's limits in amps and samples, and the accumulator's time step."""

    dt: float  # one sample, s
    tau_s: float  # the I²t accumulator's cooling time constant
    max_a: float  # |I| limit (half a DAC code of rounding included), A
    budget: float  # I²t budget, A²·s
    max_width: float  # longest pulse, samples
    min_off: float  # shortest gap that ends a pulse, samples
    window: int  # duty window, samples
    max_duty: float  # largest fraction of a window carrying current


@njit(cache=True, error_model="numpy")
def _tail(cur: float, idle_a: float, flow_a: float, lag_n: float) -> int:
    """Samples the lagged current stays above ``flow_a`` once the card leaves the level ``cur``.

    First-order lag of time constant ``lag_n`` samples, settling on the idle current
    ``idle_a`` (0 V in): it carries current until ``|cur − idle_a|·e^(−t/τ)`` is under the
    threshold, the sample it falls under included (``ceil``: the safe side).
    """
    excess = abs(cur - idle_a)
    if lag_n <= 0.0 or excess <= flow_a:
        return 0
    return math.ceil(lag_n * math.log(excess / flow_a) - 1e-9)


@njit(cache=True, error_model="numpy")
def _samples_to(h0: float, h_inf: float, budget: float, x: float, n: int) -> int:
    """Of ``n`` samples at one constant current, the index of the first whose accumulator is over ``budget``.

    Over a constant level the accumulator relaxes towards ``h_inf = I²·Δt/(1 − a)``:
    ``H[m] = h_inf + aᵐ·(h0 − h_inf)`` with ``a = e^(−x)`` (the module's leaky accumulator), so
    it is over ``budget`` (``h0 ≤ budget < h_inf``) once ``m > L = ln((h_inf − h0)/(h_inf − budget))/x``
    samples have played: the first such sample is number ``⌊L⌋ + 1``, index ``⌊L⌋`` from 0.
    """
    if h0 > budget or h_inf <= budget:
        return 0
    m = math.floor(math.log((h_inf - h0) / (h_inf - budget)) / x)
    return min(max(m, 0), n - 1)


@njit(cache=True, error_model="numpy")
def _push(st: np.ndarray, buf_s: np.ndarray, buf_e: np.ndarray, start: int, end: int) -> None:
    cap = buf_s.shape[0]
    k = (st[HEAD] + st[COUNT]) % cap
    buf_s[k] = start
    buf_e[k] = end
    st[COUNT] += 1
    st[ON_TOTAL] += end - start


@njit(cache=True, error_model="numpy")
def _close(
    st: np.ndarray,
    buf_s: np.ndarray,
    buf_e: np.ndarray,
    window: int,
    max_width: float,
    max_duty: float,
    trip_item: np.ndarray,
    trip_value: np.ndarray,
    duty_peak: np.ndarray,
) -> None:
    """End the open pulse (at the end of its lag tail): its width, then the duty of the window ending with it."""
    start, end, item = st[RUN_START], st[RUN_FLOWS], st[RUN_ITEM]
    st[RUN_OPEN] = 0
    st[LAST_END] = st[RUN_END]
    _push(st, buf_s, buf_e, start, end)
    if item == CARRIED:
        return
    if end - start > max_width and trip_item[TRIP_WIDTH] == NO_TRIP:
        trip_item[TRIP_WIDTH] = item
        trip_value[TRIP_WIDTH] = end - start
        trip_value[WIDTH_GAPS] = st[RUN_GAPS]
        trip_value[TRIP_AT + TRIP_WIDTH] = start
    lo = end - window
    cap = buf_s.shape[0]
    while st[COUNT] > 0 and buf_e[st[HEAD]] <= lo:
        h = st[HEAD]
        st[ON_TOTAL] -= buf_e[h] - buf_s[h]
        st[HEAD] = (h + 1) % cap
        st[COUNT] -= 1
    on = st[ON_TOTAL]
    if st[COUNT] > 0:
        on -= max(0, lo - buf_s[st[HEAD]])
    duty = on / window
    if duty > duty_peak[0]:
        duty_peak[0] = duty
    if duty > max_duty + 1e-12 and trip_item[TRIP_DUTY] == NO_TRIP:
        trip_item[TRIP_DUTY] = item
        trip_value[TRIP_DUTY] = duty
        trip_value[TRIP_AT + TRIP_DUTY] = end


@njit(cache=True, error_model="numpy")
def _flowing(
    st: np.ndarray,
    buf_s: np.ndarray,
    buf_e: np.ndarray,
    start: int,
    end: int,
    item: int,
    tail: int,
    min_off: float,
    window: int,
    max_width: float,
    max_duty: float,
    trip_item: np.ndarray,
    trip_value: np.ndarray,
    duty_peak: np.ndarray,
) -> None:
    """Samples ``start … end - 1`` are commanded above the threshold, and the lag keeps ``tail`` more.

    Extend the open pulse across a gap shorter than the minimum off-time or within its tail,
    or begin one.
    """
    if st[RUN_OPEN] == 1:
        gap = start - st[RUN_END]
        if gap == 0 or gap < min_off or start < st[RUN_FLOWS]:
            st[RUN_END] = end
            st[RUN_FLOWS] = max(st[RUN_FLOWS], end + tail)
            if gap > 0:
                st[RUN_GAPS] += 1
            if st[RUN_ITEM] == CARRIED:
                st[RUN_ITEM] = item
            return
        _close(st, buf_s, buf_e, window, max_width, max_duty, trip_item, trip_value, duty_peak)
    st[RUN_OPEN] = 1
    st[RUN_START] = start
    st[RUN_END] = end
    st[RUN_FLOWS] = end + tail
    st[RUN_ITEM] = item
    st[RUN_GAPS] = 0


@njit(cache=True, error_model="numpy")
def _ramp(
    v0: float,
    v1: float,
    full: int,
    n: int,
    pos: int,
    item: int,
    h: float,
    peak: float,
    drive: CoilDrive,
    bounds: CoilBounds,
    st: np.ndarray,
    buf_s: np.ndarray,
    buf_e: np.ndarray,
    trip_item: np.ndarray,
    trip_value: np.ndarray,
    duty_peak: np.ndarray,
) -> tuple[float, float]:
    """The first ``n`` samples of a ``full``-sample ramp from ``v0`` to ``v1`` V, sample by sample, from ``pos``.

    Returns:
        The accumulator after them and its peak so far.
    """
    gain, offset, sign, lsb, min_code, max_code, flow_a, lag_n, idle_a = drive
    dt, tau_s, max_a, budget, max_width, min_off, window, max_duty = bounds
    a = math.exp(-(dt / tau_s))
    den = max(full - 1, 1)
    on_from = -1
    flows_to = 0  # where the lag tails of the samples so far end (each sample's own)
    for k in range(n):
        # The renderer's sample k (compiler.ramp_volts, Quantiser.array), bit for bit.
        v = v0 + (v1 - v0) * (k / den)
        code = min(max(np.rint(v / lsb), min_code), max_code)
        cur = sign * (gain * (code * lsb + 0.0) + offset)
        mag = abs(cur)
        if mag > max_a:
            if trip_item[TRIP_CURRENT] == NO_TRIP:
                trip_item[TRIP_CURRENT] = item
                trip_value[TRIP_AT + TRIP_CURRENT] = pos + k
            trip_value[TRIP_CURRENT] = max(trip_value[TRIP_CURRENT], mag)
        h = a * h + cur * cur * dt
        if h > peak:
            peak = h
        if h > budget and trip_item[TRIP_I2T] == NO_TRIP:
            trip_item[TRIP_I2T] = item
            trip_value[TRIP_I2T] = h
            trip_value[TRIP_AT + TRIP_I2T] = pos + k
        if mag > flow_a:
            if on_from < 0:
                on_from = pos + k
            # A steep ramp down is no faster than the lag: each sample's own tail counts.
            flows_to = max(flows_to, pos + k + 1 + _tail(cur, idle_a, flow_a, lag_n))
        elif on_from >= 0:
            _flowing(
                st, buf_s, buf_e, on_from, pos + k, item, flows_to - (pos + k),
                min_off, window, max_width, max_duty, trip_item, trip_value, duty_peak,
            )  # fmt: skip
            on_from = -1
    if on_from >= 0:
        _flowing(
            st, buf_s, buf_e, on_from, pos + n, item, flows_to - (pos + n),
            min_off, window, max_width, max_duty, trip_item, trip_value, duty_peak,
        )  # fmt: skip
    return h, peak


@njit(cache=True, error_model="numpy")
def _resume(
    capacity: int, hist_s: np.ndarray, hist_e: np.ndarray, hist_end: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pulse tracker (state, ring of pulse starts and ends) holding earlier sequences' pulses.

    Their last pulse is left open: this sequence may continue it (a gap is measured from ``hist_end``).
    """
    st = np.zeros(_STATE, np.int64)
    buf_s = np.empty(capacity, np.int64)
    buf_e = np.empty(capacity, np.int64)
    nh = hist_s.shape[0]
    for k in range(nh - 1):
        _push(st, buf_s, buf_e, hist_s[k], hist_e[k])
    if nh > 0:
        st[RUN_OPEN] = 1
        st[RUN_START] = hist_s[nh - 1]
        st[RUN_END] = min(hist_end, hist_e[nh - 1])
        st[RUN_FLOWS] = hist_e[nh - 1]
        st[LAST_END] = st[RUN_END]
        st[RUN_ITEM] = CARRIED
        st[RUN_GAPS] = 0
    return st, buf_s, buf_e


@njit(cache=True, error_model="numpy")
def _window_pulses(st: np.ndarray, buf_s: np.ndarray, buf_e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The pulses the ring holds (starts, ends), oldest first: what is carried to the next sequence."""
    count = st[COUNT]
    out_s = np.empty(count, np.int64)
    out_e = np.empty(count, np.int64)
    cap = buf_s.shape[0]
    for k in range(count):
        out_s[k] = buf_s[(st[HEAD] + k) % cap]
        out_e[k] = buf_e[(st[HEAD] + k) % cap]
    return out_s, out_e


@njit(cache=True, error_model="numpy")
def scan_coil(
    level_a: np.ndarray,
    ramp_v0: np.ndarray,
    ramp_v1: np.ndarray,
    rec_n: np.ndarray,
    rec_ref: np.ndarray,
    rec_item: np.ndarray,
    blk_first: np.ndarray,
    blk_count: np.ndarray,
    blk_repeat: np.ndarray,
    until: int,
    drive: CoilDrive,
    bounds: CoilBounds,
    i2t0: float,
    hist_s: np.ndarray,
    hist_e: np.ndarray,
    hist_end: int,
    capacity: int,
) -> tuple[float, float, float, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """Judge one coil over the first ``until`` samples of a plan (see :class:`daqctl.sequences.compiler.SegmentPlan`).

    Args:
        level_a: The coil's current at each constant level of the plan, A.
        ramp_v0, ramp_v1: Its channel's volts at each ramp's first and last sample.
        drive, bounds: How its channel's volts become its current; its limits.
        i2t0: The accumulator at the start, A²·s.
        hist_s, hist_e: Pulses of earlier sequences (ends: where their tails end), in samples
            before this one's start (``≤ 0``), in time order; the last may be continued.
        hist_end: The commanded end of the last of them (``≤`` its ``hist_e``): a gap is
            measured from there, as within a sequence.
        capacity: Room for the pulses that can lie within one duty window.

    Returns:
        The accumulator at the end and its peak (A²·s), the highest duty, per limit the item
        of its first breach (``NO_TRIP``) and the value (A, A²·s, samples, fraction; then the
        short gaps inside the pulse that broke the width limit; then, at ``TRIP_AT + kind``,
        the sample of the sequence each breach is at), and the
        pulses to carry forward (start, end samples; the last one is the last pulse), and the
        commanded end of the last pulse.
    """
    gain, offset, sign, lsb, min_code, max_code, flow_a, lag_n, idle_a = drive
    dt, tau_s, max_a, budget, max_width, min_off, window, max_duty = bounds
    st, buf_s, buf_e = _resume(capacity, hist_s, hist_e, hist_end)
    trip_item = np.full(4, NO_TRIP, np.int64)
    trip_value = np.zeros(TRIP_AT + 4)
    duty_peak = np.zeros(1)
    x = dt / tau_s
    one_minus_a = -math.expm1(-x)
    h = i2t0
    peak = i2t0
    pos = 0
    for b in range(blk_first.shape[0]):
        if pos >= until:
            break
        for _ in range(blk_repeat[b]):
            if pos >= until:
                break
            for j in range(blk_first[b], blk_first[b] + blk_count[b]):
                if pos >= until:
                    break
                n = min(rec_n[j], until - pos)
                ref = rec_ref[j]
                item = rec_item[j]
                if ref < 0 and ramp_v0[-1 - ref] != ramp_v1[-1 - ref]:
                    h, peak = _ramp(
                        ramp_v0[-1 - ref], ramp_v1[-1 - ref], rec_n[j], n, pos, item, h, peak,
                        drive, bounds, st, buf_s, buf_e, trip_item, trip_value, duty_peak,
                    )  # fmt: skip
                    pos += n
                    continue
                # A constant level (or this coil's channel holding still while others ramp), in closed form.
                if ref >= 0:
                    cur = level_a[ref]
                else:
                    code = min(max(np.rint(ramp_v0[-1 - ref] / lsb), min_code), max_code)
                    cur = sign * (gain * (code * lsb + 0.0) + offset)
                mag = abs(cur)
                if mag > max_a:
                    if trip_item[TRIP_CURRENT] == NO_TRIP:
                        trip_item[TRIP_CURRENT] = item
                        trip_value[TRIP_AT + TRIP_CURRENT] = pos
                    trip_value[TRIP_CURRENT] = max(trip_value[TRIP_CURRENT], mag)
                h_before = h
                h = math.exp(-n * x) * h + cur * cur * dt * (-math.expm1(-n * x)) / one_minus_a
                if h > peak:
                    peak = h
                if h > budget and trip_item[TRIP_I2T] == NO_TRIP:
                    trip_item[TRIP_I2T] = item
                    trip_value[TRIP_I2T] = h
                    h_inf = cur * cur * dt / one_minus_a
                    trip_value[TRIP_AT + TRIP_I2T] = pos + _samples_to(h_before, h_inf, budget, x, n)
                if mag > flow_a:
                    _flowing(
                        st, buf_s, buf_e, pos, pos + n, item, _tail(cur, idle_a, flow_a, lag_n),
                        min_off, window, max_width, max_duty, trip_item, trip_value, duty_peak,
                    )  # fmt: skip
                pos += n
    if st[RUN_OPEN] == 1:
        _close(st, buf_s, buf_e, window, max_width, max_duty, trip_item, trip_value, duty_peak)
    out_s, out_e = _window_pulses(st, buf_s, buf_e)
    return h, peak, duty_peak[0], trip_item, trip_value, out_s, out_e, st[LAST_END]

"""One coil's limits from the rig, and the scan of a compiled sequence's plan against them.

Turns the rig's coil, converter and limits into the kernel's records in amps and samples
(:class:`~daqctl.safety._scan.CoilDrive`, :class:`~daqctl.safety._scan.CoilBounds`), runs
:func:`~daqctl.safety._scan.scan_coil`, and names its answer.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from daqctl.rig import FLOW_THRESHOLD_A, CoilLimits, Rig
from daqctl.safety._checked import ScanStart
from daqctl.safety._scan import CoilBounds, CoilDrive, scan_coil
from daqctl.sequences import CompiledSequence


class CoilScan(NamedTuple):
    """What one scan found on one coil (see :func:`~daqctl.safety._scan.scan_coil`)."""

    i2t_end: float
    i2t_peak: float
    duty_peak: float
    #: Per limit (``TRIP_*``), the item of its first breach, or ``NO_TRIP``.
    trip_item: np.ndarray
    #: Per limit its value; then the width breach's gaps; then, at ``TRIP_AT + kind``, its sample.
    trip_value: np.ndarray
    pulse_starts: np.ndarray
    pulse_ends: np.ndarray
    #: Commanded end of the last pulse, samples.
    last_end: int

    def pulses_s(self, rate_hz: float) -> list[tuple[float, float]]:
        """The pulses to carry forward, s from the sequence's start."""
        return [
            (a / rate_hz, b / rate_hz)
            for a, b in zip(self.pulse_starts.tolist(), self.pulse_ends.tolist(), strict=True)
        ]


def scan(rig: Rig, compiled: CompiledSequence, name: str, start: ScanStart, until: int) -> CoilScan:
    """Coil ``name`` through the kernel over the first ``until`` samples of ``compiled``, from ``start``."""
    coil = rig.coil_by_name[name]
    assert coil.channel is not None
    conv = rig.converter_by_channel[coil.channel]
    row = rig.channel_index[coil.channel]
    plan = compiled.plan
    bounds = coil_bounds(rig, name, compiled)
    level_a = coil.sign * (conv.gain_a_per_v * plan.levels[:, row] + conv.offset_a)
    return CoilScan(
        *scan_coil(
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
            coil_drive(rig, name, compiled),
            bounds,
            start.i2t,
            start.hist_s,
            start.hist_e,
            start.hist_end,
            _capacity(compiled, bounds.window, start),
        )
    )


def coil_drive(rig: Rig, name: str, compiled: CompiledSequence) -> CoilDrive:
    """How the card's codes become coil ``name``'s current (its converter, its direction, the DAC)."""
    coil = rig.coil_by_name[name]
    assert coil.channel is not None
    conv = rig.converter_by_channel[coil.channel]
    q = compiled.quantiser
    return CoilDrive(
        gain=float(conv.gain_a_per_v),
        offset=float(conv.offset_a),
        sign=float(coil.sign),
        lsb=float(q.lsb),
        min_code=float(q.min_code),
        max_code=float(q.max_code),
        flow_a=float(FLOW_THRESHOLD_A),
        lag_n=float(conv.lag_ms * 1e-3 * compiled.sample_rate_hz),
        idle_a=float(coil.sign * conv.offset_a),
    )


def coil_bounds(rig: Rig, name: str, compiled: CompiledSequence) -> CoilBounds:
    """Coil ``name``'s limits from the rig, in amps and samples of ``compiled``."""
    coil = rig.coil_by_name[name]
    assert coil.channel is not None
    conv = rig.converter_by_channel[coil.channel]
    lim: CoilLimits = rig.coil_limits(name)
    rate = compiled.sample_rate_hz
    return CoilBounds(
        dt=1.0 / rate,
        tau_s=float(lim.cooling_tau_s),
        # The DAC rounds to the nearest code: a commanded value exactly at the limit may come
        # out half a code above it.
        max_a=float(lim.max_current_a + abs(conv.gain_a_per_v) * compiled.quantiser.lsb * 0.5 + 1e-9),
        budget=float(lim.i2t_budget_a2s),
        max_width=float(lim.max_pulse_ms * 1e-3 * rate + 0.5),
        min_off=float(rig.min_off_ms(name) * 1e-3 * rate),
        window=max(1, round(lim.duty_window_s * rate)),
        max_duty=float(lim.max_duty),
    )


def _capacity(compiled: CompiledSequence, window: int, start: ScanStart) -> int:
    """Room for every pulse one duty window can hold (each takes a sample and a gap), or for
    every pulse the plan can make at all, whichever is fewer."""
    plan = compiled.plan
    per_rec = np.where(plan.rec_ref >= 0, 1, plan.rec_n // 2 + 1)
    cum = np.concatenate([[0], np.cumsum(per_rec)])
    pulses_max = int(np.sum((cum[plan.blk_first + plan.blk_count] - cum[plan.blk_first]) * plan.blk_repeat))
    return min(window // 2 + 3, pulses_max + 3) + len(start.hist_s) + 2

"""The waveform for the web page's plot equals the samples the card would play (exact and envelope)."""

from __future__ import annotations

import numpy as np
import pytest

from daqctl.rig.config import Rig
from daqctl.sequences import waveform as wf
from daqctl.sequences.compiler import compile_sequence
from daqctl.sequences.document import parse_sequence

#: Steps (driving + holding, the returns), a negative raw pulse, a ramp and a wait.
DOC = {
    "pulse_ms": 20,
    "items": [
        {"type": "step", "axis": "x", "direction": "+", "driving_a": 3, "holding_a": 1, "return_a": 7, "repeat": 2},
        {"type": "pulse", "coils": ["A2.y"], "current_a": -2.5, "width_ms": 10},
        {"type": "ramp", "coils": ["A1.x", "A3.x"], "from_a": 0, "to_a": 2, "ms": 40},
        {"type": "wait", "ms": 30},
    ],
}


def _samples(rig: Rig) -> tuple[dict[str, np.ndarray], float, float]:
    compiled = compile_sequence(rig, parse_sequence(DOC))
    lsb_a = rig.daq.lsb_v * max(c.gain_a_per_v for c in rig.converters)
    return compiled.coil_currents(compiled.volts()), compiled.sample_rate_hz, lsb_a


def test_exact_points_reproduce_every_sample(rig_2x2: Rig) -> None:
    compiled = compile_sequence(rig_2x2, parse_sequence(DOC))
    out = wf.waveform(compiled)
    currents, rate, lsb_a = _samples(rig_2x2)
    assert not out.envelope
    assert out.duration_s == pytest.approx(compiled.samples_per_channel / rate)
    assert set(out.coils) == {c for c, a in currents.items() if np.any(a != 0)}
    for coil, trace in out.coils.items():
        t = np.asarray(trace.t_s)
        a = np.asarray(trace.current_a)
        assert np.all(np.diff(t) >= 0)
        k = np.arange(compiled.samples_per_channel)
        # The value at each sample: the segment holding it, linear from its first to its last sample.
        seg = np.searchsorted(t[::2], k / rate, side="right") - 1
        t0, t1 = t[2 * seg], t[2 * seg + 1]
        a0, a1 = a[2 * seg], a[2 * seg + 1]
        n = np.maximum(np.round((t1 - t0) * rate) - 1, 1)
        frac = np.clip((k - np.round(t0 * rate)) / n, 0, 1)
        np.testing.assert_allclose(a0 + (a1 - a0) * frac, currents[coil], atol=2 * lsb_a, err_msg=coil)
    assert [int(i[2]) for i in out.items] == [0, 1, 2, 3]


def test_envelope_holds_every_pulse(rig_2x2: Rig, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(wf, "MAX_EXACT_SEGMENTS", 3)
    monkeypatch.setattr(wf, "ENVELOPE_BUCKETS", 37)  # buckets wider than some pulses, not aligned to them
    compiled = compile_sequence(rig_2x2, parse_sequence(DOC))
    out = wf.waveform(compiled)
    currents, _, lsb_a = _samples(rig_2x2)
    assert out.envelope
    total = compiled.samples_per_channel
    edges = np.linspace(0, total, 38)
    for coil, trace in out.coils.items():
        assert trace.min_a is not None and len(trace.current_a) == 37
        for i in range(37):
            lo_k, hi_k = int(np.floor(edges[i])), int(np.ceil(edges[i + 1]))
            block = currents[coil][lo_k:hi_k]
            assert trace.current_a[i] >= block.max() - 2 * lsb_a, (coil, i)
            assert trace.min_a[i] <= block.min() + 2 * lsb_a, (coil, i)
        # and no wider than the samples: its extremes are the coil's own
        assert max(trace.current_a) == pytest.approx(currents[coil].max(), abs=2 * lsb_a)
        assert min(trace.min_a) == pytest.approx(currents[coil].min(), abs=2 * lsb_a)

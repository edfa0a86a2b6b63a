"""One coil's scan: its limits in samples from the rig, and the pulses it carries forward, lag tails included."""

from __future__ import annotations

import math

from daqctl.rig.config import FLOW_THRESHOLD_A, load_rig_text
from daqctl.safety._coil_scan import coil_bounds, scan
from daqctl.safety.interlocks import Interlocks
from daqctl.sequences.compiler import compile_sequence
from daqctl.sequences.document import parse_sequence
from tests.unit.safety.test_interlocks import PLAIN_RIG

LAGGED = PLAIN_RIG.replace('[[converters]]\nchannel = "ao0"', '[[converters]]\nchannel = "ao0"\nlag_ms = 0.5', 1)


def test_limits_come_in_samples_and_with_half_a_code_of_rounding() -> None:
    rig = load_rig_text(PLAIN_RIG + "\n[limits]\nmax_current_a = 6\nmax_pulse_ms = 60\nduty_window_s = 0.5\n")
    compiled = compile_sequence(rig, parse_sequence({"items": [{"type": "wait", "ms": 1}]}))
    bounds = coil_bounds(rig, "A1.x", compiled)
    rate = compiled.sample_rate_hz
    assert bounds.window == round(0.5 * rate)
    assert bounds.max_width == 60e-3 * rate + 0.5
    half_code_a = abs(rig.converter_by_channel["ao0"].gain_a_per_v) * compiled.quantiser.lsb / 2
    assert 6.0 + half_code_a < bounds.max_a <= 6.0 + half_code_a + 1e-8


def test_a_pulse_flows_until_the_lag_brings_it_under_the_threshold_and_a_recount_stops_at_the_abort() -> None:
    rig = load_rig_text(LAGGED)
    compiled = compile_sequence(
        rig, parse_sequence({"items": [{"type": "pulse", "coils": ["A1.x"], "current_a": 5.0}]})
    )
    rate = compiled.sample_rate_hz
    start = Interlocks(rig).check(compiled, 0.0)._start["A1.x"]
    # Through a 0.5 ms lag 5 A falls under 10 mA after 0.5 ms · ln(5 A / 10 mA) = 3.11 ms.
    played_a = float(compiled.coil_currents(compiled.volts())["A1.x"].max())
    tail = math.ceil(0.5e-3 * rate * math.log(played_a / FLOW_THRESHOLD_A) - 1e-9)
    whole = scan(rig, compiled, "A1.x", start, compiled.samples_per_channel)
    assert whole.pulses_s(rate) == [(0.0, (2000 + tail) / rate)]
    assert whole.last_end == 2000
    cut = scan(rig, compiled, "A1.x", start, 500)  # aborted 5 ms in
    assert cut.pulses_s(rate) == [(0.0, (500 + tail) / rate)]
    assert cut.i2t_end < whole.i2t_peak

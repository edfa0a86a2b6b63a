"""Interlocks: each limit trips naming item, coil, value and limit; state carries across sequences."""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import numpy as np
import pytest

from daqctl.control.controller import RigController
from daqctl.control.player import play
from daqctl.errors import EStopLatched, InterlockTripped, SequenceError
from daqctl.rig.config import Rig, load_rig_text
from daqctl.safety.interlocks import Interlocks
from daqctl.sequences.compiler import compile_sequence
from daqctl.sequences.document import parse_sequence, parse_sequence_json
from tests.interlock_oracle import judge

#: One coil per channel, unity-gain converters: limits are the only thing that can refuse.
PLAIN_RIG = """
name = "plain-2"
[daq]
channels = ["ao0", "ao1"]
[[converters]]
channel = "ao0"
[[converters]]
channel = "ao1"
[array]
pitch_mm = 9.9
[[array.actuators]]
id = "A1"
position_mm = [0.0, 0.0]
[[array.actuators]]
id = "A2"
position_mm = [9.9, 0.0]
[[coils]]
name = "A1.x"
channel = "ao0"
[[coils]]
name = "A2.x"
channel = "ao1"
sign = -1
"""

STEP_X = {"type": "step", "axis": "x", "direction": "+", "driving_a": 6.0, "holding_a": 1.0, "return_a": 7.0}


def seq(*items: dict[str, Any], **top: Any) -> Any:
    return parse_sequence({"items": list(items), **top})


def limited_rig(**limits: float) -> Rig:
    extra = "\n".join(f"{k} = {v}" for k, v in limits.items())
    return load_rig_text(PLAIN_RIG + f"\n[limits]\n{extra}\n")


def tripped(rig: Rig, sequence: Any, il: Interlocks | None = None) -> InterlockTripped:
    il = il or Interlocks(rig)
    with pytest.raises(InterlockTripped) as e:
        il.check(compile_sequence(rig, sequence), 0.0)
    return e.value


def test_current_limit_names_item_coil_value_limit() -> None:
    rig = limited_rig(max_current_a=4.0)
    err = tripped(rig, seq({"type": "wait", "ms": 1}, {"type": "pulse", "coils": ["A1.x", "A2.x"], "current_a": -4.5}))
    assert [(p.loc, p.value, p.limit) for p in err.problems] == [("items[1]", 4.5, 4.0), ("items[1]", 4.5, 4.0)]
    assert "coil A1.x current 4.5 A exceeds its limit 4 A" in err.problems[0].message


def test_ramp_current_limit_is_checked_at_its_peak() -> None:
    rig = limited_rig(max_current_a=4.0)
    err = tripped(rig, seq({"type": "ramp", "coils": ["A2.x"], "from_a": 0, "to_a": 4.2, "ms": 10}))
    assert [(p.loc, p.value, p.limit) for p in err.problems] == [("items[0]", 4.2, 4.0)]


def test_value_exactly_at_the_limit_passes_despite_rounding() -> None:
    rig = limited_rig(max_current_a=7.0)
    compiled = compile_sequence(rig, seq({"type": "pulse", "coils": ["A1.x", "A2.x"], "current_a": 7.0}))
    played = compiled.coil_currents(compiled.volts())["A1.x"].max()
    assert played > 7.0  # the DAC's nearest code is above the commanded 7 A ...
    checked = Interlocks(rig).check(compiled, 0.0)  # ... and that half code is not a trip
    tau = rig.coil_limits("A1.x").cooling_tau_s  # leaky during the pulse: I² τ (1 − e^(−T/τ))
    assert checked.i2t_peak["A1.x"] == pytest.approx(played**2 * tau * -math.expm1(-0.02 / tau), rel=1e-4)


def test_pulse_width_limit_counts_back_to_back_pulses_as_one() -> None:
    rig = limited_rig(max_pulse_ms=30.0)
    err = tripped(
        rig,
        seq(
            {"type": "pulse", "coils": ["A1.x", "A2.x"], "current_a": 2, "width_ms": 20},
            {"type": "pulse", "coils": ["A1.x", "A2.x"], "current_a": -2, "width_ms": 20},
        ),
    )
    p = err.problems[0]
    assert p.loc == "items[0]" and p.value == pytest.approx(40.0) and p.limit == 30.0
    assert "carries current for 40 ms without a break" in p.message
    # Converters without lag (lag_ms = 0): the current follows the card at once, so a 1 ms gap
    # makes them two pulses of 20 ms.
    gap_1ms = seq(
        {"type": "pulse", "coils": ["A1.x", "A2.x"], "current_a": 2, "width_ms": 20},
        {"type": "wait", "ms": 1},
        {"type": "pulse", "coils": ["A1.x", "A2.x"], "current_a": -2, "width_ms": 20},
    )
    Interlocks(rig).check(compile_sequence(rig, gap_1ms), 0.0)


def lagged_rig(**limits: float) -> Rig:
    """The shipped rigs' converters: a 0.5 ms first-order lag (min off-time 0.5 ms · ln(10 A / 10 mA) = 3.45 ms)."""
    extra = "\n".join(f"{k} = {v}" for k, v in limits.items())
    text = PLAIN_RIG.replace('channel = "ao0"\n[[converters]]', 'channel = "ao0"\nlag_ms = 0.5\n[[converters]]')
    text = text.replace('channel = "ao1"\n[array]', 'channel = "ao1"\nlag_ms = 0.5\n[array]')
    return load_rig_text(text + f"\n[limits]\n{extra}\n")


def test_a_gap_shorter_than_the_converters_lag_allows_does_not_end_a_pulse() -> None:
    # Through a 0.5 ms lag, 2 A decays to 2·e^(−1/0.5) = 0.27 A in a 1 ms gap: the coil never stops
    # carrying current, so the two 20 ms pulses are one of 41 ms, and then 2 A takes
    # 0.5 ms · ln(2 A / 10 mA) = 2.649 ms (265 samples) to fall under 10 mA: 43.65 ms (the old
    # assertion that a 1 ms gap makes two pulses held only for converters without lag).
    rig = lagged_rig(max_pulse_ms=30.0)
    assert rig.min_off_ms("A1.x") == pytest.approx(0.5 * math.log(1000))
    pulse = {"type": "pulse", "coils": ["A1.x", "A2.x"], "current_a": 2, "width_ms": 20}
    err = tripped(rig, seq(pulse, {"type": "wait", "ms": 1}, dict(pulse, current_a=-2)))
    assert {(p.loc, p.value, p.limit) for p in err.problems} == {("items[0]", 43.65, 30.0)}
    assert "3.45 ms minimum off-time" in err.problems[0].message
    # 4 ms is longer than the minimum off-time: two pulses.
    Interlocks(rig).check(compile_sequence(rig, seq(pulse, {"type": "wait", "ms": 4}, dict(pulse, current_a=-2))), 0.0)
    # A rig may set its own minimum off-time, per coil.
    strict = load_rig_text(
        PLAIN_RIG.replace('name = "A1.x"\nchannel = "ao0"', 'name = "A1.x"\nchannel = "ao0"\nlimits = {min_off_ms = 5}')
        + "\n[limits]\nmax_pulse_ms = 30.0\n"
    )
    err = tripped(strict, seq(pulse, {"type": "wait", "ms": 4}, dict(pulse, current_a=-2)))
    assert [p.message.split(" carries")[0] for p in err.problems] == ["coil A1.x"]


def test_five_100ms_pulses_with_10us_gaps_are_one_pulse_of_500ms(rig_2x2: Rig) -> None:
    # Gaps shorter than the minimum off-time do not end a pulse: duty 0.5 and I²t well inside,
    # but the coil carries 5 A for 500 ms.
    pulse = {"type": "pulse", "coils": ["A1.x"], "current_a": 5, "width_ms": 100}
    gap = {"type": "wait", "ms": 0.01}
    err = tripped(rig_2x2, seq(pulse, gap, pulse, gap, pulse, gap, pulse, gap, pulse))
    (p,) = err.problems
    # 500.04 ms commanded, then 5 A takes 0.5 ms · ln(5 A / 10 mA) = 3.107 ms (311 samples) to fall under 10 mA
    assert p.loc == "items[0]" and p.limit == 100.0 and p.value == pytest.approx(503.15)
    assert p.message.startswith("coil A1.x carries current for 503.1 ms without a break, longer than its 100 ms limit")
    # gaps longer than the minimum off-time (3.45 ms on this rig): five pulses, each flowing its
    # commanded time + its 3.11 ms tail: 100 ms pulses are 103.11 ms, over the limit; 95 ms ones pass
    wide = {"type": "wait", "ms": 4}
    with pytest.raises(InterlockTripped, match=r"coil A1\.x carries current for 103\.1 ms without a break"):
        Interlocks(rig_2x2).check(compile_sequence(rig_2x2, seq(pulse, wide, pulse)), 0.0)
    short = dict(pulse, width_ms=95)
    ok = Interlocks(rig_2x2).check(
        compile_sequence(rig_2x2, seq(short, wide, short, wide, short, wide, short, wide, short)), 0.0
    )
    assert ok.duty_peak["A1.x"] == pytest.approx(5 * 98.11e-3)


def test_the_width_and_duty_count_a_pulse_until_the_lagged_current_is_under_10_ma(rig_2x2: Rig) -> None:
    # 98 ms of 5 A on a 100 ms limit: through the converter's 0.5 ms lag the current needs
    # 0.5 ms · ln(5 A / 10 mA) = 3.107 ms (311 samples) more to fall under 10 mA: 101.11 ms.
    long = {"type": "pulse", "coils": ["A1.x"], "current_a": 5, "width_ms": 98}
    (p,) = tripped(rig_2x2, seq(long)).problems
    assert p.loc == "items[0]" and p.value == pytest.approx(101.11) and p.limit == 100.0
    assert "counted until the converter's lag brings its current under 10 mA" in p.message
    # Duty: 10 pulses of 50 ms of 5 A with 50 ms gaps are 0.5 of a second commanded, 0.5311 flowing.
    on_off = [{"type": "pulse", "coils": ["A1.x"], "current_a": 5, "width_ms": 50}, {"type": "wait", "ms": 50}]
    ok = Interlocks(rig_2x2).check(compile_sequence(rig_2x2, seq(*on_off * 10)), 0.0)
    assert ok.duty_peak["A1.x"] == pytest.approx(10 * 53.11e-3 / 1.0)
    tight = rig_2x2.model_copy(update={"limits": rig_2x2.limits.model_copy(update={"max_duty": 0.52})})
    (p,) = tripped(tight, seq(*on_off * 10)).problems
    assert "coil A1.x duty 53.1%" in p.message
    # A converter without lag: the current follows the card, no tail.
    prompt = limited_rig(max_pulse_ms=100.0)
    assert prompt.converter_by_channel["ao0"].lag_ms == 0
    Interlocks(prompt).check(compile_sequence(prompt, seq(dict(long, width_ms=100))), 0.0)


def test_the_oracle_derives_the_lag_tail_itself(rig_2x2: Rig) -> None:
    # One 20 ms pulse of 2 A: 2000 samples commanded, then 0.5 ms · ln(2 A / 10 mA) = 265 samples.
    compiled = compile_sequence(rig_2x2, seq({"type": "pulse", "coils": ["A1.x"], "current_a": 2, "width_ms": 20}))
    verdict = judge(rig_2x2, compiled.volts())
    assert verdict["A1.x"].longest_pulse == 2000 + 265
    assert verdict["A1.x"].duty_peak == pytest.approx(2265 / 100_000)
    assert Interlocks(rig_2x2).check(compiled, 0.0).duty_peak["A1.x"] == pytest.approx(2265 / 100_000)


def test_a_pulse_continues_across_sequences_through_a_short_gap(rig_2x2: Rig) -> None:
    from daqctl.backends import build_simulator

    c = build_simulator(rig_2x2, physics=False)
    with c:
        sixty = seq({"type": "pulse", "coils": ["A1.x"], "current_a": 5, "width_ms": 60})
        c.run(sixty)
        c.driver.advance_idle(0.001)  # 1 ms later: the coil still carries current (min off-time 3.45 ms)
        # 60 ms + the 0.01 ms tail sample + 1 ms + 60 ms, then the 3.11 ms tail of 5 A
        with pytest.raises(InterlockTripped, match=r"coil A1\.x carries current for 124\.1 ms without a break"):
            c.run(sixty)
        c.driver.advance_idle(0.004)  # 5 ms after the first pulse was commanded off: two pulses
        c.run(sixty)


def test_i2t_trips_within_one_sequence_at_the_right_item() -> None:
    # 8 A for 90 ms: I²t = 64 * 0.09 = 5.76 A²s (minus a little cooling) > budget 5
    rig = limited_rig(i2t_budget_a2s=5.0, max_pulse_ms=1000, max_duty=1.0)
    err = tripped(
        rig,
        seq(
            {"type": "pulse", "coils": ["A1.x", "A2.x"], "current_a": 8, "width_ms": 40},
            {"type": "pulse", "coils": ["A1.x", "A2.x"], "current_a": 8, "width_ms": 50},
        ),
    )
    p = next(p for p in err.problems if "I²t" in p.message)
    assert p.loc == "items[1]" and p.limit == 5.0 and 5.0 < p.value <= 5.76


def test_i2t_matches_the_closed_form_leaky_accumulator() -> None:
    rig = limited_rig(i2t_budget_a2s=1000.0, cooling_tau_s=0.05, max_pulse_ms=1000, max_duty=1.0)
    il = Interlocks(rig)
    checked = il.check(
        compile_sequence(rig, seq({"type": "pulse", "coils": ["A1.x", "A2.x"], "current_a": 5, "width_ms": 100})), 0.0
    )
    # dH/dt = I² − H/τ from 0 for T: H(T) = I² τ (1 − e^{−T/τ})
    expected = 25 * 0.05 * (1 - math.exp(-0.1 / 0.05))
    assert checked.i2t_peak["A1.x"] == pytest.approx(expected, rel=2e-4)


def test_i2t_tracked_across_sequences_and_cools_with_the_clock() -> None:
    rig = limited_rig(i2t_budget_a2s=4.0, cooling_tau_s=2.0, max_pulse_ms=1000, max_duty=1.0)
    from daqctl.backends import build_simulator

    c = build_simulator(rig, physics=False, record=True)
    with c:
        burst = seq({"type": "pulse", "coils": ["A1.x", "A2.x"], "current_a": 8, "width_ms": 40})  # 2.56 A²s
        c.run(burst)
        with pytest.raises(InterlockTripped, match="I²t"):
            c.run(burst)  # 2.56 + 2.56 > 4: the heat of the first is remembered
        assert c.driver.recorded()[1].shape[1] == 4001  # the refused one wrote nothing
        c.driver.advance_idle(5.0)  # 2.5 τ later: 2.56 e^-2.5 = 0.21 A²s left
        c.run(burst)
        assert c.status()["i2t_headroom"]["A1.x"] < 1 - 2.56 / 4 + 0.01


def test_duty_cycle_over_the_window_across_sequences() -> None:
    rig = limited_rig(max_duty=0.3, duty_window_s=0.2, max_pulse_ms=1000, i2t_budget_a2s=1e6)
    from daqctl.backends import build_simulator

    c = build_simulator(rig, physics=False)
    with c:
        p40 = seq({"type": "pulse", "coils": ["A1.x", "A2.x"], "current_a": 2, "width_ms": 40})
        c.run(p40)  # 40 ms on in the last 200 ms: 20 %
        with pytest.raises(InterlockTripped) as e:
            c.run(p40)  # back to back: 80 ms in 200 ms = 40 % > 30 %
        p = e.value.problems[0]
        assert "duty 40.0%" in p.message and p.limit == 0.3 and p.value == pytest.approx(0.4)
        c.driver.advance_idle(0.2)
        c.run(p40)


def test_estop_latches_until_reset(sim: RigController) -> None:
    sim.estop("test")
    with pytest.raises(EStopLatched, match="emergency stop latched"):
        sim.run(seq(dict(STEP_X)))
    # validation still answers during a stop (nothing is played) and still finds every problem
    pre = sim.validate(seq(dict(STEP_X)))
    assert pre.pulse_count > 0 and pre.estop_latched is True
    with pytest.raises(InterlockTripped, match=r"A1\.x") as e:
        sim.validate(seq({"type": "pulse", "coils": ["A1.x"], "current_a": 9, "width_ms": 500}))
    assert e.value.problems and e.value.problems[0].limit is not None
    # a validation-only check is refused by the player itself, e-stop or not
    checked = sim.interlocks.check(sim.compile(seq(dict(STEP_X))), sim.driver.clock_s(), validation_only=True)
    assert not checked.playable
    with pytest.raises(ValueError, match="validation-only"):
        play(sim.driver, checked)
    assert sim.driver.recorded()[1].shape[1] == 0
    sim.reset_estop()
    with pytest.raises(ValueError, match="validation-only"):
        play(sim.driver, checked)
    assert sim.driver.recorded()[1].shape[1] == 0
    assert sim.validate(seq(dict(STEP_X))).estop_latched is False
    done = sim.run(seq(dict(STEP_X)))
    assert done.outcome == "completed" and done.estop_latched is None


def test_summary_headroom_is_the_fraction_left(sim: RigController) -> None:
    s = sim.validate(seq(dict(STEP_X)))
    # x coil: 6 A driving and 7 A return, 20 ms each ≈ 1.7 A²s of a 100 A²s budget
    assert s.i2t_headroom["A1.x"] == pytest.approx(1 - 1.7 / 100, abs=0.002)
    assert s.i2t_headroom["A1.y"] == pytest.approx(1 - 0.02 / 100, abs=0.0002)


def test_the_closed_form_check_agrees_with_a_per_sample_oracle() -> None:
    # Steps, a ramp through zero, waits and raw pulses on a rig with offsets, lag and tight limits.
    text = PLAIN_RIG.replace(
        'channel = "ao0"\n[[converters]]', 'channel = "ao0"\noffset_a = 0.008\nlag_ms = 0.3\n[[converters]]'
    )
    text = text.replace('channel = "ao1"\n[array]', 'channel = "ao1"\ngain_a_per_v = 0.7\noffset_a = -0.01\n[array]')
    rig = load_rig_text(
        text + "\n[limits]\nmax_pulse_ms = 1000\ni2t_budget_a2s = 1000\nmax_duty = 1.0\ncooling_tau_s = 0.05\n"
    )
    doc = seq(
        {"type": "ramp", "coils": ["A1.x", "A2.x"], "from_a": -3, "to_a": 5, "ms": 30},
        {"type": "wait", "ms": 300},
        {"type": "pulse", "coils": ["A1.x"], "current_a": 0.012, "width_ms": 7},
        {"type": "wait", "ms": 1},
        {"type": "pulse", "coils": ["A2.x"], "current_a": 6.5, "width_ms": 35},
        {"type": "wait", "ms": 0.5},
        {"type": "ramp", "coils": ["A1.x"], "from_a": 4, "to_a": 0, "ms": 12},
    )
    compiled = compile_sequence(rig, doc)
    checked = Interlocks(rig).check(compiled, 0.0)
    for coil, v in judge(rig, compiled.volts()).items():
        assert checked.i2t_peak[coil] == pytest.approx(v.i2t_peak, rel=1e-9)
        assert checked.i2t_end[coil] == pytest.approx(v.i2t_end, rel=1e-9)
        assert checked.duty_peak[coil] == pytest.approx(v.duty_peak, abs=1e-12)
        assert compiled.summary.peak_current_a[coil] == pytest.approx(v.peak_a, abs=1e-12)


def test_repeated_blocks_are_judged_as_if_expanded(rig_2x2: Rig) -> None:
    # The same steps as one repeated block and as separate items: the same verdict, to rounding.
    one = compile_sequence(rig_2x2, seq(dict(STEP_X, repeat=40)))
    many = compile_sequence(rig_2x2, seq(*[dict(STEP_X)] * 40))
    assert len(one.plan.rec_n) < 20 < len(many.plan.rec_n)
    a, b = Interlocks(rig_2x2).check(one, 0.0), Interlocks(rig_2x2).check(many, 0.0)
    for coil in a.i2t_end:
        assert a.i2t_peak[coil] == pytest.approx(b.i2t_peak[coil], rel=1e-12)
        assert a.duty_peak[coil] == b.duty_peak[coil]
    assert one.summary == dataclasses.replace(many.summary)
    assert np.array_equal(one.volts(), many.volts())


def offset_rig(offset_a: float, **limits: float) -> Rig:
    text = PLAIN_RIG.replace(
        'channel = "ao0"\n[[converters]]', f'channel = "ao0"\noffset_a = {offset_a}\n[[converters]]'
    )
    extra = "\n".join(f"{k} = {v}" for k, v in limits.items())
    return load_rig_text(text + f"\n[limits]\n{extra}\n")


def test_the_idle_current_is_counted_in_i2t_within_and_between_sequences() -> None:
    # 0 V is not 0 A: with 0 V in, the converter on ao0 delivers its 10 mA offset for ever.
    rig = offset_rig(0.01, i2t_budget_a2s=1e-3, cooling_tau_s=5.0, max_duty=1.0, max_pulse_ms=1000)
    idle = 0.01**2 * 5.0  # the steady state of dH/dt = I₀² − H/τ: 5e-4 A²s, half this coil's budget
    from daqctl.backends import build_simulator

    c = build_simulator(rig, physics=False)
    with c:
        assert c.status()["i2t_headroom"]["A1.x"] == pytest.approx(1 - idle / 1e-3, rel=1e-9)
        wait = c.validate(seq({"type": "wait", "ms": 5000}))  # a 5 s wait carries the offset throughout
        assert wait.i2t_headroom["A1.x"] == pytest.approx(0.5, rel=1e-6)
        assert wait.peak_current_a["A1.x"] == pytest.approx(0.01, abs=1e-15)
        assert wait.i2t_headroom["A2.x"] == 1.0  # ao1's converter has no offset
        # 30 mA for 1 s on top of the idle heat: refused (a cold coil would take it: 8.2e-4 A²s)
        with pytest.raises(InterlockTripped, match=r"coil A1\.x I²t"):
            c.run(seq({"type": "pulse", "coils": ["A1.x"], "current_a": 0.03, "width_ms": 1000}))
        c.run(seq({"type": "pulse", "coils": ["A1.x"], "current_a": 0.012, "width_ms": 200}))
        c.driver.advance_idle(100.0)  # 20 τ later: back to the idle level, not to zero
        assert c.status()["i2t_headroom"]["A1.x"] == pytest.approx(1 - idle / 1e-3, rel=1e-6)


def test_no_threshold_scaled_by_the_offset_hides_a_small_current() -> None:
    # 12 mA for 150 ms on a converter with a 10 mA offset: above the 10 mA flow threshold, so a
    # 150 ms pulse (a threshold of 1.5·|offset| = 15 mA would have hidden it).
    rig = offset_rig(0.01, max_pulse_ms=100)
    err = tripped(rig, seq({"type": "pulse", "coils": ["A1.x"], "current_a": 0.012, "width_ms": 150}))
    assert [(p.loc, p.value, p.limit) for p in err.problems] == [("items[0]", 150.0, 100.0)]


def test_checking_costs_segments_not_duration(sim: RigController) -> None:
    # Checking costs segments, not duration: this 137-byte document is 3500 s of device time (175 000 pulses).
    text = (
        '{"items": [{"type": "step", "axis": "x", "direction": "+", "driving_a": 3, "holding_a": 1, '
        '"return_a": 7, "repeat": 35000}], "name": "h"}'
    )
    assert len(text) == 137
    sim.validate(seq({"type": "wait", "ms": 1}))  # the scan is compiled (numba, cached on disk) once
    t0 = time.perf_counter()
    long = sim.validate(parse_sequence_json(text))
    t_steps = time.perf_counter() - t0
    t0 = time.perf_counter()
    wait = sim.validate(seq({"type": "wait", "ms": 3_599_000}))
    t_wait = time.perf_counter() - t0
    assert long.duration_s == pytest.approx(3500.00001) and long.pulse_count == 175_000
    assert wait.duration_s == pytest.approx(3599.00001)
    assert t_steps < 1.0 and t_wait < 1.0, (t_steps, t_wait)
    # continuous 3 A / 7 A stepping settles near its steady I²t: the whole hour is judged
    assert 0.3 < long.i2t_headroom["A1.x"] < 0.5


def test_corners_unknown_after_a_crash_are_null_until_homed(rig_8: Rig) -> None:
    from daqctl.backends import build_simulator

    c = build_simulator(rig_8, physics=False)
    with c:
        c.mark_corners_unknown()
        # conveyor-8's y coils are unwired: along y an MPM never leaves its side, so only x is unknown
        assert set(c.corners.values()) == {"x?y-"}
        assert c.status()["corners"] == {a: None for a in rig_8.actuator_ids}
        with pytest.raises(SequenceError, match="home the MPMs first"):
            c.run(seq(dict(STEP_X, holding_a=0.0, return_a=5.0, driving_a=5.0)))
        s = c.run(seq({"type": "home", "corner": "x-y-"}, dict(STEP_X, holding_a=0.0, return_a=5.0, driving_a=5.0)))
        assert s.initial_corners == {a: None for a in rig_8.actuator_ids}
        assert s.final_corners == {a: "x-y-" for a in rig_8.actuator_ids} == c.status()["corners"]
        assert not c.restore_corners({"A1": "x+y-"})  # another rig's (or a damaged) record is not taken
        assert c.restore_corners({a: "x?y-" for a in rig_8.actuator_ids})
        assert c.status()["corners"]["A1"] is None

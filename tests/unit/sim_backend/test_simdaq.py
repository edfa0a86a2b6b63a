"""The simulated card behaves as the PCI-6733 does, and every fault leaves 0 V with a named error."""

from __future__ import annotations

import dataclasses
import threading
import time
from typing import Any

import numpy as np
import pytest

from daqctl.backends import build_simulator
from daqctl.control.controller import RigController
from daqctl.drivers.base import AnalogOutput, GenerationState, Timing
from daqctl.drivers.card_set import CardSet
from daqctl.errors import ConverterFault, DaqError, DaqTimeout, DeviceLost, EStopLatched, OutputsUnknown, SequenceError
from daqctl.rig.config import Rig, load_rig_text
from daqctl.sequences.compiler import compile_sequence
from daqctl.sequences.document import parse_sequence
from daqctl.sim_backend.simcards import SimCard
from daqctl.sim_backend.simdaq import Fault, SimDaq, pci6733_capabilities, simulated_capabilities
from tests.conftest import SERIES_RIG

STEP_X = {"type": "step", "axis": "x", "direction": "+", "driving_a": 3.0, "holding_a": 1.0, "return_a": 7.0}
CH = ("ao0", "ao1")


def seq(*items: dict[str, Any], **top: Any) -> Any:
    return parse_sequence({"items": list(items), **top})


def opened(**kw: Any) -> SimDaq:
    d = SimDaq(**kw)
    d.open()
    return d


def test_satisfies_the_protocol() -> None:
    assert isinstance(SimDaq(), AnalogOutput)


def test_open_writes_zeros_first() -> None:
    d = SimDaq()
    d._levels[:] = 3.0  # as if the card still held a value from a crashed process
    d.open()
    assert d.all_zero() and d.zero_writes == 1


def test_records_every_sample_with_its_sample_clock_time() -> None:
    d = opened()
    d.advance_idle(1.5)
    d.configure(Timing(CH, 1000.0, 4))
    d.write(np.array([[1.0, 2.0, 3.0, 0.0], [0.5, 0.5, 0.5, 0.0]]))
    d.start()
    d.wait(1.0)
    t, v = d.recorded(CH)
    assert np.allclose(t, [1.5, 1.501, 1.502, 1.503])
    assert v[0].tolist() == [1.0, 2.0, 3.0, 0.0]
    assert d.clock_s() == pytest.approx(1.504)


def test_keeps_the_last_value_after_the_task_stops() -> None:
    # The card holds its last sample when a task stops (that is why every buffer ends at
    # 0 V and why abort zeros explicitly). _abort is the raw task stop, before the zeroing.
    d = opened(speed=1.0)
    block = np.zeros((2, 1000))
    block[0, :-1] = 2.5
    block[1, :-1] = -1.0
    d.configure(Timing(CH, 1000.0, 1000))
    d.write(block)
    d.start()
    deadline = time.monotonic() + 5
    while d.samples_generated() < 50 and time.monotonic() < deadline:
        d._play_until(d._played_wall_target())
        time.sleep(0.005)
    d._abort()
    assert d.output_levels()["ao0"] == 2.5 and d.output_levels()["ao1"] == -1.0
    d.abort()  # the public abort zeros
    assert d.all_zero()


def test_base_refuses_a_generation_not_ending_at_zero() -> None:
    d = opened()
    d.configure(Timing(CH, 1000.0, 2))
    with pytest.raises(DaqError, match="last sample of a generation must be 0 V"):
        d.write(np.array([[1.0, 2.0], [0.0, 0.0]]))
    assert d.all_zero()


@pytest.mark.parametrize("bad", [np.array([[np.nan, 0.0], [0.0, 0.0]]), np.array([[10.5, 0.0], [0.0, 0.0]])])
def test_base_refuses_out_of_range_or_nan(bad: np.ndarray) -> None:
    d = opened()
    d.configure(Timing(CH, 1000.0, 2))
    with pytest.raises(DaqError, match="outside"):
        d.write(bad)


@pytest.mark.parametrize(
    ("timing", "needle"),
    [
        (Timing(("ao8",), 1000.0, 10), "not on the PCI-6733"),
        (Timing(CH, 2e6, 10), "sample rate"),
        (Timing(CH, 1000.0, 10_000_000), "exceed the finite buffer"),
        (Timing((), 1000.0, 10), "at least one channel"),
    ],
)
def test_timing_outside_the_card_is_refused(timing: Timing, needle: str) -> None:
    d = opened()
    with pytest.raises(DaqError, match=needle):
        d.configure(timing)


def test_the_simulated_card_has_every_channel_the_rig_names_and_a_real_cards_otherwise(
    rig_2x2: Rig, rig_4x4: Rig
) -> None:
    assert simulated_capabilities(rig_2x2.daq) == pci6733_capabilities(rig_2x2.daq)  # eight: ao0-ao7
    four = simulated_capabilities(rig_4x4.daq)
    assert four.channels == tuple(rig_4x4.daq.channels)  # every card's, on one simulated card
    assert four == dataclasses.replace(pci6733_capabilities(rig_4x4.daq), channels=four.channels)
    # Up to the highest channel named: a card's outputs are numbered from ao0.
    sparse = load_rig_text(SERIES_RIG.replace('"ao1"', '"ao9"'), "series-on-ao9")
    assert sparse.daq.channels == ["ao0", "ao9"]
    assert simulated_capabilities(sparse.daq).channels == tuple(f"ao{i}" for i in range(10))


def test_daa_4x4_plays_sample_for_sample_on_its_four_simulated_cards_and_ends_at_0_v(rig_4x4: Rig) -> None:
    sequence = seq(dict(STEP_X, repeat=2), {"type": "wait", "ms": 10}, dict(STEP_X, direction="-"))
    expected = compile_sequence(rig_4x4, sequence).volts()
    c = build_simulator(rig_4x4, physics=False, record=True)
    with c:
        summary = c.run(sequence)
        cards = c.driver
        assert isinstance(cards, CardSet) and [card.device for card in cards.cards] == ["Dev1", "Dev2", "Dev3", "Dev4"]
        played = []
        for card in cards.cards:
            daq = card.driver
            assert isinstance(daq, SimCard)
            _, volts = daq.recorded(card.role.channels)  # each card's own output, its own channel names
            played.append(volts)
            assert daq.all_zero() and len(daq.output_levels()) == 8
    assert summary.outcome == "completed" and summary.channels == rig_4x4.daq.channels
    whole = np.concatenate(played, axis=0)  # the cards' rows in the rig's order
    assert whole.shape == expected.shape == (32, summary.samples_per_channel)
    assert np.array_equal(whole, expected)
    assert set(summary.peak_current_a) == {c.name for c in rig_4x4.coils}


def test_a_rate_the_card_would_coerce_is_refused_before_a_sample_plays() -> None:
    # As DAQmx: 300 kHz is not 20 MHz / N, the card would play 20 MHz / 67; the base class refuses it.
    d = opened()
    with pytest.raises(DaqError, match=r"would play 298507\.463 Hz, not the 300000 Hz") as e:
        d.configure(Timing(CH, 300_000.0, 100))
    assert e.value.code == "daq.rate"
    assert d.state is GenerationState.IDLE and d.all_zero() and d.recorded()[1].shape[1] == 0
    d.configure(Timing(CH, 250_000.0, 100))  # 20 MHz / 80: made exactly
    assert d.state is GenerationState.CONFIGURED


def test_virtual_time_does_not_sleep(rig_2x2: Rig) -> None:
    c = build_simulator(rig_2x2, physics=False)
    with c:
        t = time.perf_counter()
        s = c.run(seq(dict(STEP_X, repeat=100)))  # 10 s of device time
        assert time.perf_counter() - t < 2.0
        assert s.duration_s == pytest.approx(10.00001)
        assert c.driver.clock_s() == pytest.approx(10.00001)


def test_real_time_mode_takes_device_time(rig_2x2: Rig) -> None:
    c = build_simulator(rig_2x2, physics=False, speed=1.0)
    with c:
        t = time.perf_counter()
        c.run(seq(dict(STEP_X, repeat=2)))  # 200 ms
        assert 0.19 < time.perf_counter() - t < 1.5


@pytest.mark.parametrize(
    ("fault", "error", "needle"),
    [
        (Fault.WRITE_ERROR, DaqError, "simulated write error"),
        (Fault.TIMEOUT, DaqTimeout, "sample clock stalled at sample 3000"),
        (Fault.DEVICE_LOST, DeviceLost, "device lost at sample 3000"),
        (Fault.CONVERTER_FAULT, ConverterFault, "converter on ao2 reported a fault at sample 3000"),
    ],
)
@pytest.mark.parametrize("speed", [float("inf"), 20.0])
def test_injected_faults_leave_zero_and_name_what_failed(
    rig_2x2: Rig, fault: Fault, error: type[DaqError], needle: str, speed: float
) -> None:
    c = build_simulator(rig_2x2, physics=False, record=True, speed=speed)
    with c:
        d = c.driver
        assert isinstance(d, SimDaq)
        d.inject_fault(fault, at_sample=3000, channel="ao2")
        with pytest.raises(error, match=needle):
            c.run(seq(dict(STEP_X)))
        assert d.all_zero()
        assert d.state is GenerationState.IDLE
        if fault is not Fault.WRITE_ERROR:
            _, v = d.recorded()
            assert v.shape[1] == 3000  # the card stopped where the fault struck
            assert np.any(v[:, -1] != 0)  # mid-pulse: only the zeroing brought it to 0 V
        if fault in (Fault.DEVICE_LOST, Fault.CONVERTER_FAULT):
            # a lost device or a converter fault latches the e-stop: nothing runs until a reset
            assert c.interlocks.estop_latched and c.outputs == "zero"
            with pytest.raises(EStopLatched):
                c.run(seq({"type": "home", "corner": "x-y-"}, dict(STEP_X)))
            c.reset_estop()
        if fault is not Fault.WRITE_ERROR:
            # The fault cut A1's return pulse short: A1 may be on either side, so a step waits for a home.
            assert c.corners["A1"] == "x?y-"
            with pytest.raises(SequenceError, match="the corner of A1 is not known"):
                c.run(seq(dict(STEP_X)))
        # the rig is usable again after the fault
        assert c.run(seq({"type": "home", "corner": "x-y-"}, dict(STEP_X))).outcome == "completed"
        assert d.all_zero()


def _run_in_thread(c: RigController, sequence: Any) -> tuple[threading.Thread, list[Any]]:
    out: list[Any] = []

    def target() -> None:
        try:
            out.append(c.run(sequence))
        except Exception as e:  # reported to the test
            out.append(e)

    th = threading.Thread(target=target)
    th.start()
    return th, out


def _wait_running(c: RigController) -> None:
    deadline = time.monotonic() + 5
    while c.driver.samples_generated() < 1000 and time.monotonic() < deadline:
        time.sleep(0.005)
    assert c.driver.samples_generated() >= 1000


def test_cancel_from_another_thread_aborts_and_zeros(rig_2x2: Rig) -> None:
    c = build_simulator(rig_2x2, physics=False, speed=1.0, record=True)
    with c:
        th, out = _run_in_thread(c, seq(dict(STEP_X, repeat=20)))  # 2 s
        _wait_running(c)
        assert c.cancel()
        th.join(5)
        assert not th.is_alive()
        assert out[0].outcome == "aborted"
        assert c.driver.all_zero()
        played = c.driver.samples_generated()
        assert 1000 <= played < 200_000


def test_estop_mid_run_zeros_and_latches(rig_2x2: Rig) -> None:
    c = build_simulator(rig_2x2, physics=False, speed=1.0, record=True)
    with c:
        th, out = _run_in_thread(c, seq(dict(STEP_X, repeat=20)))
        _wait_running(c)
        stopped = c.estop("operator pressed e-stop")
        th.join(5)
        assert out[0].outcome == "aborted" and c.driver.all_zero()
        assert stopped.outputs == "zero" and stopped.zeroed_s is not None and stopped.zeroed_s < 0.1
        assert c.status()["estop_latched"] and c.status()["estop_reason"] == "operator pressed e-stop"


def test_close_mid_run_zeros(rig_2x2: Rig) -> None:
    c = build_simulator(rig_2x2, physics=False, speed=1.0, record=True)
    c.open()
    th, out = _run_in_thread(c, seq(dict(STEP_X, repeat=20)))
    _wait_running(c)
    c.close()
    th.join(5)
    assert out and out[0].outcome == "aborted"
    assert c.driver.all_zero() and c.driver.state is GenerationState.CLOSED


def test_corners_after_abort_known_for_whole_pulses_unknown_from_the_one_cut_short(rig_2x2: Rig) -> None:
    compiled = compile_sequence(rig_2x2, seq(dict(STEP_X)))
    assert compiled.corners_after(0) == {a: "x-y-" for a in rig_2x2.actuator_ids}
    # The driving pulse cut short: every MPM may or may not have followed it along x.
    assert compiled.corners_after(1999) == {a: "x?y-" for a in rig_2x2.actuator_ids}
    assert compiled.corners_after(2000) == {a: "x+y-" for a in rig_2x2.actuator_ids}
    # A1's return pulse cut short: A1 unknown along x, the others still on x+.
    assert compiled.corners_after(3000) == {"A1": "x?y-", "A2": "x+y-", "A3": "x+y-", "A4": "x+y-"}
    assert compiled.corners_after(4000)["A1"] == "x-y-" and compiled.corners_after(4000)["A2"] == "x+y-"
    # The card could not say how much played: every side the sequence moves is unknown, y untouched.
    assert compiled.corners_after(None) == {a: "x?y-" for a in rig_2x2.actuator_ids}


def test_slow_listener_is_not_a_timeout_once_the_clock_reached_the_end() -> None:
    # A cold physics JIT can take seconds inside the first block: the samples were due, the
    # card was not late. Only a sample clock that falls short of the end is a timeout.
    d = opened(speed=1.0)
    calls: list[int] = []

    def slow(t: float, rate: float, channels: tuple[str, ...], v: np.ndarray) -> None:
        if not calls:
            time.sleep(0.8)
        calls.append(v.shape[1])

    d.add_listener(slow)
    d.configure(Timing(CH, 10_000.0, 1000))  # 0.1 s
    d.write(np.zeros((2, 1000)))
    d.start()
    d.wait(timeout_s=0.3)
    assert sum(calls) == 1000


def test_a_short_timeout_is_still_a_timeout() -> None:
    d = opened(speed=1.0)
    d.configure(Timing(CH, 1000.0, 1000))  # 1 s
    d.write(np.zeros((2, 1000)))
    d.start()
    with pytest.raises(DaqTimeout, match=r"not done after 0\.200 s"):
        d.wait(timeout_s=0.2)
    assert d.all_zero()


def test_abort_between_start_and_wait_reads_as_aborted() -> None:
    from daqctl.drivers.base import GenerationAborted

    d = opened(speed=1.0)
    d.configure(Timing(CH, 1000.0, 1000))
    d.write(np.zeros((2, 1000)))
    d.start()
    d.abort()
    with pytest.raises(GenerationAborted):
        d.wait(timeout_s=5.0)


def test_cancel_while_compiling_stops_before_a_sample_is_written(rig_2x2: Rig) -> None:
    c = build_simulator(rig_2x2, physics=False, record=True)
    with c:
        # long enough that compiling + checking takes a moment: cancel lands before the start
        long = seq(dict(STEP_X, repeat=3000), {"type": "wait", "ms": 600_000})
        th, out = _run_in_thread(c, long)
        # What was running is read at the press, not after it: cancel() returns only once its
        # zero is written, and the compile may end meanwhile (seen with two test processes).
        deadline = time.monotonic() + 5
        while True:
            running_at_press = c.running
            if c.cancel() or time.monotonic() > deadline:
                break
            time.sleep(0.001)
        assert running_at_press is None  # accepted while still compiling: nothing had started
        th.join(30)
        assert out and out[0].outcome == "aborted"
        assert c.driver.recorded()[1].shape[1] == 0
        assert c.driver.all_zero()


@pytest.mark.parametrize("speed", [float("inf"), 20.0])
def test_a_device_lost_for_good_is_not_revived_by_a_zero(rig_2x2: Rig, speed: float) -> None:
    c = build_simulator(rig_2x2, physics=False, record=True, speed=speed)
    with c:
        d = c.driver
        assert isinstance(d, SimDaq)
        d.inject_fault(Fault.DEVICE_LOST, at_sample=3000, persist=True)
        with pytest.raises(DeviceLost, match="device lost at sample 3000"):
            c.run(seq(dict(STEP_X)))
        # Mid-pulse when it went: what it held then it holds now, and no write says otherwise.
        _, v = d.recorded()
        assert np.any(v[:, -1] != 0)
        assert not d.all_zero() and d.device_lost
        assert c.interlocks.estop_latched and c.outputs == "unknown"
        with pytest.raises(DeviceLost):
            d.write_zeros()
        with pytest.raises(OutputsUnknown):
            c.reset_estop()
        assert c.estop("still gone", wait_s=1.0).outputs == "unknown"
        assert not d.all_zero() and d.device_lost
        d.restore_device()  # replugged: the next zero reaches it
        assert c.estop("back", wait_s=1.0).outputs == "zero"
        assert d.all_zero()
        c.reset_estop()
        assert c.run(seq({"type": "home", "corner": "x-y-"}, dict(STEP_X))).outcome == "completed"

"""The card set on simulated cards joined by a simulated RTSI cable: one start edge, one clock, every card at 0 V."""

from __future__ import annotations

import dataclasses
import json
import threading
from typing import Any

import numpy as np
import pytest

from daqctl.backends import _plate_reporter, build_simulator
from daqctl.control import RigController
from daqctl.drivers.base import GenerationState, Timing
from daqctl.drivers.card_set import CardSet
from daqctl.drivers.cards import CardRole, card_roles
from daqctl.errors import ConverterFault, DaqError, DaqTimeout
from daqctl.rig import Rig, load_rig_text
from daqctl.sequences import compile_sequence, parse_sequence
from daqctl.sim_backend.physics import attach_plant
from daqctl.sim_backend.simcards import WAIT_TIMEOUT_CODE, RtsiBus, SimCard
from daqctl.sim_backend.simdaq import (
    STREAM_BUFFER_SAMPLES,
    Fault,
    SimDaq,
    pci6733_capabilities,
    simulated_capabilities,
)
from tests.conftest import RIGS, ROOT

EXAMPLE = ROOT / "examples" / "sequences" / "daa-4x4-four-cards.json"
RATE = 100_000.0


def example() -> Any:
    return parse_sequence(json.loads(EXAMPLE.read_text()))


def sim_set(rig: Rig, *, roles: dict[str, CardRole] | None = None, speed: float = float("inf")) -> CardSet:
    """A card set of simulated cards on one cable; ``roles`` replaces a card's part (a route missing)."""
    bus = RtsiBus()
    caps = pci6733_capabilities(rig.daq)
    swap = roles or {}
    return CardSet(rig.daq, lambda role: SimCard(swap.get(role.device, role), bus, caps, speed=speed))


def sim_card(cards: CardSet, device: str) -> SimCard:
    d = cards.card(device).driver
    assert isinstance(d, SimCard)
    return d


def every_card_at_zero(cards: CardSet) -> bool:
    return all(sim_card(cards, c.device).all_zero() for c in cards.cards)


def block(rig: Rig, n: int, pulses: dict[str, tuple[int, int, float]]) -> np.ndarray:
    """Rows of ``rig.daq.channels``: ``pulses[channel] = (first, end, volts)``; every other sample 0 V."""
    b = np.zeros((len(rig.daq.channels), n))
    for ch, (lo, hi, v) in pulses.items():
        b[rig.daq.channels.index(ch), lo:hi] = v
    return b


def first_nonzero(card: SimCard, channel: str) -> int:
    """The master's sample index of the first non-zero sample ``card`` played on ``channel`` (its own recording)."""
    _, volts = card.recorded()
    timing = card.timing
    assert timing is not None
    row = volts[timing.channels.index(channel)]
    hits = np.nonzero(row)[0]
    assert hits.size, f"{card.device}/{channel} played nothing but 0 V"
    start = card.start_sample()
    assert start is not None
    return start + int(hits[0])


# ---- the set on the rig's four cards ----------------------------------------------------------


def test_the_example_plays_on_four_cards_that_start_on_one_sample_and_the_dev1_and_dev4_pulses_on_one_index(
    rig_4x4: Rig,
) -> None:
    compiled = compile_sequence(rig_4x4, example())
    c = build_simulator(rig_4x4, physics=False, record=True)
    with c:
        summary = c.run(example())
        cards = c.driver
        assert isinstance(cards, CardSet)
        assert cards.start_samples() == {"Dev1": 0, "Dev2": 0, "Dev3": 0, "Dev4": 0}
        dev1, dev4 = sim_card(cards, "Dev1"), sim_card(cards, "Dev4")
        # A1.x is Dev1/ao0, A16.y Dev4/ao7 (the rig's numbering); the pulse item commands both at once.
        a1x = next(coil for coil in rig_4x4.coils if coil.name == "A1.x").channel
        a16y = next(coil for coil in rig_4x4.coils if coil.name == "A16.y").channel
        assert (a1x, a16y) == ("Dev1/ao0", "Dev4/ao7")
        on_dev1, on_dev4 = first_nonzero(dev1, "ao0"), first_nonzero(dev4, "ao7")
        assert on_dev1 == on_dev4 == 500  # the pulse item after a 5 ms wait, at 100 kS/s
        # and each card says so itself: the first sample it played off 0 V (Dev2, Dev3: only the step)
        firsts = {card.device: sim_card(cards, card.device).first_driven_sample() for card in cards.cards}
        assert firsts["Dev1"] == firsts["Dev4"] == 500 and firsts["Dev2"] == firsts["Dev3"] > 500
        # every card played every sample of its rows, as compiled, and ends at 0 V
        expected = compiled.volts()
        for card in cards.cards:
            _, volts = sim_card(cards, card.device).recorded()
            assert np.array_equal(volts, expected[list(card.rows)])
        assert every_card_at_zero(cards) and cards.card_outputs() == dict.fromkeys(
            ("Dev1", "Dev2", "Dev3", "Dev4"), "zero"
        )
    assert summary.outcome == "completed"


def test_a_pulse_commanded_later_on_dev1_and_dev4_begins_on_the_same_sample_of_each_card(rig_4x4: Rig) -> None:
    cards = sim_set(rig_4x4)
    cards.open()
    n = 5_000
    cards.configure(Timing(tuple(rig_4x4.daq.channels), RATE, n))
    cards.write(block(rig_4x4, n, {"Dev1/ao3": (1_234, 3_234, 2.0), "Dev4/ao5": (1_234, 3_234, -1.5)}))
    cards.start()
    cards.wait(1.0)
    assert first_nonzero(sim_card(cards, "Dev1"), "ao3") == first_nonzero(sim_card(cards, "Dev4"), "ao5") == 1_234
    assert cards.samples_generated() == n
    cards.close()


def test_the_plant_sees_every_cards_channels_sample_aligned_as_on_one_card_of_32(rig_4x4: Rig) -> None:
    # The same sequence on four cards and on one simulated card holding all 32 channels moves both
    # plates identically: the cable hands the plant every card's rows of the same samples.
    four = build_simulator(rig_4x4)
    with four:
        on_four = four.run(example()).plate
    one = SimDaq(simulated_capabilities(rig_4x4.daq))
    plant = attach_plant(one, rig_4x4)
    assert plant is not None
    single = RigController(rig_4x4, one, plant=plant, plate_reporter=_plate_reporter(plant, lambda s: s), speed=1e9)
    with single:
        on_one = single.run(example()).plate
    assert on_four is not None and on_one is not None
    four_plates, one_plates = on_four.model_dump()["plates"], on_one.model_dump()["plates"]
    assert four_plates["left"]["displacement_um"][0] > 50.0  # the step moved the plate
    assert four_plates["right"]["displacement_um"][0] > 50.0
    assert four_plates == one_plates


def test_a_streamed_generation_plays_every_card_in_step(rig_4x4: Rig) -> None:
    cards = sim_set(rig_4x4)
    cards.open()
    n, chunk = 12_000, 1_000
    whole = block(rig_4x4, n, {"Dev2/ao1": (2_500, 7_000, 1.0), "Dev3/ao6": (2_500, 7_000, 3.0)})
    cards.configure(Timing(tuple(rig_4x4.daq.channels), RATE, n, streamed=True))
    for i in range(0, n, chunk):
        cards.write(whole[:, i : i + chunk])
        if i == chunk:
            cards.start()
    cards.wait(1.0)
    assert first_nonzero(sim_card(cards, "Dev2"), "ao1") == first_nonzero(sim_card(cards, "Dev3"), "ao6") == 2_500
    assert all(sim_card(cards, d.device).played == n for d in cards.cards)
    cards.close()


def test_in_real_time_the_master_clocks_every_slave(rig_4x4: Rig) -> None:
    cards = sim_set(rig_4x4, speed=20.0)  # 20 device seconds a wall second
    cards.open()
    n = 20_000  # 0.2 s of device time: 10 ms of wall time
    cards.configure(Timing(tuple(rig_4x4.daq.channels), RATE, n))
    cards.write(block(rig_4x4, n, {"Dev1/ao0": (100, 200, 1.0), "Dev4/ao0": (100, 200, 1.0)}))
    cards.start()
    cards.wait(2.0)
    assert cards.start_samples() == dict.fromkeys(("Dev1", "Dev2", "Dev3", "Dev4"), 0)
    assert first_nonzero(sim_card(cards, "Dev1"), "ao0") == first_nonzero(sim_card(cards, "Dev4"), "ao0") == 100
    assert cards.samples_generated() == n and every_card_at_zero(cards)
    cards.close()


# ---- the routes: a slave that is late, a route that is missing, the wrong order ----------------


def test_a_slave_started_after_the_master_misses_its_trigger_and_times_out_as_daqmx(rig_4x4: Rig) -> None:
    bus = RtsiBus()
    roles = card_roles(rig_4x4.daq)
    master, slave = SimCard(roles[0], bus), SimCard(roles[1], bus)
    n = 1_000
    for card in (master, slave):
        card.open()
        card.configure(Timing(("ao0",), RATE, n))
        volts = np.zeros((1, n))
        volts[0, 10:20] = 1.0
        card.write(volts)
    master.start()  # the wrong order: the start edge comes before the slave is armed
    slave.start()
    master.wait(1.0)
    with pytest.raises(DaqTimeout, match=r"Dev2: Wait Until Done did not indicate .* 0/1000 samples") as e:
        slave.wait(0.5)
    assert e.value.daqmx_code == WAIT_TIMEOUT_CODE == -200560
    assert "armed after the master started" in e.value.message
    assert slave.start_sample() is None and slave.generated_count() == 0
    assert slave.recorded()[1].shape[1] == 0 and slave.all_zero()  # never played; the failed wait zeroed it
    for card in (master, slave):
        card.close()


def test_a_slave_whose_clock_route_is_missing_never_starts_and_the_set_stops_every_card(rig_4x4: Rig) -> None:
    # The rig pins the signals to RTSI0 / RTSI1; Dev3 reads its clock from RTSI5, which nobody drives.
    text = (
        (RIGS / "daa-4x4.toml")
        .read_text()
        .replace(
            '[daq.sync]\nmaster = "Dev1"',
            '[daq.sync]\nmaster = "Dev1"\nsample_clock_line = "RTSI0"\nstart_trigger_line = "RTSI1"',
        )
    )
    rig = load_rig_text(text, "daa-4x4-rtsi")
    roles = {r.device: r for r in card_roles(rig.daq)}
    assert roles["Dev1"].export_sample_clock_to == "/Dev1/RTSI0" and roles["Dev3"].sample_clock_source == "/Dev3/RTSI0"
    cards = sim_set(rig, roles={"Dev3": dataclasses.replace(roles["Dev3"], sample_clock_source="/Dev3/RTSI5")})
    cards.open()
    n = 2_000
    cards.configure(Timing(tuple(rig.daq.channels), RATE, n))
    cards.write(block(rig, n, {"Dev1/ao0": (0, 1_000, 1.0), "Dev3/ao0": (0, 1_000, 1.0)}))
    cards.start()
    with pytest.raises(
        DaqTimeout, match=r"Dev3: Wait Until Done .* 0/2000 samples .*no sample clock on /Dev3/RTSI5"
    ) as e:
        cards.wait(0.5)
    assert e.value.daqmx_code == -200560
    assert cards.start_samples() == {"Dev1": 0, "Dev2": 0, "Dev3": None, "Dev4": 0}
    assert sim_card(cards, "Dev3").generated_count() == 0
    # the routes that are on the cable played: the others started on the edge
    assert first_nonzero(sim_card(cards, "Dev1"), "ao0") == 0
    assert every_card_at_zero(cards) and cards.state is GenerationState.IDLE
    cards.close()


def test_the_masters_signals_are_on_the_cable_only_while_its_task_is_configured(rig_4x4: Rig) -> None:
    bus = RtsiBus()
    roles = card_roles(rig_4x4.daq)
    master = SimCard(roles[0], bus)
    SimCard(roles[1], bus)
    assert bus.signal_at("/Dev1/ao/SampleClock") is None
    master.open()
    master.configure(Timing(("ao0",), RATE, 10))
    assert bus.signal_at("/Dev1/ao/SampleClock") == "sample_clock"
    assert bus.signal_at("/Dev1/ao/StartTrigger") == "start_trigger"
    assert bus.signal_at("/Dev2/RTSI0") is None  # nothing exported to a line by this rig
    master.close()
    assert bus.signal_at("/Dev1/ao/SampleClock") is None


def test_a_start_with_a_slave_not_armed_is_refused_before_the_master_plays(rig_4x4: Rig) -> None:
    # Dev2 is armed, then stopped (another thread aborts it) while the set is still starting Dev4:
    # the master's edge would start every card but Dev2, so the master is not started at all.
    cards = sim_set(rig_4x4)
    cards.open()
    n = 1_000
    cards.configure(Timing(tuple(rig_4x4.daq.channels), RATE, n))
    cards.write(block(rig_4x4, n, {ch: (0, 500, 1.0) for ch in rig_4x4.daq.channels}))
    release = threading.Event()
    dev4 = sim_card(cards, "Dev4")
    dev4.hold_next_start(release, timeout_s=10.0)
    errors: list[BaseException] = []

    def start() -> None:
        try:
            cards.start()
        except BaseException as e:  # handed to the test
            errors.append(e)

    th = threading.Thread(target=start, daemon=True)
    th.start()
    assert dev4.start_entered.wait(5.0)
    cards.card("Dev2").driver.abort()
    release.set()
    th.join(5.0)
    assert not th.is_alive() and len(errors) == 1
    err = errors[0]
    assert isinstance(err, DaqError) and err.code == "daq.start_order"
    assert "Dev2 (idle) not armed" in err.message and "nothing was played" in err.message
    for card in cards.cards:
        sim = sim_card(cards, card.device)
        assert sim.recorded()[1].shape[1] == 0  # not one sample played, on any card
        assert sim.all_zero()
    assert cards.start_samples()["Dev1"] is None and cards.state is GenerationState.IDLE
    cards.close()


# ---- a fault or a failed zero on one card -------------------------------------------------------


def test_a_converter_fault_on_one_card_stops_and_zeroes_every_card_and_latches_the_rig(rig_4x4: Rig) -> None:
    c = build_simulator(rig_4x4, physics=False)
    with c:
        cards = c.driver
        assert isinstance(cards, CardSet)
        sim_card(cards, "Dev3").inject_fault(Fault.CONVERTER_FAULT, at_sample=1_500, channel="ao2")
        with pytest.raises(ConverterFault, match=r"^Dev3: converter on ao2"):
            c.run(example())
        assert every_card_at_zero(cards) and c.outputs == "zero"
        assert c.interlocks.estop_latched and "Dev3" in (c.interlocks.estop_reason or "")
        assert sim_card(cards, "Dev3").played == 1_500


def test_a_zero_that_fails_on_one_card_is_tried_on_every_card_and_named(rig_4x4: Rig) -> None:
    cards = sim_set(rig_4x4)
    cards.open()
    n = 1_000
    cards.configure(Timing(tuple(rig_4x4.daq.channels), RATE, n, streamed=True))
    cards.write(block(rig_4x4, 600, {ch: (0, 600, 2.0) for ch in rig_4x4.daq.channels}))
    cards.start()  # streamed: it plays what was written and holds 2 V
    dev2 = sim_card(cards, "Dev2")
    dev2.fail_zeros()
    with pytest.raises(DaqError, match=r"Dev2"):
        cards.abort()
    outputs = cards.card_outputs()
    assert outputs == {"Dev1": "zero", "Dev2": "unknown", "Dev3": "zero", "Dev4": "zero"}
    assert not dev2.all_zero() and all(sim_card(cards, d).all_zero() for d in ("Dev1", "Dev3", "Dev4"))
    dev2.fail_zeros(False)
    cards.write_zeros()
    assert every_card_at_zero(cards) and set(cards.card_outputs().values()) == {"zero"}
    cards.close()


def test_a_card_slow_to_abort_delays_no_other_cards_0_v(rig_4x4: Rig) -> None:
    """Dev2's abort is held (an RPC slow to answer): Dev1, Dev3 and Dev4 are at 0 V while it still waits."""
    cards = sim_set(rig_4x4)
    cards.open()
    cards.configure(Timing(tuple(rig_4x4.daq.channels), RATE, 1_000, streamed=True))
    cards.write(block(rig_4x4, 600, {ch: (0, 600, 2.0) for ch in rig_4x4.daq.channels}))
    cards.start()  # streamed: it plays what was written and holds 2 V on every card
    assert not any(sim_card(cards, c.device).all_zero() for c in cards.cards)
    release = threading.Event()
    dev2 = sim_card(cards, "Dev2")
    dev2.hold_next_abort(release, timeout_s=10.0)
    aborting = threading.Thread(target=cards.abort)
    aborting.start()
    try:
        assert dev2.abort_entered.wait(5.0)
        others = [sim_card(cards, d) for d in ("Dev1", "Dev3", "Dev4")]
        deadline = threading.Event()
        for _ in range(500):  # bounded: at most 5 s for the other cards' 0 V
            if all(card.all_zero() for card in others):
                break
            deadline.wait(0.01)
        assert all(card.all_zero() for card in others) and not dev2.all_zero()
        assert aborting.is_alive()  # the set's abort returns only once every card answered
    finally:
        release.set()
        aborting.join(10.0)
    assert not aborting.is_alive() and every_card_at_zero(cards)
    assert set(cards.card_outputs().values()) == {"zero"}
    cards.close()


def test_a_streamed_slave_that_never_started_fills_its_buffer_and_its_write_times_out(rig_4x4: Rig) -> None:
    # Dev2 reads its start trigger from a terminal nobody drives: it stays armed, plays nothing, and
    # its buffer (as the streamed generation's host buffer) fills: the write is refused as DAQmx's.
    roles = {r.device: r for r in card_roles(rig_4x4.daq)}
    cards = sim_set(rig_4x4, roles={"Dev2": dataclasses.replace(roles["Dev2"], start_trigger_source="/Dev9/PFI0")})
    cards.open()
    n, chunk = STREAM_BUFFER_SAMPLES + 50_000, 10_000
    cards.configure(Timing(tuple(rig_4x4.daq.channels), RATE, n, streamed=True))
    written = 0
    with pytest.raises(DaqTimeout, match=r"^Dev2: Some or all of the samples to write could not be written") as e:
        while written < n:
            cards.write(np.zeros((len(rig_4x4.daq.channels), min(chunk, n - written))))
            written += chunk
            if written == 2 * chunk:
                cards.start()
    assert e.value.daqmx_code == -200292
    assert STREAM_BUFFER_SAMPLES - chunk < written <= STREAM_BUFFER_SAMPLES  # refused at the full buffer, not later
    assert sim_card(cards, "Dev2").played == 0 and cards.start_samples()["Dev2"] is None
    assert every_card_at_zero(cards) and cards.state is GenerationState.IDLE
    cards.close()

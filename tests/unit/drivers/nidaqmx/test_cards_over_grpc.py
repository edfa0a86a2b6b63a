"""The NI driver playing each card of daa-4x4, through nidaqmx's own gRPC interpreter, on one simulated server.

The server records what each task asked for (its clock and trigger sources, its exports) and
the sample each card started on; nothing here tells the driver what the routes are but the
rig's ``[daq.sync]``.
"""

from __future__ import annotations

import io
import threading
from collections.abc import Iterator
from pathlib import Path

import grpc
import numpy as np
import pytest

from daqctl.cli.doctor import run_doctor
from daqctl.drivers.base import GenerationState, Timing
from daqctl.drivers.card_set import CardSet
from daqctl.drivers.card_state import card_key
from daqctl.drivers.nidaqmx.driver import NidaqmxDriver, nidaqmx_cards
from daqctl.drivers.ownership import CardInUse, DeviceLock, Owner
from daqctl.errors import ConfigError, DaqError, DaqTimeout, DeviceLost
from daqctl.rig.config import Rig
from daqctl.sim_backend.grpc_server import SimGrpcServer, start_server
from daqctl.sim_backend.grpc_server.probe import read_probe

N = 2_000
RATE = 100_000.0
OWN = tuple(f"ao{i}" for i in range(8))


@pytest.fixture(scope="module")
def four(rig_4x4: Rig) -> Iterator[SimGrpcServer]:
    srv = start_server(rig_4x4, physics=False)
    yield srv
    srv.stop()


@pytest.fixture(autouse=True)
def _nothing_left(four: SimGrpcServer) -> Iterator[None]:
    for card in four.cards.values():
        card.clear_recording()
    four.faults.clear()
    yield
    left = [t.name for t in four.sessions.tasks()], four.sessions.reservations()
    for t in four.sessions.reset():
        t.abort()
    assert left == ([], {}), f"left on the server: {left}"


def _rtsi(rig: Rig) -> Rig:
    assert rig.daq.sync is not None
    sync = rig.daq.sync.model_copy(update={"sample_clock_line": "RTSI0", "start_trigger_line": "RTSI1"})
    return rig.model_copy(update={"daq": rig.daq.model_copy(update={"sync": sync})})


def _cards(srv: SimGrpcServer, rig: Rig, tmp_path: Path) -> dict[str, NidaqmxDriver]:
    cards = nidaqmx_cards(
        rig.daq, grpc_address=srv.address, exit_handlers=False, rig_name=rig.name, lock_directory=tmp_path
    )
    for d in cards.values():
        d.open()
    return cards


def _volts(level: float) -> np.ndarray:
    v = np.full((8, N), level)
    v[:, -1] = 0.0
    return v


def _probe(srv: SimGrpcServer) -> dict[str, object]:
    with grpc.insecure_channel(srv.address) as ch:
        return read_probe(ch)


def _configure(cards: dict[str, NidaqmxDriver]) -> None:
    for i, d in enumerate(cards.values()):
        d.configure(Timing(OWN, RATE, N))
        d.write(_volts(1.0 + i))


def test_the_factory_makes_one_driver_per_card_master_first_each_with_its_part(
    four: SimGrpcServer, rig_4x4: Rig
) -> None:
    cards = nidaqmx_cards(rig_4x4.daq, grpc_address=four.address, exit_handlers=False)
    assert list(cards) == ["Dev1", "Dev2", "Dev3", "Dev4"]
    assert [d.device for d in cards.values()] == list(cards)
    assert cards["Dev1"].role.is_master and not cards["Dev3"].role.is_master
    assert cards["Dev3"].role.channels == OWN and cards["Dev3"].role.rig_channels[0] == "Dev3/ao0"
    assert len({d.device_key for d in cards.values()}) == 4  # one lock, one state file a card


def test_a_card_naming_ao8_refuses_the_set_by_name_before_any_driver_is_made(
    four: SimGrpcServer, rig_4x4: Rig, tmp_path: Path
) -> None:
    cards = [
        c.model_copy(update={"channels": [*c.channels[:7], "ao8"]}) if c.device == "Dev2" else c
        for c in rig_4x4.daq.cards or []
    ]
    bad = rig_4x4.daq.model_copy(update={"cards": cards})
    calls = dict(four.servicer.calls)
    with pytest.raises(ConfigError) as e:
        nidaqmx_cards(bad, grpc_address=four.address, exit_handlers=False, lock_directory=tmp_path)
    assert e.value.message == (
        "the NI-DAQmx driver (Dev2): daq.cards[Dev2].channels: ao8 not on Dev2: one PCI-6733 has 8 (ao0–ao7)"
    )
    assert dict(four.servicer.calls) == calls and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("lines", [False, True], ids=["master-terminals", "rtsi-lines"])
def test_slaves_started_first_take_the_masters_clock_and_start_and_every_card_starts_on_one_sample(
    four: SimGrpcServer, rig_4x4: Rig, tmp_path: Path, lines: bool
) -> None:
    rig = _rtsi(rig_4x4) if lines else rig_4x4
    cards = _cards(four, rig, tmp_path)
    try:
        _configure(cards)
        master, *slaves = cards.values()
        for s in slaves:
            s.start()
        armed = {s["device"]: s for s in _probe(four)["sessions"] if str(s["name"]).endswith(" ao")}  # type: ignore[attr-defined,index]
        for dev in ("Dev2", "Dev3", "Dev4"):
            assert armed[dev]["state"] == "armed"
            if lines:
                assert armed[dev]["sample_clock_source"] == f"/{dev}/RTSI0"
                assert armed[dev]["start_trigger_source"] == f"/{dev}/RTSI1"
            else:
                assert armed[dev]["sample_clock_source"] == "/Dev1/ao/SampleClock"
                assert armed[dev]["start_trigger_source"] == "/Dev1/ao/StartTrigger"
            assert four.cards[dev].recorded()[1].shape[1] == 0  # nothing played before the master's start
        assert armed["Dev1"]["state"] == "idle" and armed["Dev1"]["start_trigger_source"] is None
        expected_exports = {"SampleClock": "/Dev1/RTSI0", "StartTrigger": "/Dev1/RTSI1"} if lines else {}
        assert armed["Dev1"]["exports"] == expected_exports
        master.start()
        for d in cards.values():
            d.wait(timeout_s=10.0)
            assert d.samples_generated() == N
        starts = {dev: e["start_sample"] for dev, e in _probe(four)["devices"].items()}  # type: ignore[attr-defined]
        assert len(set(starts.values())) == 1 and None not in starts.values(), starts
        for i, dev in enumerate(cards):
            times, played = four.cards[dev].recorded(OWN)
            np.testing.assert_array_equal(played, _volts(1.0 + i))
            np.testing.assert_array_equal(times, four.cards["Dev1"].recorded(OWN)[0])
            assert four.cards[dev].all_zero()
    finally:
        for d in cards.values():
            d.close()


def test_a_slave_started_after_the_master_times_out_and_its_card_is_zeroed(
    four: SimGrpcServer, rig_4x4: Rig, tmp_path: Path
) -> None:
    cards = _cards(four, rig_4x4, tmp_path)
    try:
        _configure(cards)
        master, late = cards["Dev1"], cards["Dev2"]
        master.start()
        master.wait(timeout_s=10.0)
        late.start()
        four.cards["Dev2"].write_on_demand(("ao5",), np.array([3.0]))  # a level the late card must not keep
        with pytest.raises(DaqTimeout) as e:
            late.wait(timeout_s=0.5)
        assert e.value.daqmx_code == -200560
        assert late.state is GenerationState.IDLE  # the failure path aborted it and wrote 0 V
        assert four.cards["Dev2"].recorded()[1].shape[1] == 0 and four.cards["Dev2"].all_zero()
        assert _probe(four)["devices"]["Dev2"]["start_sample"] is None  # type: ignore[index]
    finally:
        for d in cards.values():
            d.close()


# ---- the card set of NI drivers ------------------------------------------------------------------


def _card_set(srv: SimGrpcServer, rig: Rig, tmp_path: Path) -> CardSet:
    drivers = nidaqmx_cards(
        rig.daq, grpc_address=srv.address, exit_handlers=False, rig_name=rig.name, lock_directory=tmp_path
    )
    return CardSet(rig.daq, lambda role: drivers[role.device])


def _rig_block(rig: Rig) -> np.ndarray:
    """Each rig channel its own level (row i: 0.01 × (i + 1) V), last sample 0 V."""
    v = np.repeat(0.01 * (1 + np.arange(len(rig.daq.channels)))[:, None], N, axis=1)
    v[:, -1] = 0.0
    return v


def _ao_sessions(srv: SimGrpcServer) -> dict[str, dict[str, object]]:
    return {str(s["device"]): s for s in _probe(srv)["sessions"] if str(s["name"]).endswith(" ao")}  # type: ignore[attr-defined]


def test_a_card_set_of_ni_drivers_starts_the_slaves_first_and_every_card_on_one_sample(
    four: SimGrpcServer, rig_4x4: Rig, tmp_path: Path
) -> None:
    cards = _card_set(four, rig_4x4, tmp_path)
    cards.open()
    try:
        block = _rig_block(rig_4x4)
        cards.configure(Timing(tuple(rig_4x4.daq.channels), RATE, N))
        cards.write(block)
        cards.start()
        cards.wait(timeout_s=10.0)
        order = {dev: s["start_order"] for dev, s in _ao_sessions(four).items()}
        assert max(order["Dev2"], order["Dev3"], order["Dev4"]) < order["Dev1"]  # type: ignore[type-var]
        starts = {dev: e["start_sample"] for dev, e in _probe(four)["devices"].items()}  # type: ignore[attr-defined]
        assert len(set(starts.values())) == 1 and None not in starts.values(), starts
        for dev in ("Dev1", "Dev2", "Dev3", "Dev4"):
            rows = [i for i, ch in enumerate(rig_4x4.daq.channels) if ch.startswith(f"{dev}/")]
            np.testing.assert_array_equal(four.cards[dev].recorded(OWN)[1], block[rows])
    finally:
        cards.close()
    assert all(c.all_zero() for c in four.cards.values())


def test_a_card_set_refuses_to_start_the_master_when_a_slave_is_not_armed_before_anything_plays(
    four: SimGrpcServer, rig_4x4: Rig, tmp_path: Path
) -> None:
    cards = _card_set(four, rig_4x4, tmp_path)
    cards.open()
    try:
        cards.configure(Timing(tuple(rig_4x4.daq.channels), RATE, N))
        cards.write(_rig_block(rig_4x4))
        release = threading.Event()
        entered = four.faults.hold_rpc("StartTask", release, after=2)  # Dev4's, the last slave's
        errors: list[BaseException] = []

        def start() -> None:
            try:
                cards.start()
            except BaseException as e:  # handed to the test
                errors.append(e)

        th = threading.Thread(target=start, daemon=True)
        th.start()
        assert entered.wait(5.0)
        cards.card("Dev2").driver.abort()  # Dev2 was armed; now it is not
        release.set()
        th.join(10.0)
        assert not th.is_alive() and len(errors) == 1
        err = errors[0]
        assert isinstance(err, DaqError) and err.code == "daq.start_order"
        assert "Dev2 (idle) not armed" in err.message and "nothing was played" in err.message
        assert _ao_sessions(four)["Dev1"]["start_order"] is None  # the master was never started
        for sim in four.cards.values():
            assert sim.recorded()[1].shape[1] == 0 and sim.all_zero()
    finally:
        cards.close()


@pytest.mark.slow
def test_doctor_checks_every_card_and_arms_one_watchdog_for_them_all(four: SimGrpcServer, rig_4x4: Rig) -> None:
    out = io.StringIO()
    assert run_doctor(rig_4x4, four.address, out) == 0, out.getvalue()
    lines = out.getvalue().splitlines()
    assert all(line.startswith("ok") for line in lines)
    for dev in ("Dev1", "Dev2", "Dev3", "Dev4"):
        assert f"ok    device             {dev} present" in lines
        assert any(
            line.startswith("ok    self-test") and line.endswith(f"of {dev}; task state: done") for line in lines
        )
    assert "armed on Dev1's, Dev2's, Dev3's, Dev4's sessions" in lines[-1]
    assert all(c.all_zero() for c in four.cards.values())


# ---- one owner of every card -----------------------------------------------------------------------


def _free(srv: SimGrpcServer, tmp_path: Path, device: str) -> bool:
    """Whether ``device``'s lock can be taken now (then given back at once)."""
    lock = DeviceLock(card_key(device, srv.address), tmp_path)
    try:
        lock.acquire(Owner.new(program="probe", rig="test"))
    except CardInUse:
        return False
    lock.release()
    return True


def test_every_cards_lock_is_taken_together_or_none_naming_the_card_held_elsewhere(
    four: SimGrpcServer, rig_4x4: Rig, tmp_path: Path
) -> None:
    other = DeviceLock(card_key("Dev3", four.address), tmp_path)
    other.acquire(Owner.new(program="daqctl serve", rig="another-rig"))
    try:
        calls = dict(four.servicer.calls)
        cards = _card_set(four, rig_4x4, tmp_path)
        with pytest.raises(CardInUse) as e:
            cards.open()
        assert e.value.message.startswith("card Dev3 is in use by daqctl serve on ")
        assert "(rig another-rig, pid" in e.value.message
        assert e.value.message.endswith("none of the rig's cards (Dev1, Dev2, Dev3, Dev4) was taken")
        assert dict(four.servicer.calls) == calls  # refused before any card was reached
        assert [_free(four, tmp_path, d) for d in ("Dev1", "Dev2", "Dev4")] == [True] * 3
    finally:
        other.release()
    cards.open()  # once Dev3 is free, the set opens whole
    assert [_free(four, tmp_path, d) for d in ("Dev1", "Dev2", "Dev3", "Dev4")] == [False] * 4
    cards.close()
    assert [_free(four, tmp_path, d) for d in ("Dev1", "Dev2", "Dev3", "Dev4")] == [True] * 4


def test_a_set_that_fails_to_open_part_way_gives_back_the_locks_its_other_cards_never_claimed(
    four: SimGrpcServer, rig_4x4: Rig, tmp_path: Path
) -> None:
    drivers = nidaqmx_cards(rig_4x4.daq, grpc_address=four.address, exit_handlers=False, lock_directory=tmp_path)
    drivers["Dev1"].open()  # takes every card's lock
    assert [_free(four, tmp_path, d) for d in ("Dev2", "Dev3", "Dev4")] == [False] * 3
    four.faults.inject_error("GetDeviceAttributeString", -201003)  # Dev2's product type: the device is gone
    with pytest.raises(DeviceLost):
        drivers["Dev2"].open()
    assert [_free(four, tmp_path, d) for d in ("Dev2", "Dev3", "Dev4")] == [True] * 3
    drivers["Dev1"].close()
    assert _free(four, tmp_path, "Dev1")

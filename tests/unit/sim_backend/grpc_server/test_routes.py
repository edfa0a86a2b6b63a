"""One simulated device server for the four cards of daa-4x4: each its own card, the RTSI cable between them.

Raw ``nidaqmx`` clients through nidaqmx's own gRPC interpreter: a slave task names the master's
terminals (or an RTSI line the master exports to), is started first and waits, armed; the
master's start starts every card on the same sample. A slave started after the master misses
the edge and its wait times out with DAQmx's error; a route DAQmx cannot make is refused with its
routing error, and nothing is reserved.
"""

from __future__ import annotations

from collections.abc import Iterator

import grpc
import nidaqmx
import nidaqmx.errors
import numpy as np
import pytest
import session_pb2
import session_pb2_grpc
from nidaqmx.constants import AcquisitionType, Edge, RegenerationMode, Signal, TaskMode
from nidaqmx.stream_writers import AnalogMultiChannelWriter

from daqctl.rig.config import Rig
from daqctl.sim_backend.grpc_server import SimGrpcServer, start_server
from daqctl.sim_backend.grpc_server.probe import read_probe

N = 400
RATE = 10_000.0
DEVICES = ("Dev1", "Dev2", "Dev3", "Dev4")


@pytest.fixture(scope="module")
def four(rig_4x4: Rig) -> Iterator[SimGrpcServer]:
    """Virtual time, the four cards of daa-4x4 on one cable, Dev4 left off it for one test below."""
    srv = start_server(rig_4x4, physics=False, rtsi_cable=("Dev1", "Dev2", "Dev3"))
    yield srv
    srv.stop()


@pytest.fixture
def channel(four: SimGrpcServer) -> Iterator[grpc.Channel]:
    four.faults.clear()
    for card in four.cards.values():
        card.clear_recording()
    with grpc.insecure_channel(four.address) as ch:
        yield ch
        # every test clears what it made; what it leaves (a failed one) goes with the server's reset
        session_pb2_grpc.SessionUtilitiesStub(ch).ResetServer(session_pb2.ResetServerRequest(), timeout=5)


def _task(ch: grpc.Channel, name: str) -> nidaqmx.Task:
    return nidaqmx.Task(name, grpc_options=nidaqmx.GrpcSessionOptions(ch, name))


def _card_task(
    ch: grpc.Channel,
    dev: str,
    level: float,
    *,
    clock: str = "",
    trigger: str | None = None,
    exports: dict[Signal, str] | None = None,
) -> nidaqmx.Task:
    """A 2-channel finite generation on ``dev`` at ``level`` (last sample 0 V), written, not started."""
    t = _task(ch, f"card {dev}")
    t.ao_channels.add_ao_voltage_chan(f"{dev}/ao0:1")
    t.timing.cfg_samp_clk_timing(RATE, source=clock, sample_mode=AcquisitionType.FINITE, samps_per_chan=N)
    if trigger is not None:
        t.triggers.start_trigger.cfg_dig_edge_start_trig(trigger, trigger_edge=Edge.RISING)
    for signal, terminal in (exports or {}).items():
        t.export_signals.export_signal(signal, terminal)
    t.out_stream.regen_mode = RegenerationMode.DONT_ALLOW_REGENERATION
    v = np.full((2, N), level)
    v[:, -1] = 0.0
    AnalogMultiChannelWriter(t.out_stream, auto_start=False).write_many_sample(v)
    return t


def _sessions(ch: grpc.Channel) -> dict[str, dict[str, object]]:
    return {s["name"]: s for s in read_probe(ch)["sessions"]}


def test_slaves_started_first_begin_on_the_masters_start_on_the_same_sample(
    four: SimGrpcServer, channel: grpc.Channel
) -> None:
    slaves = [
        _card_task(channel, dev, 1.0 + i, clock="/Dev1/ao/SampleClock", trigger="/Dev1/ao/StartTrigger")
        for i, dev in enumerate(("Dev2", "Dev3"))
    ]
    for s in slaves:
        s.start()
    # Armed: running for DAQmx, nothing played, the outputs where they were.
    before = _sessions(channel)
    assert [before[f"card {d}"]["state"] for d in ("Dev2", "Dev3")] == ["armed", "armed"]
    assert [s.is_task_done() for s in slaves] == [False, False]
    assert four.cards["Dev2"].recorded()[1].shape[1] == 0 and four.cards["Dev2"].all_zero()
    # The server saw the routes the client asked for, through nidaqmx's own requests.
    assert before["card Dev2"]["sample_clock_source"] == "/Dev1/ao/SampleClock"
    assert before["card Dev2"]["start_trigger_source"] == "/Dev1/ao/StartTrigger"
    # Another card played on the clock meanwhile (any start on Dev1 would be the slaves' edge):
    # the master's start is not at sample 0.
    warm = _card_task(channel, "Dev4", 0.5)
    warm.start()
    warm.wait_until_done(timeout=5.0)
    warm.close()
    master = _card_task(channel, "Dev1", 4.0)
    master.start()
    for t in (*slaves, master):
        t.wait_until_done(timeout=5.0)
    starts = {dev: e["start_sample"] for dev, e in read_probe(channel)["devices"].items()}
    assert starts["Dev1"] == N  # after the warm-up's N samples on the shared clock
    assert starts == {"Dev1": N, "Dev2": N, "Dev3": N, "Dev4": 0}
    for dev, level in (("Dev1", 4.0), ("Dev2", 1.0), ("Dev3", 2.0)):
        times, played = four.cards[dev].recorded(("ao0", "ao1"))
        assert played.shape == (2, N) and np.all(played[:, :-1] == level) and np.all(played[:, -1] == 0.0)
        if dev != "Dev1":
            np.testing.assert_array_equal(times, four.cards["Dev1"].recorded(("ao0", "ao1"))[0][-N:])
    for t in (*slaves, master):
        t.close()


def test_a_slave_started_after_the_master_misses_the_edge_and_its_wait_times_out(
    four: SimGrpcServer, channel: grpc.Channel
) -> None:
    master = _card_task(channel, "Dev1", 3.0)
    master.start()
    master.wait_until_done(timeout=5.0)
    late = _card_task(channel, "Dev2", 2.0, clock="/Dev1/ao/SampleClock", trigger="/Dev1/ao/StartTrigger")
    late.start()
    with pytest.raises(nidaqmx.errors.DaqError) as e:
        late.wait_until_done(timeout=0.3)
    assert e.value.error_code == -200560
    assert "Wait Until Done did not indicate that the task was done" in str(e.value)
    assert four.cards["Dev2"].recorded()[1].shape[1] == 0
    assert read_probe(channel)["devices"]["Dev2"]["start_sample"] is None
    # Armed, it holds its card's channels as a running task does; an abort ends the wait.
    other = _task(channel, "other on Dev2")
    other.ao_channels.add_ao_voltage_chan("Dev2/ao0")
    with pytest.raises(nidaqmx.errors.DaqError) as held:
        other.write(0.0, auto_start=True)
    assert held.value.error_code == -50103
    late.control(TaskMode.TASK_ABORT)
    assert late.is_task_done()
    for t in (master, late, other):
        t.close()


def test_through_named_rtsi_lines_the_master_exports_and_the_slaves_read_their_own(
    four: SimGrpcServer, channel: grpc.Channel
) -> None:
    slave = _card_task(channel, "Dev2", 1.5, clock="/Dev2/RTSI0", trigger="/Dev2/RTSI1")
    slave.start()
    master = _card_task(
        channel,
        "Dev1",
        -2.0,
        exports={Signal.SAMPLE_CLOCK: "/Dev1/RTSI0", Signal.START_TRIGGER: "/Dev1/RTSI1"},
    )
    assert _sessions(channel)["card Dev1"]["exports"] == {"SampleClock": "/Dev1/RTSI0", "StartTrigger": "/Dev1/RTSI1"}
    master.start()
    slave.wait_until_done(timeout=5.0)
    master.wait_until_done(timeout=5.0)
    starts = read_probe(channel)["devices"]
    assert starts["Dev1"]["start_sample"] == starts["Dev2"]["start_sample"] is not None
    assert np.all(four.cards["Dev2"].recorded(("ao0", "ao1"))[1][:, :-1] == 1.5)
    slave.close()
    master.close()


def test_a_line_nothing_drives_is_no_error_the_slave_just_waits(four: SimGrpcServer, channel: grpc.Channel) -> None:
    slave = _card_task(channel, "Dev3", 1.0, clock="/Dev3/RTSI0", trigger="/Dev3/RTSI1")
    slave.start()
    master = _card_task(channel, "Dev1", 1.0)  # exports nothing
    master.start()
    master.wait_until_done(timeout=5.0)
    with pytest.raises(nidaqmx.errors.DaqError) as e:
        slave.wait_until_done(timeout=0.2)
    assert e.value.error_code == -200560 and four.cards["Dev3"].recorded()[1].shape[1] == 0
    slave.control(TaskMode.TASK_ABORT)
    slave.close()
    master.close()


@pytest.mark.parametrize(
    ("dev", "clock", "trigger", "code", "text"),
    [
        ("Dev2", "/Dev1/ao/SampleClok", None, -89120, "Source terminal to be routed could not be found"),
        ("Dev2", "/Dev1/ao/SampleClock", "/Dev9/ao/StartTrigger", -89120, "Source: /Dev9/ao/StartTrigger"),
        ("Dev2", "/Dev1/RTSI7", None, -89120, "Source terminal to be routed could not be found"),
        ("Dev4", "/Dev1/ao/SampleClock", "/Dev1/ao/StartTrigger", -89125, "registered a RTSI cable"),
    ],
)
def test_a_route_daqmx_cannot_make_is_refused_at_start_and_reserves_nothing(
    four: SimGrpcServer, channel: grpc.Channel, dev: str, clock: str, trigger: str | None, code: int, text: str
) -> None:
    t = _card_task(channel, dev, 1.0, clock=clock, trigger=trigger)
    with pytest.raises(nidaqmx.errors.DaqError) as e:
        t.start()
    assert e.value.error_code == code and text in str(e.value)
    assert _sessions(channel)[f"card {dev}"]["state"] == "idle"
    free = _task(channel, "free")
    free.ao_channels.add_ao_voltage_chan(f"{dev}/ao0")
    free.write(0.0, auto_start=True)  # nothing holds the channels
    t.close()
    free.close()


def test_an_export_to_a_line_of_another_card_is_refused(four: SimGrpcServer, channel: grpc.Channel) -> None:
    t = _card_task(channel, "Dev1", 1.0, exports={Signal.START_TRIGGER: "/Dev2/RTSI1"})
    with pytest.raises(nidaqmx.errors.DaqError) as e:
        t.start()
    assert e.value.error_code == -89121
    t.close()


def test_one_task_holds_one_cards_channels(four: SimGrpcServer, channel: grpc.Channel) -> None:
    t = _task(channel, "both")
    with pytest.raises(nidaqmx.errors.DaqError) as e:
        t.ao_channels.add_ao_voltage_chan("Dev1/ao0, Dev2/ao0")
    assert e.value.error_code == -200558
    t.close()


def test_every_device_is_listed_and_has_its_own_outputs(four: SimGrpcServer, channel: grpc.Channel) -> None:
    from nidaqmx.system import System

    system = System.remote(nidaqmx.GrpcSessionOptions(channel, ""))
    assert list(system.devices.device_names) == list(DEVICES)
    t = _task(channel, "dev3 only")
    t.ao_channels.add_ao_voltage_chan("Dev3/ao7")
    t.write(2.5, auto_start=True)
    snap = read_probe(channel)
    assert snap["outputs_v"]["Dev3/ao7"] == 2.5
    assert [k for k, v in snap["outputs_v"].items() if v != 0.0] == ["Dev3/ao7"]
    assert four.cards["Dev1"].all_zero()
    t.write(0.0, auto_start=True)
    t.close()


def test_a_line_another_running_task_drives_is_refused_and_the_task_stays_idle(
    four: SimGrpcServer, channel: grpc.Channel
) -> None:
    # A streamed master with only part of its samples written plays them, then waits for more: it runs on.
    first = _task(channel, "first on RTSI0")
    first.ao_channels.add_ao_voltage_chan("Dev1/ao0:1")
    first.timing.cfg_samp_clk_timing(RATE, sample_mode=AcquisitionType.FINITE, samps_per_chan=4 * N)
    first.export_signals.export_signal(Signal.SAMPLE_CLOCK, "/Dev1/RTSI0")
    first.out_stream.regen_mode = RegenerationMode.DONT_ALLOW_REGENERATION
    first.out_stream.output_buf_size = N
    AnalogMultiChannelWriter(first.out_stream, auto_start=False).write_many_sample(np.full((2, N), 0.5))
    first.start()
    second = _card_task(channel, "Dev2", 1.0, exports={Signal.SAMPLE_CLOCK: "/Dev2/RTSI0"})  # the same cable line
    with pytest.raises(nidaqmx.errors.DaqError) as e:
        second.start()
    assert e.value.error_code == -89126 and "Task Name: first on RTSI0" in str(e.value)
    assert _sessions(channel)["card Dev2"]["state"] == "idle"
    assert four.cards["Dev2"].recorded()[1].shape[1] == 0
    first.control(TaskMode.TASK_ABORT)
    second.start()  # the line is free once the first task no longer runs; its buffer is still there
    second.wait_until_done(timeout=5.0)
    assert np.all(four.cards["Dev2"].recorded(("ao0", "ao1"))[1][:, :-1] == 1.0)
    first.close()
    second.close()


def test_a_task_on_the_masters_clock_with_no_trigger_starts_on_the_masters_first_edge(
    four: SimGrpcServer, channel: grpc.Channel
) -> None:
    slave = _card_task(channel, "Dev3", 2.0, clock="/Dev1/ao/SampleClock")
    slave.start()
    assert _sessions(channel)["card Dev3"]["state"] == "armed"  # no clock edge yet
    master = _card_task(channel, "Dev1", 1.0)
    master.start()
    for t in (slave, master):
        t.wait_until_done(timeout=5.0)
    devices = read_probe(channel)["devices"]
    assert devices["Dev3"]["start_sample"] == devices["Dev1"]["start_sample"] is not None
    slave.close()
    master.close()

"""The simulated device server is as unkind as NI's server and the card: it zeros nothing by itself.

Raw ``nidaqmx`` clients (no daqctl driver, so nothing zeros on their behalf)
against the server: abort, stop, clear, an underflow, a client that vanishes and
a server shutdown leave the outputs at their last value and the sessions in
place; sessions and reservations follow NI's semantics; a zero can fail.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Iterator
from typing import Any

import grpc
import nidaqmx
import nidaqmx.errors
import numpy as np
import pytest
import session_pb2
import session_pb2_grpc
from nidaqmx.constants import AcquisitionType, RegenerationMode, TaskMode
from nidaqmx.grpc_session_options import SessionInitializationBehavior as Init
from nidaqmx.stream_writers import AnalogMultiChannelWriter

from daqctl.errors import ConfigError
from daqctl.rig.config import Rig
from daqctl.sim_backend.grpc_server import SimGrpcServer, start_server
from daqctl.sim_backend.grpc_server.model import SessionRepository
from daqctl.sim_backend.grpc_server.probe import read_probe
from daqctl.sim_backend.simdaq import Fault


@pytest.fixture(scope="module")
def rt(rig_2x2: Rig) -> Iterator[SimGrpcServer]:
    """A real-time server (the card plays at wall-clock pace) shared by the module."""
    srv = start_server(rig_2x2, speed=1.0, physics=False)
    yield srv
    srv.stop()


@pytest.fixture
def channel(rt: SimGrpcServer) -> Iterator[grpc.Channel]:
    rt.faults.clear()
    rt.card.clear_recording()
    with grpc.insecure_channel(rt.address) as ch:
        yield ch
    # every test clears what it made: the server keeps sessions nobody clears
    stub = session_pb2_grpc.SessionUtilitiesStub(grpc.insecure_channel(rt.address))
    stub.ResetServer(session_pb2.ResetServerRequest(), timeout=5)


def _task(ch: grpc.Channel, name: str, init: Init = Init.AUTO) -> nidaqmx.Task:
    return nidaqmx.Task(name, grpc_options=nidaqmx.GrpcSessionOptions(ch, name, initialization_behavior=init))


def _playing(
    ch: grpc.Channel, name: str, level: float, n: int, *, buffer: int | None = None, chans: str = "ao0:1"
) -> nidaqmx.Task:
    """A started 2-channel generation at ``level`` (last sample 0 V unless streamed), ``n`` samples at 10 kS/s."""
    t = _task(ch, name)
    t.ao_channels.add_ao_voltage_chan(f"Dev1/{chans}")
    t.timing.cfg_samp_clk_timing(10_000.0, sample_mode=AcquisitionType.FINITE, samps_per_chan=n)
    t.out_stream.regen_mode = RegenerationMode.DONT_ALLOW_REGENERATION
    first = n if buffer is None else buffer
    if buffer is not None:
        t.out_stream.output_buf_size = buffer
    v = np.full((2, first), level)
    if first == n:
        v[:, -1] = 0.0
    AnalogMultiChannelWriter(t.out_stream, auto_start=False).write_many_sample(v)
    t.start()
    return t


def _until(cond: object, timeout_s: float = 5.0) -> bool:
    assert callable(cond)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.01)
    return bool(cond())


@pytest.mark.parametrize("how", ["abort", "stop", "clear"])
def test_abort_stop_and_clear_leave_the_outputs_at_their_last_value(
    rt: SimGrpcServer, channel: grpc.Channel, how: str
) -> None:
    t = _playing(channel, "holder", 2.5, 50_000)
    assert _until(lambda: rt.card.output_levels()["ao0"] == 2.5)
    zeros = rt.card.zero_writes
    if how == "abort":
        t.control(TaskMode.TASK_ABORT)
    elif how == "stop":
        t.stop()
    else:
        t.close()
    time.sleep(0.1)
    assert rt.card.output_levels()["ao0"] == 2.5 and rt.card.output_levels()["ao1"] == 2.5
    assert rt.card.zero_writes == zeros
    names = [s["name"] for s in read_probe(channel)["sessions"]]
    assert names == ([] if how == "clear" else ["holder"])  # only a client's own clear removes a session


def test_an_underflow_leaves_the_last_value_and_the_session(rt: SimGrpcServer, channel: grpc.Channel) -> None:
    """A streamed generation whose writer stops feeding it (a client that died) runs dry mid-pulse."""
    t = _playing(channel, "dry", 3.0, 100_000, buffer=2_000)  # 0.2 s of data for a 10 s generation
    with pytest.raises(nidaqmx.errors.DaqError) as e:
        t.wait_until_done(timeout=5.0)
    assert e.value.error_code == -200290
    assert rt.card.output_levels()["ao0"] == 3.0
    state = read_probe(channel)["sessions"][0]
    assert state["name"] == "dry" and state["state"] == "failed" and state["samples_generated"] == 2_000


def test_a_vanished_client_changes_nothing(rt: SimGrpcServer) -> None:
    ch = grpc.insecure_channel(rt.address)
    _playing(ch, "orphan", 1.5, 3_000)  # 0.3 s, fully written: it plays to its end, 0 V last
    ch2 = grpc.insecure_channel(rt.address)
    _playing(ch2, "orphan-stream", 4.0, 100_000, buffer=3_000, chans="ao2:3")  # runs dry at 0.3 s
    ch.close()
    ch2.close()  # both clients gone mid-generation; no watchdog steps in
    with grpc.insecure_channel(rt.address) as probe:
        assert _until(lambda: all(s["state"] != "running" for s in read_probe(probe)["sessions"]))
        snap = read_probe(probe)
        assert {s["name"]: s["state"] for s in snap["sessions"]} == {"orphan": "done", "orphan-stream": "failed"}
        assert snap["outputs_v"]["ao0"] == 0.0  # the finite buffer's own last sample
        assert snap["outputs_v"]["ao2"] == snap["outputs_v"]["ao3"] == 4.0  # mid-pulse, held
        session_pb2_grpc.SessionUtilitiesStub(probe).ResetServer(session_pb2.ResetServerRequest(), timeout=5)


def test_only_a_clients_own_write_zeros_and_a_zero_can_fail(rt: SimGrpcServer, channel: grpc.Channel) -> None:
    t = _playing(channel, "level", 2.0, 50_000)
    assert _until(lambda: rt.card.output_levels()["ao0"] == 2.0)
    t.control(TaskMode.TASK_ABORT)
    zero = _task(channel, "zero")
    zero.ao_channels.add_ao_voltage_chan("Dev1/ao0:7")
    w = AnalogMultiChannelWriter(zero.out_stream, auto_start=True)
    rt.faults.fail_zero_writes(1)
    with pytest.raises(nidaqmx.errors.DaqError) as e:
        w.write_one_sample(np.zeros(8))
    assert e.value.error_code == -201003
    assert rt.card.output_levels()["ao0"] == 2.0  # the failed zero changed nothing
    w.write_one_sample(np.zeros(8))
    assert rt.card.all_zero()


def test_a_lost_device_fails_zeros_until_it_is_back(rt: SimGrpcServer, channel: grpc.Channel) -> None:
    zero = _task(channel, "zero")
    zero.ao_channels.add_ao_voltage_chan("Dev1/ao0:7")
    rt.faults.arm(Fault.DEVICE_LOST, at_sample=1_000, persist=True)
    t = _playing(channel, "lost", 1.0, 20_000)
    with pytest.raises(nidaqmx.errors.DaqError) as e:
        t.wait_until_done(timeout=5.0)
    assert e.value.error_code == -201003
    with pytest.raises(nidaqmx.errors.DaqError):
        AnalogMultiChannelWriter(zero.out_stream, auto_start=True).write_one_sample(np.zeros(8))
    assert rt.card.output_levels()["ao0"] == 1.0
    rt.faults.restore_device()
    with pytest.raises(nidaqmx.errors.DaqError) as e:  # the failed task is not stopped: it holds ao0:1
        AnalogMultiChannelWriter(zero.out_stream, auto_start=True).write_one_sample(np.zeros(8))
    assert e.value.error_code == -50103
    t.stop()
    AnalogMultiChannelWriter(zero.out_stream, auto_start=True).write_one_sample(np.zeros(8))
    assert rt.card.all_zero()


def test_sessions_follow_nis_initialization_behavior(rt: SimGrpcServer, channel: grpc.Channel) -> None:
    first = _task(channel, "mine", Init.INITIALIZE_SERVER_SESSION)
    with pytest.raises(nidaqmx.errors.RpcError) as e:
        _task(channel, "mine", Init.INITIALIZE_SERVER_SESSION)
    assert e.value.rpc_code == grpc.StatusCode.ALREADY_EXISTS
    assert "Cannot initialize 'mine' when a session already exists." in str(e.value)
    with pytest.raises(nidaqmx.errors.RpcError) as e:
        _task(channel, "nobody", Init.ATTACH_TO_SERVER_SESSION)
    assert e.value.rpc_code == grpc.StatusCode.FAILED_PRECONDITION
    attached = _task(channel, "mine", Init.ATTACH_TO_SERVER_SESSION)
    assert attached.name == first.name == "mine"


def test_reservations_follow_nis_session_utilities(rt: SimGrpcServer, channel: grpc.Channel) -> None:
    stub = session_pb2_grpc.SessionUtilitiesStub(channel)

    def reserve(client: str, timeout: float = 2.0) -> None:
        stub.Reserve(session_pb2.ReserveRequest(reservation_id="card", client_id=client), timeout=timeout)

    reserve("a")
    with pytest.raises(grpc.RpcError) as e:
        reserve("a")
    assert e.value.code() == grpc.StatusCode.FAILED_PRECONDITION  # already this client's
    with pytest.raises(grpc.RpcError) as e:
        reserve("b", timeout=0.3)  # blocks while "a" holds it, until the deadline
    assert e.value.code() == grpc.StatusCode.DEADLINE_EXCEEDED
    not_holder = stub.Unreserve(session_pb2.UnreserveRequest(reservation_id="card", client_id="b"), timeout=2)
    assert not not_holder.is_unreserved
    got: list[bool] = []
    waiter = threading.Thread(target=lambda: (reserve("b", timeout=5.0), got.append(True)))
    waiter.start()
    time.sleep(0.2)
    assert stub.Unreserve(session_pb2.UnreserveRequest(reservation_id="card", client_id="a"), timeout=2).is_unreserved
    waiter.join(5)
    assert got == [True]
    held = stub.IsReservedByClient(session_pb2.IsReservedByClientRequest(reservation_id="card", client_id="b"))
    assert held.is_reserved
    assert read_probe(channel)["reservations"] == {"card": "b"}


def test_a_rate_the_timebase_cannot_make_is_coerced_as_daqmx_does(rt: SimGrpcServer, channel: grpc.Channel) -> None:
    t = _task(channel, "coerced")
    t.ao_channels.add_ao_voltage_chan("Dev1/ao0:1")
    t.timing.cfg_samp_clk_timing(300_000.0, sample_mode=AcquisitionType.FINITE, samps_per_chan=100)
    assert t.timing.samp_clk_rate == pytest.approx(20e6 / 67, rel=1e-12)  # 298.5 kHz, not 300 kHz
    t.timing.cfg_samp_clk_timing(100_000.0, sample_mode=AcquisitionType.FINITE, samps_per_chan=100)
    assert t.timing.samp_clk_rate == 100_000.0


def test_a_finished_finite_task_keeps_its_channels_reserved_until_it_is_stopped(
    rt: SimGrpcServer, channel: grpc.Channel
) -> None:
    """As DAQmx: a finite task that played its last sample stays in the running state until stopped."""
    t = _playing(channel, "finished", 1.0, 1_000)  # 0.1 s, ending at 0 V
    t.wait_until_done(timeout=5.0)
    zero = _task(channel, "zero")
    zero.ao_channels.add_ao_voltage_chan("Dev1/ao0:7")
    w = AnalogMultiChannelWriter(zero.out_stream, auto_start=True)
    with pytest.raises(nidaqmx.errors.DaqError) as e:
        w.write_one_sample(np.full(8, 0.5))
    assert e.value.error_code == -50103 and "finished but not stopped" in str(e.value)
    t.stop()
    w.write_one_sample(np.full(8, 0.5))
    assert rt.card.output_levels()["ao0"] == 0.5


def _reserve_calls_in_the_server() -> int:
    """Threads of this process inside the simulated server's ``SessionRepository.reserve``."""
    code = SessionRepository.reserve.__code__
    count = 0
    for frame in sys._current_frames().values():
        f: Any = frame
        while f is not None and f.f_code is not code:
            f = f.f_back
        count += f is not None
    return count


def test_a_reserve_whose_client_gave_up_waits_on_the_server_until_the_holder_unreserves(
    rt: SimGrpcServer, channel: grpc.Channel
) -> None:
    """NI's semaphore wait does not look at the call: the server keeps it until the reservation is free."""
    stub = session_pb2_grpc.SessionUtilitiesStub(channel)
    stub.Reserve(session_pb2.ReserveRequest(reservation_id="card", client_id="a"), timeout=2.0)
    with pytest.raises(grpc.RpcError) as e:
        stub.Reserve(session_pb2.ReserveRequest(reservation_id="card", client_id="b"), timeout=0.2)
    assert e.value.code() == grpc.StatusCode.DEADLINE_EXCEEDED
    time.sleep(0.5)
    assert _reserve_calls_in_the_server() == 1  # its client is gone; the server still waits for "a"
    assert stub.Unreserve(session_pb2.UnreserveRequest(reservation_id="card", client_id="a"), timeout=2).is_unreserved
    assert _until(lambda: _reserve_calls_in_the_server() == 0, 5.0)
    assert read_probe(channel)["reservations"] == {}  # answered CANCELLED: "b" did not take it


def test_probe_reports_outputs_and_sessions(rt: SimGrpcServer, channel: grpc.Channel) -> None:
    t = _playing(channel, "probed", -1.25, 50_000)
    assert _until(lambda: read_probe(channel)["outputs_v"]["ao1"] == -1.25)
    snap = read_probe(channel)
    assert set(snap["outputs_v"]) == {f"ao{i}" for i in range(8)}
    assert snap["sessions"][0]["name"] == "probed" and snap["sessions"][0]["state"] == "running"
    t.control(TaskMode.TASK_ABORT)


def test_a_card_naming_a_channel_past_ao7_is_refused_by_name_before_the_server_listens(rig_4x4: Rig) -> None:
    """The server answers for every card of the rig, each a PCI-6733 of eight channels: each is judged on its own."""
    cards = [
        c.model_copy(update={"channels": [*c.channels[:7], "ao8"]}) if c.device == "Dev3" else c
        for c in rig_4x4.daq.cards or []
    ]
    bad = rig_4x4.model_copy(update={"daq": rig_4x4.daq.model_copy(update={"cards": cards})})
    with pytest.raises(ConfigError) as e:
        start_server(bad, physics=False)
    assert e.value.message == (
        "the simulated NI device server (Dev3): daq.cards[Dev3].channels: ao8 not on Dev3: one PCI-6733 has 8 (ao0–ao7)"
    )

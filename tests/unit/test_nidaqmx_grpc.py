"""The real ``nidaqmx`` client over a real gRPC channel on 127.0.0.1, against the simulated device server.

Nothing here mocks nidaqmx: the driver and raw ``nidaqmx.Task`` objects talk NI's
protocol to :mod:`daqctl.sim_backend.grpc_server`, whose SimDaq records every
sample that arrives.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import grpc
import nidaqmx
import nidaqmx.errors
import numpy as np
import pytest
from nidaqmx.constants import AcquisitionType, RegenerationMode
from nidaqmx.stream_writers import AnalogMultiChannelWriter

from daqctl.compiler import compile_sequence
from daqctl.config import Rig, load_rig
from daqctl.doctor import run_doctor
from daqctl.drivers.base import GenerationAborted, GenerationState, Timing
from daqctl.drivers.nidaqmx_driver import NidaqmxDriver, max_samples_per_write, padded_channels
from daqctl.errors import DaqError, DaqTimeout, DeviceLost
from daqctl.sequence import parse_sequence
from daqctl.sim_backend.grpc_server import IMPLEMENTED_RPCS, SimGrpcServer, start_server
from daqctl.sim_backend.simdaq import Fault

ROOT = Path(__file__).resolve().parents[2]
RIG = ROOT / "deploy" / "rigs" / "daa-2x2.toml"
LSB = 20.0 / 2**16


@pytest.fixture(scope="module")
def rig() -> Rig:
    return load_rig(RIG)


@pytest.fixture
def server(rig: Rig) -> Iterator[SimGrpcServer]:
    srv = start_server(rig)
    yield srv
    srv.stop()


@pytest.fixture
def rt_server(rig: Rig) -> Iterator[SimGrpcServer]:
    """Real-time server: the simulated card plays at wall-clock pace."""
    srv = start_server(rig, speed=1.0, orphan_timeout_s=3.0)
    yield srv
    srv.stop()


def _driver(srv: SimGrpcServer, rig: Rig, **kw: object) -> NidaqmxDriver:
    d = NidaqmxDriver(rig.daq, grpc_address=srv.address, exit_handlers=False, **kw)  # type: ignore[arg-type]
    d.open()
    return d


def _random_volts(n_channels: int, n: int, seed: int = 0) -> np.ndarray:
    """Quantised random volts ending at 0 V (what the compiler would hand the driver)."""
    rng = np.random.default_rng(seed)
    v = np.rint(rng.uniform(-9.5, 9.5, (n_channels, n)) / LSB) * LSB
    v[:, -1] = 0.0
    return v


def _wait_until(cond: object, timeout_s: float) -> bool:
    assert callable(cond)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return bool(cond())


# ---- samples arrive as compiled ----------------------------------------------------------


def test_finite_compiled_sequence_arrives_sample_for_sample(server: SimGrpcServer, rig: Rig) -> None:
    seq = parse_sequence(json.loads((ROOT / "examples" / "sequences" / "steps-2x2.json").read_text()))
    compiled = compile_sequence(rig, seq)
    d = _driver(server, rig)
    try:
        timing = Timing(compiled.channels, compiled.sample_rate_hz, compiled.samples_per_channel)
        d.configure(timing)
        for chunk in compiled.chunks():
            d.write(chunk.volts)
        d.start()
        d.wait(timeout_s=timing.duration_s + 5.0)
        _, played = server.simdaq.recorded(compiled.channels)
        np.testing.assert_array_equal(played, compiled.volts())
        assert server.simdaq.all_zero()
        assert d.samples_generated() == compiled.samples_per_channel
    finally:
        d.close()
    used = set(server.servicer.calls)
    assert used <= set(IMPLEMENTED_RPCS)
    # The RPCs a finite AO session of the driver makes (confirmed with the real client).
    assert {
        "CreateTask",
        "CreateAOVoltageChan",
        "CfgSampClkTiming",
        "SetWriteAttributeInt32",
        "SetBufferAttributeUInt32",
        "WriteAnalogF64",
        "StartTask",
        "WaitUntilTaskDone",
        "TaskControl",
        "ClearTask",
        "GetDeviceAttributeString",
    } <= used


def test_streamed_write_over_4_mib_is_split_by_the_driver(server: SimGrpcServer, rig: Rig) -> None:
    n = 600_000
    volts = _random_volts(8, n, seed=1)
    d = _driver(server, rig)
    try:
        d.configure(Timing(tuple(rig.daq.channels), 100_000.0, n, streamed=True))
        first = 250_000  # 8 x 250k doubles = 16 MB in one driver write: four times gRPC's limit
        assert first * 8 * 8 > 4 * 1024 * 1024
        d.write(volts[:, :first].copy())
        per_rpc = max_samples_per_write(8)
        assert d.write_calls == math.ceil(first / per_rpc)
        d.start()
        for a in range(first, n, 100_000):
            d.write(volts[:, a : a + 100_000].copy())
        d.wait(timeout_s=30.0)
        _, played = server.simdaq.recorded(tuple(rig.daq.channels))
        np.testing.assert_array_equal(played, volts)
        assert server.simdaq.all_zero()
    finally:
        d.close()


def test_an_unsplit_write_over_4_mib_is_refused_by_the_server(server: SimGrpcServer) -> None:
    """Why the driver splits: the raw client sends one message, gRPC refuses it."""
    n = 70_000  # 8 x 70k doubles = 4.48 MB
    with grpc.insecure_channel(server.address) as channel:
        task = nidaqmx.Task("raw", grpc_options=nidaqmx.GrpcSessionOptions(channel, "raw"))
        try:
            task.ao_channels.add_ao_voltage_chan("Dev1/ao0:7", min_val=-10.0, max_val=10.0)
            task.timing.cfg_samp_clk_timing(100_000.0, sample_mode=AcquisitionType.FINITE, samps_per_chan=n)
            task.out_stream.regen_mode = RegenerationMode.DONT_ALLOW_REGENERATION
            with pytest.raises(nidaqmx.errors.RpcError) as e:
                AnalogMultiChannelWriter(task.out_stream, auto_start=False).write_many_sample(_random_volts(8, n))
            assert e.value.rpc_code == grpc.StatusCode.RESOURCE_EXHAUSTED
        finally:
            task.close()


def test_realtime_wait_takes_the_generation_time(rt_server: SimGrpcServer, rig: Rig) -> None:
    d = _driver(rt_server, rig)
    try:
        n = 30_000  # 0.3 s at 100 kS/s
        d.configure(Timing(tuple(rig.daq.channels), 100_000.0, n))
        d.write(_random_volts(8, n))
        t0 = time.monotonic()
        d.start()
        d.wait(timeout_s=5.0)
        assert time.monotonic() - t0 >= 0.28
        assert rt_server.simdaq.all_zero()
    finally:
        d.close()


# ---- even channel count ---------------------------------------------------------------------


def test_odd_channel_count_is_padded_with_an_idle_zero_channel(server: SimGrpcServer, rig: Rig) -> None:
    chans = ("ao0", "ao2", "ao5")
    assert padded_channels(chans, tuple(f"ao{i}" for i in range(8))) == ("ao0", "ao2", "ao5", "ao1")
    n = 1_001  # odd: 3 x 1001 is odd, which the PCI-6733 refuses
    volts = _random_volts(3, n, seed=2)
    d = _driver(server, rig)
    try:
        d.configure(Timing(chans, 100_000.0, n))
        assert d.task_channels == ("ao0", "ao2", "ao5", "ao1")
        d.write(volts)
        d.start()
        d.wait(timeout_s=5.0)
        _, played = server.simdaq.recorded(d.task_channels)
        np.testing.assert_array_equal(played[:3], volts)
        assert not played[3].any()
    finally:
        d.close()


def test_raw_odd_total_write_is_refused_like_the_card(server: SimGrpcServer) -> None:
    with grpc.insecure_channel(server.address) as channel:
        task = nidaqmx.Task("odd", grpc_options=nidaqmx.GrpcSessionOptions(channel, "odd"))
        try:
            task.ao_channels.add_ao_voltage_chan("Dev1/ao0:2")
            task.timing.cfg_samp_clk_timing(1000.0, sample_mode=AcquisitionType.FINITE, samps_per_chan=5)
            with pytest.raises(nidaqmx.errors.DaqError) as e:
                AnalogMultiChannelWriter(task.out_stream).write_many_sample(np.zeros((3, 5)))
            assert e.value.error_code == -200692
        finally:
            task.close()


# ---- DAQmx errors become the project's errors, at 0 V -------------------------------------


@pytest.mark.parametrize("rpc", ["WriteAnalogF64", "StartTask", "WaitUntilTaskDone", "CfgSampClkTiming"])
def test_injected_daqmx_error_surfaces_with_its_code_at_0_v(server: SimGrpcServer, rig: Rig, rpc: str) -> None:
    d = _driver(server, rig)
    try:
        zeros_before = server.servicer.zero_writes
        server.servicer.inject_error(rpc, -200018, "injected DAC underflow")
        n = 2_000
        with pytest.raises(DaqError) as e:
            d.configure(Timing(tuple(rig.daq.channels), 100_000.0, n))
            d.write(_random_volts(8, n))
            d.start()
            d.wait(timeout_s=5.0)
        assert e.value.daqmx_code == -200018
        assert "injected DAC underflow" in e.value.message
        assert server.simdaq.all_zero()
        assert server.servicer.zero_writes > zeros_before  # the driver's on-demand zero task wrote 0 V
        assert d.state is GenerationState.IDLE
    finally:
        d.close()


@pytest.mark.parametrize(
    ("fault", "exc", "code"),
    [
        (Fault.DEVICE_LOST, DeviceLost, -201003),
        (Fault.TIMEOUT, DaqTimeout, -200560),
        (Fault.WRITE_ERROR, DaqError, -200018),
    ],
)
def test_simdaq_fault_mid_generation_maps_to_project_exception(
    server: SimGrpcServer, rig: Rig, fault: Fault, exc: type[DaqError], code: int
) -> None:
    d = _driver(server, rig)
    try:
        assert server.servicer.inject_fault(fault, at_sample=500) == code
        n = 2_000
        with pytest.raises(exc) as e:
            d.configure(Timing(tuple(rig.daq.channels), 100_000.0, n))
            d.write(_random_volts(8, n))
            d.start()
            d.wait(timeout_s=5.0)
        assert e.value.daqmx_code == code
        assert server.simdaq.all_zero()
    finally:
        d.close()


def test_converter_fault_has_no_daqmx_code(server: SimGrpcServer) -> None:
    with pytest.raises(ValueError, match="no NI-DAQmx error code"):
        server.servicer.inject_fault(Fault.CONVERTER_FAULT)


def test_unsupported_rpc_is_unimplemented_with_a_clear_message(server: SimGrpcServer, rig: Rig) -> None:
    with grpc.insecure_channel(server.address) as channel:
        dev = nidaqmx.system.Device("Dev1", grpc_options=nidaqmx.GrpcSessionOptions(channel, ""))
        with pytest.raises(nidaqmx.errors.RpcError) as e:
            dev.reset_device()
        assert e.value.rpc_code == grpc.StatusCode.UNIMPLEMENTED
        assert "not supported by the NI gRPC Device Server" in str(e.value)
    # Through the driver, the same becomes a DaqError, never a nidaqmx exception.
    d = _driver(server, rig)
    try:
        with pytest.raises(DaqError) as de, d._daqmx("resetting the device"):
            d._task.timing.cfg_burst_handshaking_timing_export_clock(1e6, "PFI0")
        assert de.value.code == "daq.unsupported"
    finally:
        d.close()


def test_unreachable_server_is_device_lost(rig: Rig) -> None:
    d = NidaqmxDriver(rig.daq, grpc_address="127.0.0.1:9", exit_handlers=False, connect_timeout_s=0.5)
    with pytest.raises(DeviceLost, match="not reachable"):
        d.open()
    assert d.state is GenerationState.CLOSED


def test_abort_from_another_thread_interrupts_the_wait(rt_server: SimGrpcServer, rig: Rig) -> None:
    d = _driver(rt_server, rig)
    try:
        n = 300_000  # 3 s
        volts = np.full((8, n), 2.0)
        volts[:, -1] = 0.0
        d.configure(Timing(tuple(rig.daq.channels), 100_000.0, n))
        d.write(volts)
        d.start()
        timer = threading.Timer(0.3, d.abort)
        timer.start()
        t0 = time.monotonic()
        with pytest.raises(GenerationAborted):
            d.wait(timeout_s=10.0)
        timer.join()
        assert time.monotonic() - t0 < 2.5
        assert rt_server.simdaq.all_zero()
    finally:
        d.close()


# ---- a client that goes away mid-sequence leaves the card at 0 V ----------------------------

_CLIENT = textwrap.dedent(
    """
    import sys, numpy as np
    from daqctl.config import load_rig
    from daqctl.drivers.base import Timing
    from daqctl.drivers.nidaqmx_driver import NidaqmxDriver
    rig = load_rig(sys.argv[1])
    d = NidaqmxDriver(rig.daq, grpc_address=sys.argv[2], session_name="victim")
    d.open()
    streamed = sys.argv[3] == "streamed"
    n = 2_000_000 if streamed else 500_000   # 20 s / 5 s at 100 kS/s
    block = np.full((8, 50_000), 3.0)
    d.configure(Timing(tuple(rig.daq.channels), 100_000.0, n, streamed=streamed))
    written = 0
    while written < (200_000 if streamed else n):
        b = block.copy()
        if written + b.shape[1] == n:
            b[:, -1] = 0.0
        d.write(b)
        written += b.shape[1]
    d.start()
    print("started", flush=True)
    while written < n:
        b = block.copy()
        if written + b.shape[1] == n:
            b[:, -1] = 0.0
        d.write(b)
        written += b.shape[1]
    d.wait(timeout_s=60.0)
    print("finished", flush=True)
    """
)


def _spawn(rig_path: Path, srv: SimGrpcServer, mode: str) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.Popen(
        [sys.executable, "-c", _CLIENT, str(rig_path), srv.address, mode],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    assert p.stdout is not None
    line = p.stdout.readline()  # bounded: the client prints within seconds or dies
    if line.strip() != "started":
        p.kill()
        _, err = p.communicate(timeout=10)
        pytest.fail(f"client did not start: {line!r} {err}")
    return p


@pytest.mark.parametrize("mode", ["finite", "streamed"])
def test_killed_client_mid_sequence_leaves_the_card_at_0_v(rt_server: SimGrpcServer, mode: str) -> None:
    p = _spawn(RIG, rt_server, mode)
    try:
        assert _wait_until(lambda: not rt_server.simdaq.all_zero(), 5.0), "the card never played"
        p.send_signal(signal.SIGKILL)  # no handler, no atexit: only the server can notice
        p.wait(timeout=10)
        assert _wait_until(rt_server.simdaq.all_zero, 8.0)
        times, _ = rt_server.simdaq.recorded()
        assert len(times) < (2_000_000 if mode == "streamed" else 500_000)  # stopped mid-sequence
    finally:
        if p.poll() is None:
            p.kill()
        p.communicate(timeout=10)


def test_sigterm_makes_the_client_zero_then_exit(rt_server: SimGrpcServer) -> None:
    p = _spawn(RIG, rt_server, "finite")
    try:
        assert _wait_until(lambda: not rt_server.simdaq.all_zero(), 5.0)
        zeros_before = rt_server.servicer.zero_writes
        p.send_signal(signal.SIGTERM)
        assert p.wait(timeout=10) == 128 + signal.SIGTERM
        assert rt_server.simdaq.all_zero()
        assert rt_server.servicer.zero_writes > zeros_before  # the client zeroed, not just the server
    finally:
        if p.poll() is None:
            p.kill()
        p.communicate(timeout=10)


def test_closed_client_channel_mid_wait_leaves_the_card_at_0_v(rt_server: SimGrpcServer, rig: Rig) -> None:
    d = _driver(rt_server, rig)
    n = 500_000
    volts = np.full((8, n), 4.0)
    volts[:, -1] = 0.0
    d.configure(Timing(tuple(rig.daq.channels), 100_000.0, n))
    d.write(volts)
    d.start()
    errors: list[BaseException] = []

    def wait() -> None:
        try:
            d.wait(timeout_s=10.0)
        except BaseException as e:
            errors.append(e)

    t = threading.Thread(target=wait)
    t.start()
    assert _wait_until(lambda: not rt_server.simdaq.all_zero(), 5.0)
    d._grpc_channel.close()  # the connection drops while WaitUntilTaskDone is in flight
    t.join(timeout=10)
    assert not t.is_alive()
    assert errors and isinstance(errors[0], DaqError)
    assert _wait_until(rt_server.simdaq.all_zero, 5.0)
    with pytest.raises(DeviceLost, match="channel is closed"):
        d.close()  # it cannot zero any more, and says so
    assert d.state is GenerationState.CLOSED


def test_session_left_by_a_dead_client_is_cleared_on_open(server: SimGrpcServer, rig: Rig) -> None:
    channel = grpc.insecure_channel(server.address)
    leftover = nidaqmx.Task("daqctl", grpc_options=nidaqmx.GrpcSessionOptions(channel, "daqctl"))
    leftover.ao_channels.add_ao_voltage_chan("Dev1/ao0")
    channel.close()  # the client is gone; its session stays on the server
    del leftover
    d = _driver(server, rig)
    try:
        assert d.task_channels == tuple(rig.daq.channels)
        n = 100
        d.configure(Timing(tuple(rig.daq.channels), 100_000.0, n))
        d.write(_random_volts(8, n))
        d.start()
        d.wait(timeout_s=5.0)
    finally:
        d.close()


# ---- doctor ----------------------------------------------------------------------------------


def test_doctor_over_grpc_all_good(server: SimGrpcServer, rig: Rig, capsys: pytest.CaptureFixture[str]) -> None:
    import io

    out = io.StringIO()
    assert run_doctor(rig, server.address, out) == 0
    text = out.getvalue()
    assert "FAIL" not in text
    assert "PCI-6733" in text and "self-test" in text and "Dev1 present" in text


def test_doctor_names_what_is_missing(server: SimGrpcServer, rig: Rig) -> None:
    import io

    out = io.StringIO()
    assert run_doctor(rig, "127.0.0.1:9", out) == 1
    assert "not reachable" in out.getvalue()
    other = rig.model_copy(update={"daq": rig.daq.model_copy(update={"device": "Dev7"})})
    out = io.StringIO()
    assert run_doctor(other, server.address, out) == 1
    assert "Dev7 not found" in out.getvalue()

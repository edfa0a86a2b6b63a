"""The real ``nidaqmx`` client over a real gRPC channel on 127.0.0.1, against the simulated device server.

Nothing here mocks nidaqmx: the driver and raw ``nidaqmx.Task`` objects talk NI's
protocol to :mod:`daqctl.sim_backend.grpc_server`, whose card records every
sample that arrives and never zeros anything by itself. So when a test here
says the outputs are 0 V, the driver is what made them so.
"""

from __future__ import annotations

import io
import json
import logging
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
from typing import Any

import grpc
import nidaqmx
import nidaqmx.errors
import numpy as np
import pytest
from nidaqmx.constants import AcquisitionType, RegenerationMode
from nidaqmx.grpc_session_options import SessionInitializationBehavior as Init
from nidaqmx.stream_writers import AnalogMultiChannelWriter

from daqctl.backends import build_controller
from daqctl.cli.doctor import run_doctor
from daqctl.drivers.base import GenerationAborted, GenerationState, Timing
from daqctl.drivers.nidaqmx.driver import NidaqmxDriver, max_samples_per_write, padded_channels, session_names
from daqctl.drivers.nidaqmx.grpc_link import GrpcLink
from daqctl.drivers.ownership import CardInUse
from daqctl.errors import ConfigError, DaqError, DaqTimeout, DeviceLost
from daqctl.rig.config import Rig
from daqctl.sequences.compiler import compile_sequence
from daqctl.sequences.document import parse_sequence
from daqctl.sim_backend.grpc_server import IMPLEMENTED_RPCS, SimGrpcServer
from daqctl.sim_backend.grpc_server.probe import snapshot
from daqctl.sim_backend.simdaq import Fault
from tests.conftest import wait_until
from tests.proxy import FreezingProxy

ROOT = Path(__file__).resolve().parents[4]
RIG = ROOT / "deploy" / "rigs" / "daa-2x2.toml"
LSB = 20.0 / 2**16
ALL = tuple(f"ao{i}" for i in range(8))


@pytest.fixture(autouse=True)
def _fresh_and_no_leaks(request: pytest.FixtureRequest) -> Iterator[None]:
    """Each test starts with no faults and an empty recording, and must leave no session or reservation behind."""
    servers = [request.getfixturevalue(n) for n in ("server", "rt_server") if n in request.fixturenames]
    for srv in servers:
        srv.faults.clear()
        srv.card.clear_recording()
    yield
    for srv in servers:
        left = [t.name for t in srv.sessions.tasks()], srv.sessions.reservations()
        for t in srv.sessions.reset():
            t.abort()
        assert left == ([], {}), f"left on the server: {left}"


def _driver(srv: SimGrpcServer, rig: Rig, **kw: Any) -> NidaqmxDriver:
    d = NidaqmxDriver(rig.daq, grpc_address=srv.address, exit_handlers=False, rig_name=rig.name, **kw)
    d.open()
    return d


def _random_volts(n_channels: int, n: int, seed: int = 0) -> np.ndarray:
    """Quantised random volts ending at 0 V (what the compiler would hand the driver)."""
    rng = np.random.default_rng(seed)
    v = np.rint(rng.uniform(-9.5, 9.5, (n_channels, n)) / LSB) * LSB
    v[:, -1] = 0.0
    return v


def _level(n: int, volts: float) -> np.ndarray:
    v = np.full((8, n), volts)
    v[:, -1] = 0.0
    return v


def _play_in_thread(d: NidaqmxDriver, volts: np.ndarray, rate: float = 100_000.0) -> tuple[threading.Thread, list[Any]]:
    d.configure(Timing(ALL, rate, volts.shape[1]))
    d.write(volts)
    d.start()
    out: list[Any] = []

    def wait() -> None:
        try:
            d.wait(timeout_s=volts.shape[1] / rate + 10.0)
            out.append("completed")
        except BaseException as e:
            out.append(e)

    t = threading.Thread(target=wait)
    t.start()
    return t, out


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
        _, played = server.card.recorded(compiled.channels)
        np.testing.assert_array_equal(played, compiled.volts())
        assert server.card.all_zero()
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
        "GetWriteAttributeUInt64",
        "TaskControl",
        "ClearTask",
        "GetDeviceAttributeString",
        "SetChanAttributeString",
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
        _, played = server.card.recorded(tuple(rig.daq.channels))
        np.testing.assert_array_equal(played, volts)
        assert server.card.all_zero()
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
        assert rt_server.card.all_zero()
    finally:
        d.close()


def test_a_rate_daqmx_coerces_is_read_back_and_refused_before_anything_plays(server: SimGrpcServer, rig: Rig) -> None:
    d = _driver(server, rig)
    try:
        with pytest.raises(DaqError, match=r"would play 298507\.463 Hz, not the 300000 Hz") as e:
            d.configure(Timing(ALL, 300_000.0, 2_000))
        assert e.value.code == "daq.rate" and d.state is GenerationState.IDLE
        with pytest.raises(DaqError, match="no generation is configured"):
            d.start()
        d.configure(Timing(ALL, 250_000.0, 2_000))  # 20 MHz / 80: made exactly, plays
        d.write(_level(2_000, 1.0))
        d.start()
        d.wait(timeout_s=10.0)
    finally:
        d.close()
    times, _ = server.card.recorded()
    assert len(times) == 2_000 and np.allclose(np.diff(times), 1 / 250_000.0)  # only the exact rate played
    assert server.card.all_zero()


# ---- even channel count ---------------------------------------------------------------------


def test_odd_channel_count_is_padded_with_an_idle_zero_channel(server: SimGrpcServer, rig: Rig) -> None:
    chans = ("ao0", "ao2", "ao5")
    assert padded_channels(chans, ALL) == ("ao0", "ao2", "ao5", "ao1")
    n = 1_001  # odd: 3 x 1001 is odd, which the PCI-6733 refuses
    volts = _random_volts(3, n, seed=2)
    d = _driver(server, rig)
    try:
        d.configure(Timing(chans, 100_000.0, n))
        assert d.task_channels == ("ao0", "ao2", "ao5", "ao1")
        d.write(volts)
        d.start()
        d.wait(timeout_s=5.0)
        _, played = server.card.recorded(d.task_channels)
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


# ---- DAQmx errors become the project's errors, and the driver writes the 0 V -----------------


@pytest.mark.parametrize("rpc", ["WriteAnalogF64", "StartTask", "WaitUntilTaskDone", "CfgSampClkTiming"])
def test_injected_daqmx_error_surfaces_with_its_code_and_the_driver_zeros(
    rt_server: SimGrpcServer, rig: Rig, rpc: str
) -> None:
    d = _driver(rt_server, rig)
    try:
        n = 20_000
        if rpc == "WaitUntilTaskDone":  # mid-generation: the card is generating 3 V when the error comes
            d.configure(Timing(ALL, 100_000.0, n))
            d.write(_level(n, 3.0))
            d.start()
            assert wait_until(lambda: rt_server.card.output_levels()["ao0"] == 3.0, 5.0)
        zeros_before = rt_server.card.zero_writes
        rt_server.faults.inject_error(rpc, -200018, "injected DAC underflow")
        with pytest.raises(DaqError) as e:
            if rpc != "WaitUntilTaskDone":
                d.configure(Timing(ALL, 100_000.0, n))
                d.write(_level(n, 3.0))
                d.start()
            d.wait(timeout_s=5.0)
        assert e.value.daqmx_code == -200018
        assert "injected DAC underflow" in e.value.message
        assert rt_server.card.all_zero()
        assert rt_server.card.zero_writes > zeros_before  # the driver's on-demand zero task wrote 0 V
        assert d.state is GenerationState.IDLE
    finally:
        d.close()


@pytest.mark.parametrize(
    ("fault", "exc", "code"),
    [
        (Fault.DEVICE_LOST, DeviceLost, -201003),
        (Fault.WRITE_ERROR, DaqError, -200018),
    ],
)
def test_card_fault_mid_generation_maps_to_project_exception_and_the_driver_zeros(
    server: SimGrpcServer, rig: Rig, fault: Fault, exc: type[DaqError], code: int
) -> None:
    d = _driver(server, rig)
    try:
        assert server.faults.arm(fault, at_sample=500) == code
        with pytest.raises(exc) as e:
            d.configure(Timing(ALL, 100_000.0, 2_000))
            d.write(_level(2_000, 5.0))
            d.start()
            d.wait(timeout_s=5.0)
        assert e.value.daqmx_code == code
        _, played = server.card.recorded(ALL)
        assert played.shape[1] == 500 and played[0, -1] == 5.0  # the card stopped mid-pulse
        assert server.card.all_zero()  # ... and only the driver's zero brought it down
    finally:
        d.close()


def test_a_stalled_sample_clock_is_a_timeout_and_the_driver_zeros(server: SimGrpcServer, rig: Rig) -> None:
    d = _driver(server, rig)
    try:
        server.faults.arm(Fault.TIMEOUT, at_sample=500)
        d.configure(Timing(ALL, 100_000.0, 2_000))
        d.write(_level(2_000, 5.0))
        d.start()
        with pytest.raises(DaqTimeout) as e:
            d.wait(timeout_s=1.5)  # the card never reaches its end
        assert e.value.daqmx_code == -200560
        assert server.card.all_zero()
    finally:
        d.close()


def test_converter_fault_has_no_daqmx_code(server: SimGrpcServer) -> None:
    with pytest.raises(ValueError, match="no NI-DAQmx error code"):
        server.faults.arm(Fault.CONVERTER_FAULT)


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


def test_a_zero_that_fails_is_reported_never_claimed(
    rt_server: SimGrpcServer, rig: Rig, caplog: pytest.LogCaptureFixture
) -> None:
    d = _driver(rt_server, rig)
    try:
        d.configure(Timing(ALL, 100_000.0, 100_000))
        d.write(_level(100_000, 2.0))
        d.start()
        assert wait_until(lambda: rt_server.card.output_levels()["ao0"] == 2.0, 5.0)
        rt_server.faults.fail_zero_writes(2)
        with pytest.raises(DaqError) as e:
            d.abort()
        assert e.value.daqmx_code == -201003 and "writing 0 V" in e.value.message
        assert rt_server.card.output_levels()["ao0"] == 2.0  # nobody else zeroed it
        with caplog.at_level(logging.ERROR), pytest.raises(DaqError):
            d.configure(Timing(ALL, 100_000.0, 10))
            d.write(np.ones((8, 10)))  # refused (last sample not 0 V): the driver tries to zero, fails
        assert "the outputs are unknown" in caplog.text
    finally:
        rt_server.faults.clear()
        d.close()  # this zero goes through
    assert rt_server.card.all_zero()


# ---- a generation that did not finish is never reported finished ---------------------------


def test_a_session_replaced_under_a_client_is_not_reported_finished(rt_server: SimGrpcServer, rig: Rig) -> None:
    """What a client that ignores the ownership does: it clears the session by name and makes its own.

    The server then answers the owner's ``WaitUntilTaskDone`` with "done" (the new task is idle): only
    the card's own count of samples generated tells the generation was cut short.
    """
    d = _driver(rt_server, rig)
    try:
        n = 200_000  # 2 s
        d.configure(Timing(ALL, 100_000.0, n))
        d.write(_level(n, 2.0))
        d.start()
        assert wait_until(lambda: rt_server.card.output_levels()["ao0"] == 2.0, 5.0)
        assert d.owner is not None
        name = session_names("Dev1", d.owner.id)[0]
        with grpc.insecure_channel(rt_server.address) as ch:
            rogue = nidaqmx.Task(
                name, grpc_options=nidaqmx.GrpcSessionOptions(ch, name, initialization_behavior=Init.AUTO)
            )
            rogue.close()  # clears the owner's session (the card holds 2 V) ...
            again = nidaqmx.Task(name, grpc_options=nidaqmx.GrpcSessionOptions(ch, name))
            again.ao_channels.add_ao_voltage_chan("Dev1/ao0")  # ... and leaves an idle one of that name
        with pytest.raises(DaqError) as e:
            d.wait(timeout_s=10.0)
        assert not isinstance(e.value, GenerationAborted)
        assert e.value.code == "daq.incomplete"
        assert e.value.message.startswith(f"the generation ended after 0 of {n} samples per channel")
    finally:
        d.close()
    assert rt_server.card.all_zero()


def test_a_generation_aborted_by_another_client_fails_it_is_not_a_cancel(
    rt_server: SimGrpcServer, rig: Rig, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    d = _driver(rt_server, rig)
    try:
        n = 300_000
        t, out = _play_in_thread(d, _level(n, 2.0))
        assert wait_until(lambda: rt_server.card.output_levels()["ao0"] == 2.0, 5.0)
        with caplog.at_level(logging.WARNING):
            other = _driver(rt_server, rig, lock_directory=tmp_path, take_over=True)
        assert "--take-over" in caplog.text
        t.join(15)
        assert isinstance(out[0], DaqError) and not isinstance(out[0], GenerationAborted)
        assert out[0].code == "daq.aborted_elsewhere"
        assert rt_server.card.all_zero()  # the new owner zeroed through the old zero session
        other.close()
    finally:
        with pytest.raises(DaqError):
            d.close()  # its sessions are gone: it cannot zero any more, and says so


def test_abort_from_another_thread_interrupts_the_wait(rt_server: SimGrpcServer, rig: Rig) -> None:
    d = _driver(rt_server, rig)
    try:
        t, out = _play_in_thread(d, _level(300_000, 2.0))
        time.sleep(0.3)
        t0 = time.monotonic()
        d.abort()
        t.join(5)
        assert isinstance(out[0], GenerationAborted)
        assert time.monotonic() - t0 < 2.5
        assert rt_server.card.all_zero()
    finally:
        d.close()


@pytest.mark.slow
def test_after_a_cancel_corners_and_pulses_follow_the_samples_the_card_generated(
    rt_server: SimGrpcServer, rig: Rig
) -> None:
    """The driver reads the card's own count after the abort: the driver's state is idle by then."""
    pulse_n, period_n = 9_000, 20_000  # 90 ms of 3 A on one MPM's x coil, then 110 ms of 0 V
    items: list[dict[str, Any]] = []
    for a in ("A1", "A2", "A3", "A4"):
        items += [{"type": "pulse", "coils": [f"{a}.x"], "current_a": 3.0, "width_ms": 90}, {"type": "wait", "ms": 110}]
    c = build_controller(rig, "nidaqmx", grpc=rt_server.address)
    with c:
        out: list[Any] = []

        def run() -> None:
            try:
                out.append(c.run(parse_sequence({"items": items})))
            except BaseException as e:
                out.append(e)

        t = threading.Thread(target=run)
        t.start()
        a2_channel = rig.coil_by_name["A2.x"].channel
        assert a2_channel is not None
        a2_plays = wait_until(lambda: out or rt_server.card.output_levels()[a2_channel] != 0.0, 30.0)
        assert a2_plays and not out, out  # A2's pulse plays
        assert c.cancel()
        t.join(15)
        assert out and out[0].outcome == "aborted"
        played = len(rt_server.card.recorded()[0])  # what the card generated, sample by sample
        assert period_n < played < 4 * period_n
        expected, pulses = {}, 0
        for i, a in enumerate(("A1", "A2", "A3", "A4")):
            start, end = i * period_n, i * period_n + pulse_n
            if played >= end:
                expected[a], pulses = "x+y-", pulses + 1
            elif played > start:
                expected[a] = "x?y-"  # cut short: it may or may not have switched
            else:
                expected[a] = "x-y-"
        assert c.corners == expected
        assert c.pulses_played == pulses
        assert out[0].final_corners == {a: None if "?" in v else v for a, v in expected.items()}
        assert c.driver.samples_generated() == played
    assert rt_server.card.all_zero()


# ---- one owner of the card ---------------------------------------------------------------------


def test_a_second_owner_is_refused_by_name_and_leaves_nothing(
    rt_server: SimGrpcServer, rig: Rig, tmp_path: Path
) -> None:
    d = _driver(rt_server, rig, program="daqctl serve")
    try:
        t, out = _play_in_thread(d, _level(100_000, 1.0))
        before = [s["name"] for s in snapshot(rt_server.card, rt_server.sessions)["sessions"]]
        # Same machine (same lock directory): the OS lock refuses it. Another machine: the server's record.
        for lock_dir in (None, tmp_path):
            with pytest.raises(CardInUse, match=r"card Dev1 is in use by daqctl serve on .* \(rig daa-2x2, pid \d+\)"):
                NidaqmxDriver(
                    rig.daq, grpc_address=rt_server.address, exit_handlers=False, lock_directory=lock_dir
                ).open()
        assert [s["name"] for s in snapshot(rt_server.card, rt_server.sessions)["sessions"]] == before
        t.join(10)
        assert out == ["completed"]
        assert d.samples_generated() == 100_000
    finally:
        d.close()


_CLIENT = textwrap.dedent(
    """
    import sys, numpy as np
    from daqctl.rig.config import load_rig
    from daqctl.drivers.base import Timing
    from daqctl.drivers.nidaqmx.driver import NidaqmxDriver
    rig = load_rig(sys.argv[1])
    d = NidaqmxDriver(rig.daq, grpc_address=sys.argv[2], program="victim", rig_name=rig.name)
    d.open()
    streamed = sys.argv[3] == "streamed"
    n = 2_000_000 if streamed else 300_000   # 20 s / 3 s at 100 kS/s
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


def _spawn(srv: SimGrpcServer, mode: str) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.Popen(
        [sys.executable, "-c", _CLIENT, str(RIG), srv.address, mode],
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


@pytest.mark.slow
def test_killed_streaming_client_leaves_the_card_holding_until_the_next_owner_reclaims_it(
    rt_server: SimGrpcServer, rig: Rig
) -> None:
    p = _spawn(rt_server, "streamed")
    try:
        assert wait_until(lambda: rt_server.card.output_levels()["ao0"] == 3.0, 5.0), "the card never played"
        p.send_signal(signal.SIGKILL)  # no handler, no atexit: nobody zeros
        p.wait(timeout=10)
    finally:
        if p.poll() is None:
            p.kill()
        p.communicate(timeout=10)
    # The stream runs dry: the card holds 3 V, the sessions and the reservation stay on the server.
    assert wait_until(lambda: all(t.state() != "running" for t in rt_server.sessions.tasks()), 5.0)
    assert rt_server.card.output_levels() == dict.fromkeys(ALL, 3.0)
    left = [t.name for t in rt_server.sessions.tasks()]
    assert len(left) == 3 and "daqctl Dev1 owner" in left
    zeros = rt_server.card.zero_writes
    # The next owner on this machine finds the lock free and naming the dead one: it reclaims.
    d = _driver(rt_server, rig)
    try:
        assert rt_server.card.all_zero()
        assert rt_server.card.zero_writes >= zeros + 2  # through the old zero session, then its own
        assert not set(left) & {t.name for t in rt_server.sessions.tasks()} - {"daqctl Dev1 owner"}
    finally:
        d.close()


def test_the_services_journal_proves_its_old_sessions_gone(rt_server: SimGrpcServer, rig: Rig, tmp_path: Path) -> None:
    class Journal:  # the OwnerJournal protocol, as daqctl.service.journal.Journal keeps it in SQLite
        def __init__(self) -> None:
            self.kv: dict[str, str | None] = {}

        def nidaqmx_owner(self, device_key: str) -> str | None:
            return self.kv.get(device_key)

        def set_nidaqmx_owner(self, device_key: str, owner_id: str | None) -> None:
            self.kv[device_key] = owner_id

    journal = Journal()
    first = _driver(rt_server, rig, owner_journal=journal)
    first.configure(Timing(ALL, 100_000.0, 500_000))
    first.write(_level(500_000, 1.0))
    first.start()
    assert wait_until(lambda: rt_server.card.output_levels()["ao0"] == 1.0, 5.0)
    old = first.owner
    assert old is not None and journal.nidaqmx_owner(first.device_key) == old.id
    # As if the process died: its lock goes (the OS drops it), nothing is cleaned on the server.
    assert first._device_lock is not None
    first._device_lock.release(forget=True)
    first._grpc_channel.close()
    # Restarted elsewhere (another lock directory): only the journal proves the old owner gone.
    second = _driver(rt_server, rig, owner_journal=journal, lock_directory=tmp_path)
    try:
        assert rt_server.card.all_zero()
        assert second.owner is not None and journal.nidaqmx_owner(second.device_key) == second.owner.id
    finally:
        second.close()
    assert journal.nidaqmx_owner(second.device_key) is None


@pytest.mark.slow
def test_sigterm_makes_the_client_zero_then_exit(rt_server: SimGrpcServer) -> None:
    p = _spawn(rt_server, "finite")
    try:
        assert wait_until(lambda: not rt_server.card.all_zero(), 5.0)
        zeros_before = rt_server.card.zero_writes
        p.send_signal(signal.SIGTERM)
        assert p.wait(timeout=10) == 128 + signal.SIGTERM
        assert rt_server.card.all_zero()
        assert rt_server.card.zero_writes > zeros_before  # the client zeroed: nobody else does
    finally:
        if p.poll() is None:
            p.kill()
        p.communicate(timeout=10)
    # SIGTERM zeros and exits; the sessions it held stay until the next owner reclaims them.
    for t in rt_server.sessions.reset():
        t.abort()


# ---- the link: down, closed, hung ----------------------------------------------------------


def _closed_port() -> str:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"127.0.0.1:{s.getsockname()[1]}"


def test_unreachable_server_is_device_lost_and_nothing_is_left_open(rig: Rig, tmp_path: Path) -> None:
    d = NidaqmxDriver(
        rig.daq, grpc_address=_closed_port(), exit_handlers=False, connect_timeout_s=0.5, lock_directory=tmp_path
    )
    with pytest.raises(DeviceLost, match=r"not reachable: nothing accepts connections"):
        d.open()
    assert d.state is GenerationState.CLOSED and d._grpc_channel is None
    assert list(tmp_path.glob("*.owner.json")) == []  # the lock was given back
    with pytest.raises(DaqError, match="not open"):
        d.write_zeros()


def test_a_product_type_mismatch_leaves_nothing_behind(server: SimGrpcServer, rig: Rig) -> None:
    other = rig.daq.model_copy(update={"model": "PCI-6713"})
    d = NidaqmxDriver(other, grpc_address=server.address, exit_handlers=False)
    zeros = server.card.zero_writes
    with pytest.raises(DaqError, match="Dev1 is a PCI-6733, but the rig declares a PCI-6713; nothing was written"):
        d.open()
    assert d._grpc_channel is None and server.card.zero_writes == zeros
    assert server.sessions.tasks() == [] and server.sessions.reservations() == {}


ONE_CARD = (
    "daq.cards: 4 cards named (Dev1, Dev2, Dev3, Dev4); one driver drives one PCI-6733: "
    "give each card's driver its part (daqctl.drivers.cards.card_roles)"
)


def test_a_driver_given_no_part_in_a_rig_of_several_cards_is_refused_before_the_server_is_reached(
    server: SimGrpcServer, rig_4x4: Rig, tmp_path: Path
) -> None:
    calls = dict(server.servicer.calls)
    zeros = server.card.zero_writes
    with pytest.raises(ConfigError) as e:
        NidaqmxDriver(rig_4x4.daq, grpc_address=server.address, exit_handlers=False, lock_directory=tmp_path)
    assert e.value.lines() == [ONE_CARD] and e.value.code == "config.channels"
    assert e.value.message == f"the NI-DAQmx driver (Dev1): {ONE_CARD}"
    # And on the local library: nothing of NI-DAQmx is needed to say so.
    with pytest.raises(ConfigError) as local:
        NidaqmxDriver(rig_4x4.daq, exit_handlers=False, lock_directory=tmp_path)
    assert local.value.lines() == [ONE_CARD]
    assert dict(server.servicer.calls) == calls and server.card.zero_writes == zeros
    assert list(tmp_path.iterdir()) == []  # no lock was taken


def test_a_channel_one_card_lacks_is_refused_by_name(server: SimGrpcServer, rig: Rig) -> None:
    past = rig.daq.model_copy(update={"channels": ["ao0", "ao8", "ao9"]})
    with pytest.raises(ConfigError) as e:
        NidaqmxDriver(past, grpc_address=server.address, exit_handlers=False)
    assert e.value.lines() == ["daq.channels: ao8, ao9 not on Dev1: one PCI-6733 has 8 (ao0–ao7)"]


@pytest.mark.slow
def test_closed_client_channel_mid_wait_is_device_lost_and_says_the_outputs_are_unknown(
    rt_server: SimGrpcServer, rig: Rig
) -> None:
    d = _driver(rt_server, rig)
    t, out = _play_in_thread(d, _level(300_000, 4.0))
    assert wait_until(lambda: not rt_server.card.all_zero(), 5.0)
    d._grpc_channel.close()  # the connection drops while WaitUntilTaskDone is in flight
    t.join(10)
    assert not t.is_alive()
    assert out and isinstance(out[0], DeviceLost)
    assert rt_server.card.output_levels()["ao0"] == 4.0  # the card plays on; nothing zeroed it
    with pytest.raises(DeviceLost):
        d.close()  # it cannot zero any more, and says so
    assert d.state is GenerationState.CLOSED
    assert wait_until(rt_server.card.all_zero, 5.0)  # the buffer's own last sample, 3 s later
    for task in rt_server.sessions.reset():
        task.abort()


@pytest.mark.slow
def test_a_hung_server_turns_into_device_lost_within_the_deadline(rt_server: SimGrpcServer, rig: Rig) -> None:
    """A server that accepts the connection and then never answers (a half-open TCP connection)."""
    proxy = FreezingProxy(rt_server.address)
    link = GrpcLink(proxy.address, rpc_timeout_s=2.0, abort_timeout_s=1.0)
    d = NidaqmxDriver(rig.daq, link=link, exit_handlers=False)
    d.open()
    try:
        t, out = _play_in_thread(d, _level(1_000_000, 1.0))
        assert wait_until(lambda: rt_server.card.output_levels()["ao0"] == 1.0, 5.0)
        proxy.freeze()
        t0 = time.monotonic()
        with pytest.raises(DeviceLost, match="no answer before the deadline"):
            d.abort()  # the e-stop's path: abort, then 0 V; each with the short deadline
        assert time.monotonic() - t0 < 2 * link.abort_timeout_s + 1.0
        t.join(15)
        assert not t.is_alive() and isinstance(out[0], DeviceLost)
        t1 = time.monotonic()
        with pytest.raises(DeviceLost):
            d.close()
        assert time.monotonic() - t1 < 6 * link.abort_timeout_s
    finally:
        proxy.close()
        for task in rt_server.sessions.reset():
            task.abort()


# ---- doctor ----------------------------------------------------------------------------------


@pytest.mark.slow
def test_doctor_over_grpc_all_good(server: SimGrpcServer, rig: Rig) -> None:
    out = io.StringIO()
    assert run_doctor(rig, server.address, out) == 0
    text = out.getvalue()
    assert "FAIL" not in text
    assert "PCI-6733" in text and "self-test" in text and "Dev1 present" in text


def test_doctor_names_what_is_missing(server: SimGrpcServer, rig: Rig) -> None:
    out = io.StringIO()
    assert run_doctor(rig, _closed_port(), out) == 1
    assert "not reachable" in out.getvalue() and "nothing accepts connections" in out.getvalue()
    other = rig.model_copy(update={"daq": rig.daq.model_copy(update={"device": "Dev7"})})
    out = io.StringIO()
    assert run_doctor(other, server.address, out) == 1
    assert "Dev7 not found" in out.getvalue()


def test_doctor_fails_a_card_of_more_channels_than_it_has_before_its_self_test(server: SimGrpcServer, rig: Rig) -> None:
    many = rig.model_copy(update={"daq": rig.daq.model_copy(update={"channels": [f"ao{i}" for i in range(32)]})})
    out = io.StringIO()
    assert run_doctor(many, server.address, out) == 1
    lines = out.getvalue().splitlines()
    assert lines[-1].split(None, 2) == [
        "FAIL",
        "channels",
        "daq.channels: 32 channels named on Dev1; one PCI-6733 has 8 (ao0–ao7); name each card in [[daq.cards]]",
    ]
    assert all(line.startswith("ok") for line in lines[:-1]) and "product type" in out.getvalue()


def test_doctor_names_the_card_of_a_rig_the_server_does_not_have(server: SimGrpcServer, rig_4x4: Rig) -> None:
    out = io.StringIO()
    assert run_doctor(rig_4x4, server.address, out) == 1
    lines = out.getvalue().splitlines()
    assert lines[-1] == "FAIL  device             Dev2 not found (Dev1); set [[daq.cards]] in the rig or check NI MAX"
    assert "ok    device             Dev1 present" in lines


def test_doctor_says_who_holds_the_card(server: SimGrpcServer, rig: Rig) -> None:
    d = _driver(server, rig, program="daqctl serve")
    try:
        out = io.StringIO()
        assert run_doctor(rig, server.address, out) == 1
        assert "card Dev1 is in use by daqctl serve" in out.getvalue()
    finally:
        d.close()


# ---- the CLI -----------------------------------------------------------------------------------

_SPY = textwrap.dedent(
    """
    import sys
    import nidaqmx._library_interpreter as lib
    calls = []
    real = lib.LibraryInterpreter.__init__
    def spy(self, *a, **k):
        calls.append("LibraryInterpreter")
        return real(self, *a, **k)
    lib.LibraryInterpreter.__init__ = spy
    from daqctl.cli.main import main
    code = main(sys.argv[1:])
    print("LOCAL-LIBRARY-CALLS", len(calls), file=sys.stderr)
    sys.exit(code)
    """
)


@pytest.mark.slow
def test_run_against_a_closed_port_exits_4_with_one_line_and_never_loads_the_local_library() -> None:
    seq = ROOT / "examples" / "sequences" / "steps-2x2.json"
    argv = ["run", str(seq), "--rig", str(RIG), "--backend", "nidaqmx", "--grpc", _closed_port()]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, "-c", _SPY, *argv], capture_output=True, text=True, timeout=60, env=env)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 4, p.stderr
    assert lines[-1] == "LOCAL-LIBRARY-CALLS 0"
    assert len(lines) == 2, p.stderr  # one error line, then the spy's count
    assert lines[0].startswith("error: NI gRPC Device Server at 127.0.0.1:") and "not reachable" in lines[0]
    assert "Traceback" not in p.stderr and p.stdout == ""


@pytest.mark.slow
def test_a_second_cli_run_is_refused_while_the_first_plays_to_its_last_sample(
    rt_server: SimGrpcServer, rig: Rig, tmp_path: Path
) -> None:
    seq_doc = {"items": [{"type": "step", "axis": "x", "direction": "+", "driving_a": 3, "return_a": 7, "repeat": 15}]}
    first = build_controller(rig, "nidaqmx", grpc=rt_server.address, program="daqctl serve")
    summaries: list[Any] = []
    with first:
        t = threading.Thread(target=lambda: summaries.append(first.run(parse_sequence(seq_doc))))
        t.start()
        assert wait_until(lambda: not rt_server.card.all_zero(), 5.0)
        seq = tmp_path / "seq.json"
        seq.write_text(json.dumps(seq_doc))
        argv = [sys.executable, "-m", "daqctl.cli.main", "run", str(seq), "--rig", str(RIG), "--backend", "nidaqmx"]
        argv += ["--grpc", rt_server.address]
        results = []
        for lock_dir in (os.environ["DAQCTL_LOCK_DIR"], str(tmp_path / "another-machine")):
            env = {**os.environ, "PYTHONPATH": str(ROOT), "DAQCTL_LOCK_DIR": lock_dir}
            results.append(subprocess.run(argv, capture_output=True, text=True, timeout=60, env=env))
        t.join(30)
    for r in results:
        assert r.returncode == 4, r.stderr
        assert r.stderr.startswith("error: card Dev1 is in use by daqctl serve on "), r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert summaries and summaries[0].outcome == "completed"
    n = summaries[0].samples_per_channel
    times, _ = rt_server.card.recorded()
    assert len(times) == n  # every sample of the first sequence was played, none of the second's


def test_sim_probe_json_and_a_server_that_is_not_simulated(
    server: SimGrpcServer, capsys: pytest.CaptureFixture[str]
) -> None:
    from concurrent import futures

    from daqctl.cli.main import main

    assert main(["sim-probe", "--grpc", server.address, "--json"]) == 0
    answer = json.loads(capsys.readouterr().out)
    assert answer["outputs_v"] == dict.fromkeys(ALL, 0.0) and answer["sessions"] == []
    plain = grpc.server(futures.ThreadPoolExecutor(max_workers=2))  # a gRPC server without daqctl's probe
    port = plain.add_insecure_port("127.0.0.1:0")
    plain.start()
    try:
        assert main(["sim-probe", "--grpc", f"127.0.0.1:{port}", "--json"]) == 4
        err = capsys.readouterr().err
        assert "does not answer daqctl.sim.v1.Probe: it is not daqctl's simulated device server" in err
    finally:
        plain.stop(0)

"""One contract for every AnalogOutput backend: the plain SimDaq, and NidaqmxDriver over gRPC.

Each test receives a ``Backend``: the driver under test and the SimDaq that stands
for the card (for the plain simulator they are the same object; for the NI driver
it is the SimDaq behind the simulated NI-DAQmx gRPC server). Faults are injected on
that SimDaq in both cases, so the same event travels two different paths.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from daqctl.drivers.base import AnalogOutput, AnalogOutputBase, GenerationState, Timing
from daqctl.drivers.nidaqmx.driver import NidaqmxDriver
from daqctl.errors import DaqError, DaqTimeout, DeviceLost
from daqctl.rig.config import Rig, load_rig
from daqctl.sequences.compiler import compile_sequence
from daqctl.sequences.document import parse_sequence
from daqctl.sim_backend.grpc_server import SimGrpcServer, start_server
from daqctl.sim_backend.grpc_server.card import SimCard
from daqctl.sim_backend.simdaq import Fault, SimDaq, pci6733_capabilities

ROOT = Path(__file__).resolve().parents[3]
LSB = 20.0 / 2**16
ALL = tuple(f"ao{i}" for i in range(8))


@dataclass
class Backend:
    """The driver under test, the card it drives (read it like a voltmeter), and how to make that card fail."""

    driver: AnalogOutputBase
    card: SimDaq | SimCard
    inject: Callable[[Fault, int], object]


@pytest.fixture(scope="module")
def rig() -> Rig:
    return load_rig(ROOT / "deploy" / "rigs" / "daa-2x2.toml")


@pytest.fixture(scope="module")
def grpc_server(rig: Rig) -> Iterator[SimGrpcServer]:
    """One simulated device server for the module; each test gets a fresh driver on it."""
    srv = start_server(rig)
    yield srv
    srv.stop()


@pytest.fixture(params=["simdaq", "nidaqmx-grpc"])
def backend(request: pytest.FixtureRequest, rig: Rig) -> Iterator[Backend]:
    if request.param == "simdaq":
        sim = SimDaq(pci6733_capabilities(rig.daq))
        yield Backend(sim, sim, lambda f, k: sim.inject_fault(f, at_sample=k))
        sim.close()
        return
    srv: SimGrpcServer = request.getfixturevalue("grpc_server")
    srv.faults.clear()
    srv.card.clear_recording()
    driver = NidaqmxDriver(rig.daq, grpc_address=srv.address, exit_handlers=False)
    try:
        yield Backend(driver, srv.card, lambda f, k: srv.faults.arm(f, at_sample=k))
    finally:
        driver.close()
    assert srv.sessions.tasks() == [] and srv.sessions.reservations() == {}  # nothing left behind


def _volts(n_channels: int, n: int, level: float | None = None, seed: int = 0) -> np.ndarray:
    if level is None:
        v = np.rint(np.random.default_rng(seed).uniform(-9.0, 9.0, (n_channels, n)) / LSB) * LSB
    else:
        v = np.full((n_channels, n), level)
    v[:, -1] = 0.0
    return v


def _play(
    d: AnalogOutput, volts: np.ndarray, channels: tuple[str, ...] = ALL, rate: float = 100_000.0, margin_s: float = 5.0
) -> None:
    d.configure(Timing(channels, rate, volts.shape[1]))
    d.write(volts)
    d.start()
    d.wait(timeout_s=volts.shape[1] / rate + margin_s)


def test_implements_the_protocol_with_the_same_capabilities(backend: Backend) -> None:
    d = backend.driver
    assert isinstance(d, AnalogOutput)
    caps = d.capabilities
    assert (caps.model, caps.channels, caps.min_v, caps.max_v, caps.resolution_bits) == (
        "PCI-6733",
        ALL,
        -10.0,
        10.0,
        16,
    )
    assert caps.max_rate_hz == 1_000_000.0 and caps.even_channel_count


def test_open_writes_zeros_first(backend: Backend) -> None:
    before = backend.card.zero_writes
    backend.driver.open()
    assert backend.driver.state is GenerationState.IDLE
    assert backend.card.zero_writes > before
    assert backend.card.all_zero()


def test_samples_arrive_as_compiled(backend: Backend, rig: Rig) -> None:
    seq = parse_sequence(json.loads((ROOT / "examples" / "sequences" / "steps-2x2.json").read_text()))
    compiled = compile_sequence(rig, seq)
    d = backend.driver
    d.open()
    d.configure(Timing(compiled.channels, compiled.sample_rate_hz, compiled.samples_per_channel))
    for chunk in compiled.chunks():
        d.write(chunk.volts)
    d.start()
    d.wait(timeout_s=compiled.summary.duration_s + 5.0)
    _, played = backend.card.recorded(compiled.channels)
    np.testing.assert_array_equal(played, compiled.volts())
    assert d.state is GenerationState.DONE


def test_last_value_is_held_after_a_task_and_it_is_0_v(backend: Backend) -> None:
    d = backend.driver
    d.open()
    volts = _volts(8, 1_000, level=2.5)
    _play(d, volts)
    zeros = backend.card.zero_writes
    assert backend.card.output_levels() == dict.fromkeys(ALL, 0.0)  # the last sample, held
    assert backend.card.zero_writes == zeros  # nothing had to zero it: the buffer ended at 0 V
    with pytest.raises(DaqError, match="last sample"):
        d.configure(Timing(ALL, 100_000.0, 10))
        d.write(np.ones((8, 10)))
    assert backend.card.all_zero()


def test_streamed_generation_arrives_whole(backend: Backend) -> None:
    d = backend.driver
    d.open()
    n = 300_000
    volts = _volts(8, n, seed=3)
    d.configure(Timing(ALL, 100_000.0, n, streamed=True))
    d.write(volts[:, :100_000].copy())
    d.start()
    for a in range(100_000, n, 50_000):
        d.write(volts[:, a : a + 50_000].copy())
    d.wait(timeout_s=10.0)
    _, played = backend.card.recorded(ALL)
    np.testing.assert_array_equal(played, volts)


def test_odd_channel_subset_plays_and_other_channels_stay_at_0_v(backend: Backend) -> None:
    d = backend.driver
    d.open()
    chans = ("ao1", "ao4", "ao6")
    volts = _volts(3, 999, seed=4)
    _play(d, volts, chans)
    _, rows = backend.card.recorded(chans)
    if rows.shape[1] == 0:  # the NI driver padded the task with an idle channel: find its rows
        block = backend.card.recording[-1]
        idx = [block.channels.index(c) for c in chans]
        rows = np.concatenate([b.volts[idx] for b in backend.card.recording], axis=1)
        others = [i for i, c in enumerate(block.channels) if c not in chans]
        assert not np.concatenate([b.volts[others] for b in backend.card.recording], axis=1).any()
    np.testing.assert_array_equal(rows, volts)


def test_close_and_abort_write_zeros(backend: Backend) -> None:
    d = backend.driver
    d.open()
    n = 200_000
    d.configure(Timing(ALL, 100_000.0, n, streamed=True))
    d.write(np.full((8, 100_000), 3.0))
    d.start()
    deadline = time.monotonic() + 5.0
    while backend.card.all_zero() and time.monotonic() < deadline:  # the gRPC card plays in its own thread
        time.sleep(0.01)
    assert backend.card.output_levels()["ao0"] == 3.0
    before = backend.card.zero_writes
    d.abort()
    assert d.state is GenerationState.IDLE
    assert backend.card.all_zero()
    assert backend.card.zero_writes > before
    before = backend.card.zero_writes
    d.close()
    assert d.state is GenerationState.CLOSED
    assert backend.card.zero_writes > before and backend.card.all_zero()
    d.close()  # idempotent
    d.abort()  # never raises on a closed driver


@pytest.mark.parametrize(
    ("fault", "exc", "code"),
    [
        (Fault.WRITE_ERROR, DaqError, -200018),
        (Fault.TIMEOUT, DaqTimeout, -200560),
        (Fault.DEVICE_LOST, DeviceLost, -201003),
    ],
)
def test_error_paths_raise_the_project_error_with_the_daqmx_code_at_0_v(
    backend: Backend, fault: Fault, exc: type[DaqError], code: int
) -> None:
    d = backend.driver
    d.open()
    backend.inject(fault, 300)
    with pytest.raises(exc) as e:
        _play(d, _volts(8, 2_000, level=5.0), margin_s=1.0)  # a stalled clock times out after 1 s
    assert e.value.daqmx_code == code
    assert backend.card.all_zero()
    assert d.state is GenerationState.IDLE
    _play(d, _volts(8, 100, level=1.0))  # the driver recovers for the next sequence
    assert backend.card.all_zero()


@pytest.mark.parametrize(
    ("timing", "match"),
    [
        (Timing(ALL, 1_000_001.0, 100), "sample rate"),
        (Timing(ALL, 0.0, 100), "sample rate"),
        (Timing(ALL, 100_000.0, 4_000_001), "finite buffer"),
        (Timing(ALL, 100_000.0, 1), "at least 2"),
        (Timing(("ao0", "ao8"), 100_000.0, 100), "not on the PCI-6733"),
        (Timing(("ao0", "ao0"), 100_000.0, 100), "twice"),
        (Timing((), 100_000.0, 100), "at least one channel"),
    ],
)
def test_timing_outside_the_card_limits_is_refused(backend: Backend, timing: Timing, match: str) -> None:
    d = backend.driver
    d.open()
    with pytest.raises(DaqError, match=match):
        d.configure(timing)
    assert d.state is GenerationState.IDLE


def test_out_of_range_or_nan_samples_are_refused_at_0_v(backend: Backend) -> None:
    d = backend.driver
    d.open()
    for bad in (10.5, float("nan")):
        d.configure(Timing(ALL, 100_000.0, 10))
        block = np.zeros((8, 10))
        block[3, 4] = bad
        with pytest.raises(DaqError, match="outside"):
            d.write(block)
        assert backend.card.all_zero()


def test_clock_advances_at_least_by_the_generation(backend: Backend) -> None:
    d = backend.driver
    d.open()
    t0 = d.clock_s()
    _play(d, _volts(8, 50_000, level=0.5))  # 0.5 s of device time
    assert d.clock_s() - t0 >= 0.5 - 1e-9


def test_samples_generated_counts_the_generation(backend: Backend) -> None:
    d = backend.driver
    d.open()
    _play(d, _volts(8, 4_000, level=0.5))
    assert d.samples_generated() == 4_000


def test_operations_on_a_closed_driver_are_refused(backend: Backend) -> None:
    d = backend.driver
    with pytest.raises(DaqError, match="not open"):
        d.configure(Timing(ALL, 100_000.0, 10))
    with pytest.raises(DaqError, match="not open"):
        d.write_zeros()

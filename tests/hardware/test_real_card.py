"""Tests on a real (or NI MAX simulated) PCI-6733: skipped unless ``DAQCTL_NI_DEVICE`` is set.

Environment:
    DAQCTL_NI_DEVICE: the DAQmx device name of the card, e.g. ``Dev1`` (required).
    DAQCTL_NI_GRPC: ``host:port`` of an NI gRPC Device Server next to the card (optional;
        the local NI-DAQmx C library otherwise).
    DAQCTL_NI_RIG: rig TOML to take the ``[daq]`` table from (default ``deploy/rigs/daa-2x2.toml``).

The PCI-6733 has no analog inputs, so these tests check what DAQmx accepts and reports
(task states, sample counts, errors) rather than the voltages; see docs/hardware-testing.md
for the loopback and meter checks a lab adds. Disconnect the V→A converters (or their
loads) first: the tests write up to ±1 V.
"""

from __future__ import annotations

import io
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from daqctl.cli.doctor import run_doctor
from daqctl.drivers.base import GenerationAborted, GenerationState, Timing
from daqctl.drivers.nidaqmx.driver import NidaqmxDriver
from daqctl.rig.config import DaqConfig, load_rig

pytestmark = [
    pytest.mark.hardware,
    pytest.mark.skipif(not os.environ.get("DAQCTL_NI_DEVICE"), reason="set DAQCTL_NI_DEVICE to run on a card"),
]

ROOT = Path(__file__).resolve().parents[2]
ALL = tuple(f"ao{i}" for i in range(8))


@pytest.fixture(scope="module")
def daq() -> DaqConfig:
    rig = load_rig(os.environ.get("DAQCTL_NI_RIG", str(ROOT / "deploy" / "rigs" / "daa-2x2.toml")))
    return rig.daq.model_copy(update={"device": os.environ["DAQCTL_NI_DEVICE"]})


@pytest.fixture
def driver(daq: DaqConfig) -> Iterator[NidaqmxDriver]:
    d = NidaqmxDriver(daq, grpc_address=os.environ.get("DAQCTL_NI_GRPC") or None, program="daqctl hardware test")
    d.open()
    yield d
    d.close()


def _ramp(n_channels: int, n: int, peak_v: float = 1.0) -> np.ndarray:
    v = np.tile(np.linspace(0.0, peak_v, n), (n_channels, 1))
    v[:, -1] = 0.0
    return v


def test_doctor_passes(daq: DaqConfig) -> None:
    rig = load_rig(os.environ.get("DAQCTL_NI_RIG", str(ROOT / "deploy" / "rigs" / "daa-2x2.toml")))
    rig = rig.model_copy(update={"daq": daq})
    out = io.StringIO()
    assert run_doctor(rig, os.environ.get("DAQCTL_NI_GRPC") or None, out) == 0, out.getvalue()


def test_finite_generation_completes(driver: NidaqmxDriver) -> None:
    n = 10_000
    driver.configure(Timing(ALL, 100_000.0, n))
    driver.write(_ramp(8, n))
    driver.start()
    driver.wait(timeout_s=5.0)
    assert driver.state is GenerationState.DONE
    assert driver.samples_generated() == n


def test_odd_channel_count_with_odd_samples_is_padded(driver: NidaqmxDriver) -> None:
    """The even-channel question, on the card: 3 channels x 1001 samples would be an odd total."""
    n = 1_001
    driver.configure(Timing(("ao0", "ao1", "ao2"), 100_000.0, n))
    assert len(driver.task_channels) == 4
    driver.write(_ramp(3, n))
    driver.start()
    driver.wait(timeout_s=5.0)


def test_streamed_generation_completes(driver: NidaqmxDriver) -> None:
    n = 1_500_000  # 15 s at 100 kS/s, longer than the output buffer
    driver.configure(Timing(ALL, 100_000.0, n, streamed=True))
    block = np.full((8, 100_000), 0.5)
    written = 0
    while written < n:
        b = block.copy()
        if written + b.shape[1] == n:
            b[:, -1] = 0.0
        driver.write(b)
        written += b.shape[1]
        if written == 200_000:
            driver.start()
    driver.wait(timeout_s=25.0)
    assert driver.samples_generated() == n


def test_abort_mid_generation(driver: NidaqmxDriver) -> None:
    import threading

    n = 300_000
    driver.configure(Timing(ALL, 100_000.0, n))
    driver.write(_ramp(8, n))
    driver.start()
    timer = threading.Timer(0.5, driver.abort)
    timer.start()
    with pytest.raises(GenerationAborted):
        driver.wait(timeout_s=10.0)
    timer.join()
    assert driver.state is GenerationState.IDLE


def test_max_rate_reported_by_daqmx(driver: NidaqmxDriver) -> None:
    """Record the aggregate rate with all 8 channels (the reference marks it unverified)."""
    driver.configure(Timing(ALL, 100_000.0, 100))
    rate = float(driver._task.timing.samp_clk_max_rate)
    print(f"SampClk.MaxRate with 8 channels: {rate:g} S/s")
    assert rate >= 100_000.0

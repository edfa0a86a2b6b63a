"""The two links of the NI driver, chosen once: what each one answers, against the simulated device server."""

from __future__ import annotations

import time

import pytest

from daqctl.drivers.base import Timing
from daqctl.drivers.nidaqmx._links import (
    SUSPECT_LINK_TIMEOUT_S,
    DeviceServerLink,
    LibraryLink,
    choose_link,
    max_samples_per_write,
)
from daqctl.drivers.nidaqmx._timed import STREAM_BUFFER_MIN_SAMPLES, buffer_samples
from daqctl.drivers.nidaqmx.grpc_link import GrpcLink
from daqctl.errors import DaqError, DeviceLost
from daqctl.sim_backend.grpc_server import SimGrpcServer
from tests.proxy import FreezingProxy

ALL = tuple(f"ao{i}" for i in range(8))


def test_the_link_is_the_device_server_when_one_is_given_else_the_local_library() -> None:
    assert isinstance(choose_link("Dev1", None), LibraryLink)
    server = choose_link("Dev1", GrpcLink("127.0.0.1:1"))
    assert isinstance(server, DeviceServerLink) and server.address == "127.0.0.1:1"
    assert server.where() == "Dev1 (127.0.0.1:1)" and choose_link("Dev1", None).where() == "Dev1 (local NI-DAQmx)"


def test_a_device_server_link_without_its_channel_never_falls_back_to_the_local_library() -> None:
    link = choose_link("Dev1", GrpcLink("127.0.0.1:1"))
    link.load()
    # None would make nidaqmx pick its library interpreter: another card.
    with pytest.raises(DeviceLost, match="nothing through any other link"):
        link.options("daqctl Dev1 x ao", "INITIALIZE_SERVER_SESSION")
    assert LibraryLink("Dev1").options("daqctl Dev1 x ao") is None


def test_a_write_fits_one_grpc_message_only_on_a_device_server() -> None:
    assert DeviceServerLink("Dev1", GrpcLink("127.0.0.1:1")).max_samples_per_write(8) == max_samples_per_write(8)
    assert max_samples_per_write(8) * 8 * 8 < 4 * 1024 * 1024
    assert LibraryLink("Dev1").max_samples_per_write(8) >= 1 << 30


def test_a_streamed_generation_buffers_seconds_and_chunks_a_finite_one_all_of_it() -> None:
    finite = Timing(ALL, 100_000.0, 1_000_000)
    assert buffer_samples(finite, chunk_samples=100_000) == 1_000_000
    streamed = Timing(ALL, 1_000_000.0, 10_000_000, streamed=True)
    assert buffer_samples(streamed, chunk_samples=100_000) == 2_000_000  # two seconds at 1 MS/s
    assert buffer_samples(streamed, chunk_samples=1_000_000) == 4_000_000  # four of the rig's chunks
    slow = Timing(ALL, 1_000.0, 10_000_000, streamed=True)
    assert buffer_samples(slow, chunk_samples=1_000) == STREAM_BUFFER_MIN_SAMPLES
    short = Timing(ALL, 1_000_000.0, 1_000, streamed=True)
    assert buffer_samples(short, chunk_samples=100_000) == 1_000  # never more than the generation


@pytest.mark.slow
def test_once_the_link_failed_every_call_is_short_until_one_succeeds(rt_server: SimGrpcServer) -> None:
    proxy = FreezingProxy(rt_server.address)
    link = choose_link("Dev1", GrpcLink(proxy.address, rpc_timeout_s=3.0))
    nidaqmx = link.load()
    link.connect()
    try:
        with link.calls("reading the product type"):
            assert nidaqmx.system.Device("Dev1", grpc_options=link.options("")).product_type == "PCI-6733"
        proxy.freeze()  # the server accepts, then never answers
        t0 = time.monotonic()
        with pytest.raises(DeviceLost, match="no answer before the deadline"), link.calls("reading the product type"):
            _ = nidaqmx.system.Device("Dev1", grpc_options=link.options("")).product_type
        first = time.monotonic() - t0
        t1 = time.monotonic()
        with pytest.raises(DeviceLost), link.calls("reading the product type"):
            _ = nidaqmx.system.Device("Dev1", grpc_options=link.options("")).product_type
        second = time.monotonic() - t1
        assert first >= 3.0 - 0.1  # the call's own deadline
        assert second < SUSPECT_LINK_TIMEOUT_S + 1.0 < first  # a suspect link: short
    finally:
        link.close()
        proxy.close()
    assert link.channel is None


def test_a_daqmx_error_keeps_its_code_and_an_unsupported_rpc_is_named(server: SimGrpcServer) -> None:
    link = choose_link("Dev1", GrpcLink(server.address))
    nidaqmx = link.load()
    link.connect()
    try:
        with pytest.raises(DaqError) as e, link.calls("reading the product type"):
            _ = nidaqmx.system.Device("Dev9", grpc_options=link.options("")).product_type
        assert e.value.daqmx_code == -200220 and e.value.code == "daq.daqmx"
        assert "reading the product type on Dev1" in e.value.message
        with pytest.raises(DaqError) as u, link.calls("resetting the device"):
            nidaqmx.system.Device("Dev1", grpc_options=link.options("")).reset_device()
        assert u.value.code == "daq.unsupported" and isinstance(u.value.__cause__, nidaqmx.errors.RpcError)
    finally:
        link.close()

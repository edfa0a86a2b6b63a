"""One owner per card whatever the link: the local library, ``127.0.0.1`` and ``localhost`` reach one card.

The card is the simulated PCI-6733 behind the simulated NI-DAQmx gRPC rt_server. The local
library is watched through nidaqmx's own interpreter: a spy on ``LibraryInterpreter`` counts
its constructions, and, where a test needs the local library to reach a card, routes it to
the simulated server through nidaqmx's gRPC interpreter (the same NI-DAQmx calls, the same
answers as the card gives), never to a real NI-DAQmx install.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import grpc
import nidaqmx
import nidaqmx._library_interpreter
import numpy as np
import pytest
from nidaqmx.grpc_session_options import GrpcSessionOptions
from nidaqmx.grpc_session_options import SessionInitializationBehavior as Init
from nidaqmx.stream_writers import AnalogMultiChannelWriter

from daqctl.drivers.base import Timing
from daqctl.drivers.nidaqmx.driver import NidaqmxDriver
from daqctl.drivers.ownership import CardInUse
from daqctl.rig.config import Rig
from daqctl.sim_backend.grpc_server import SimGrpcServer
from tests.conftest import wait_until

ROOT = Path(__file__).resolve().parents[3]
ALL = tuple(f"ao{i}" for i in range(8))


@pytest.fixture(autouse=True)
def _nothing_left(rt_server: SimGrpcServer) -> Iterator[None]:
    rt_server.faults.clear()
    yield
    left = [t.name for t in rt_server.sessions.tasks()], rt_server.sessions.reservations()
    for t in rt_server.sessions.reset():
        t.abort()
    assert left == ([], {}), f"left on the server: {left}"


class LibrarySpy:
    """Counts what the local NI-DAQmx library is asked to do; routes it to ``route`` (a gRPC channel) if given."""

    def __init__(self, route: grpc.Channel | None = None) -> None:
        self.constructed = 0
        self.route = route

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        self.constructed += 1
        if self.route is None:
            raise nidaqmx.errors.DaqNotFoundError("the local NI-DAQmx library is not installed on this test machine")
        from nidaqmx._grpc_interpreter import GrpcStubInterpreter

        return GrpcStubInterpreter(GrpcSessionOptions(self.route, "", initialization_behavior=Init.AUTO))


@pytest.fixture
def spy(monkeypatch: pytest.MonkeyPatch) -> LibrarySpy:
    s = LibrarySpy()
    monkeypatch.setattr(nidaqmx._library_interpreter, "LibraryInterpreter", s)
    return s


def _driver(rig: Rig, address: str | None, **kw: Any) -> NidaqmxDriver:
    return NidaqmxDriver(rig.daq, grpc_address=address, exit_handlers=False, rig_name=rig.name, **kw)


def test_the_local_library_is_refused_by_the_lock_of_a_device_server_on_this_machine(
    rt_server: SimGrpcServer, rig: Rig, spy: LibrarySpy
) -> None:
    held = _driver(rig, rt_server.address, program="daqctl serve")
    held.open()
    try:
        for address in (None, f"localhost:{rt_server.address.rsplit(':', 1)[1]}"):
            with pytest.raises(CardInUse, match=r"card Dev1 is in use by daqctl serve on .* \(rig daa-2x2, pid \d+\)"):
                _driver(rig, address).open()
        assert spy.constructed == 0  # refused by the lock, before the local library was loaded
    finally:
        held.close()
    assert held.device_key == _driver(rig, None).device_key


def test_the_services_journal_names_its_old_owner_whatever_address_reached_the_card(
    rt_server: SimGrpcServer, rig: Rig, tmp_path: Path
) -> None:
    class Journal:  # the OwnerJournal protocol, as daqctl.service.journal.Journal keeps it
        def __init__(self) -> None:
            self.kv: dict[str, str | None] = {}

        def nidaqmx_owner(self, device_key: str) -> str | None:
            return self.kv.get(device_key)

        def set_nidaqmx_owner(self, device_key: str, owner_id: str | None) -> None:
            self.kv[device_key] = owner_id

    journal = Journal()
    first = _driver(rig, rt_server.address, owner_journal=journal)
    first.open()
    v = np.full((8, 300_000), 1.0)
    v[:, -1] = 0.0
    first.configure(Timing(ALL, 100_000.0, 300_000))
    first.write(v)
    first.start()
    assert wait_until(lambda: not rt_server.card.all_zero(), 5.0)
    assert rt_server.card.output_levels()["ao0"] == 1.0
    # As if the service died: the OS drops its lock, nothing is cleaned on the rt_server.
    assert first._device_lock is not None
    first._device_lock.release(forget=True)
    first._grpc_channel.close()
    # Restarted with the server written another way, in another lock directory (a wiped /tmp):
    # only the journal proves the old owner gone, under the card's one key.
    port = rt_server.address.rsplit(":", 1)[1]
    second = _driver(rig, f"localhost:{port}", owner_journal=journal, lock_directory=tmp_path)
    second.open()
    try:
        assert rt_server.card.all_zero()
        assert second.owner is not None and journal.nidaqmx_owner(second.device_key) == second.owner.id
    finally:
        second.close()


def test_the_local_library_consults_ni_daqmx_s_reservation_of_the_channels(
    rt_server: SimGrpcServer, rig: Rig, monkeypatch: pytest.MonkeyPatch
) -> None:
    channel = grpc.insecure_channel(rt_server.address)
    route = LibrarySpy(channel)
    monkeypatch.setattr(nidaqmx._library_interpreter, "LibraryInterpreter", route)
    other = None
    try:
        # Free: the local library opens the card and writes 0 V (through the routed interpreter).
        local = _driver(rig, None)
        local.open()
        assert route.constructed > 0 and rt_server.card.all_zero()
        local.close()
        # Another program on this PC drives the card through NI-DAQmx (not daqctl: no lock, no record).
        opts = GrpcSessionOptions(channel, "labview vi", initialization_behavior=Init.INITIALIZE_SERVER_SESSION)
        other = nidaqmx.Task("labview vi", grpc_options=opts)
        other.ao_channels.add_ao_voltage_chan("Dev1/ao0:7", min_val=-10.0, max_val=10.0)
        other.timing.cfg_samp_clk_timing(1_000.0, samps_per_chan=20_000)  # 20 s: it plays throughout
        writer = AnalogMultiChannelWriter(other.out_stream, auto_start=False)
        writer.write_many_sample(np.full((8, 20_000), 2.0))
        other.start()
        assert wait_until(lambda: not rt_server.card.all_zero(), 5.0)
        assert rt_server.card.output_levels()["ao0"] == 2.0
        with pytest.raises(CardInUse, match=r"card Dev1 is in use by another NI-DAQmx task on this PC"):
            _driver(rig, None).open()
        assert rt_server.card.output_levels()["ao0"] == 2.0  # the other program's generation, untouched
    finally:
        if other is not None:
            other.close()
        channel.close()

"""The simulated NI device server (gRPC, in this process) the driver, CLI and watchdog unit tests talk to.

One per test module (module scope): a module's tests share its sessions and reservations, and
each module's own autouse fixture says what must be left on it after a test.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from daqctl.rig.config import Rig
from daqctl.sim_backend.grpc_server import SimGrpcServer, start_server


@pytest.fixture(scope="module")
def rig(rig_2x2: Rig) -> Rig:
    """The 2×2 rig the device server simulates."""
    return rig_2x2


@pytest.fixture(scope="module")
def server(rig: Rig) -> Iterator[SimGrpcServer]:
    """Virtual time: a generation plays as fast as the server can."""
    srv = start_server(rig, physics=False)
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def rt_server(rig: Rig) -> Iterator[SimGrpcServer]:
    """Real time: the simulated card plays at wall-clock pace (a kill or a cancel lands while it plays)."""
    srv = start_server(rig, speed=1.0, physics=False)
    yield srv
    srv.stop()

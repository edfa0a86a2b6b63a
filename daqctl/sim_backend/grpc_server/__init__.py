"""A simulated NI gRPC Device Server for NI-DAQmx, as unkind as NI's and the card.

CI machines have no card and no NI driver, and a mocked ``nidaqmx`` would test
nothing. This server speaks NI's own protocols (``nidaqmx_grpc.NiDAQmx`` and
``nidevice_grpc.SessionUtilities``, from the stubs that ship with nidaqmx[grpc]),
so the real ``nidaqmx`` client and
:class:`~daqctl.drivers.nidaqmx.driver.NidaqmxDriver` run unchanged against it
over a real gRPC channel, and every sample they write is played by a simulated
card (and so reaches the physics attached to it).

Its parts:

* :mod:`.servicer`: the protobuf adapter (decode, ask, encode; NI's error convention);
* :mod:`.model`: the DAQmx tasks, their buffers, the session repository and reservations;
* :mod:`.generation`: the thread that plays a started generation on the card's clock;
* :mod:`.card`: the card's outputs, which hold their last value;
* :mod:`.faults`: what tests inject (RPC errors, underflow, lost device, stalled clock, failing zeros);
* :mod:`.probe`: ``daqctl.sim.v1.Probe``, what the outputs are now (``daqctl sim-probe``);
* :mod:`.server`: start it, with TLS on request.

Unkind on purpose: abort, stop, clear, an underflow, a server shutdown and a
client that vanishes leave the outputs at their last value and the sessions in
place; only a client's own writes change the outputs.
"""

from daqctl.sim_backend.grpc_server.server import ServerTls, SimGrpcServer, serve, start_server
from daqctl.sim_backend.grpc_server.servicer import IMPLEMENTED_RPCS

__all__ = ["IMPLEMENTED_RPCS", "ServerTls", "SimGrpcServer", "serve", "start_server"]

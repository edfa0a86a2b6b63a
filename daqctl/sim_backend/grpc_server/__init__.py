"""A simulated NI gRPC Device Server for NI-DAQmx, as unkind as NI's and the card.

CI machines have no card and no NI driver, and a mocked ``nidaqmx`` would test nothing: this server speaks NI's
own protocols, so the real client and the driver run unchanged against it and every sample reaches a simulated
card. Only a client's own writes change the outputs. How: docs/internals/drivers.md."""

from daqctl.sim_backend.grpc_server.server import ServerTls, SimGrpcServer, serve, start_server
from daqctl.sim_backend.grpc_server.servicer import IMPLEMENTED_RPCS

__all__ = ["IMPLEMENTED_RPCS", "ServerTls", "SimGrpcServer", "serve", "start_server"]

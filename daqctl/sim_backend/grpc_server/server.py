"""Start the simulated NI-DAQmx gRPC device server (``daqctl sim-grpc-server``), optionally with TLS."""

from __future__ import annotations

import logging
import math
from concurrent import futures
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import grpc
import numpy as np
import session_pb2_grpc
from nidaqmx._stubs import nidaqmx_pb2_grpc as pb_grpc

from daqctl.drivers.cards import card_roles
from daqctl.drivers.pci6733 import require_one_card
from daqctl.errors import ConfigError, DaqError
from daqctl.rig import Rig
from daqctl.sim_backend.grpc_server._routes import Routes
from daqctl.sim_backend.grpc_server.card import SimCard, SimClock
from daqctl.sim_backend.grpc_server.faults import FaultInjector
from daqctl.sim_backend.grpc_server.model import SessionRepository
from daqctl.sim_backend.grpc_server.probe import probe_handler
from daqctl.sim_backend.grpc_server.servicer import SessionUtilitiesServicer, SimDaqmxServicer
from daqctl.sim_backend.simdaq import pci6733_capabilities

if TYPE_CHECKING:
    from daqctl.sim_backend.physics import ArrayPlant

log = logging.getLogger(__name__)

#: gRPC's default message limit, kept on purpose: a client must split long writes.
MAX_MESSAGE_BYTES = 4 * 1024 * 1024


@dataclass(frozen=True)
class ServerTls:
    """The server's certificate and key (PEM files), and optionally the CA its clients must present."""

    cert_path: Path
    key_path: Path
    client_ca_path: Path | None = None

    def credentials(self) -> grpc.ServerCredentials:
        """gRPC server credentials; mutual TLS when a client CA is given."""
        try:
            cert = self.cert_path.read_bytes()
            key = self.key_path.read_bytes()
            client_ca = self.client_ca_path.read_bytes() if self.client_ca_path is not None else None
        except OSError as e:
            raise ConfigError(f"{e.filename}: cannot read TLS file: {e.strerror}", code="config.tls") from None
        return grpc.ssl_server_credentials(
            [(key, cert)], root_certificates=client_ca, require_client_auth=client_ca is not None
        )


class SimGrpcServer:
    """A running simulated device server: ``.port``, ``.card`` (the master's), ``.cards``, ``.faults``, ``.stop()``."""

    def __init__(
        self,
        server: Any,
        host: str,
        port: int,
        card: SimCard,
        sessions: SessionRepository,
        faults: FaultInjector,
        servicer: SimDaqmxServicer,
        plant: Any = None,
        cards: dict[str, SimCard] | None = None,
    ) -> None:
        self._server = server
        self.host = host
        self.port = port
        self.card = card
        self.sessions = sessions
        self.faults = faults
        self.servicer = servicer
        #: The physics of the array and plate the card drives (``None`` without ``[physics]``).
        self.plant = plant
        #: Every device's card, master first (one: ``{device: card}``).
        self.cards = cards if cards is not None else {card.name: card}
        #: The trigger lines between the cards.
        self.routes: Routes = servicer.routes

    @property
    def address(self) -> str:
        """``host:port`` to pass to ``--grpc``."""
        host = "127.0.0.1" if self.host in ("0.0.0.0", "[::]", "") else self.host
        return f"{host}:{self.port}"

    def stop(self, grace_s: float = 0.5) -> None:
        """Stop serving. Generations stop where they are; the card keeps its last value."""
        for task in self.sessions.tasks():
            task.abort()
        self._server.stop(grace_s).wait(timeout=5.0)

    def wait(self, timeout_s: float | None = None) -> bool:
        """Block until the server stops."""
        return bool(self._server.wait_for_termination(timeout_s))


def start_server(
    rig: Rig,
    *,
    host: str = "127.0.0.1",
    port: int = 0,
    speed: float = math.inf,
    physics: bool = True,
    record: bool = True,
    tls: ServerTls | None = None,
    rtsi_cable: tuple[str, ...] | None = None,
) -> SimGrpcServer:
    """Start a simulated NI-DAQmx gRPC device server for ``rig``'s cards.

    One server answers for every card of the rig, as NI's answers for every device of its PC;
    each device is a simulated PCI-6733 of its own, all on one device clock, the RTSI cable
    between them modelled (:mod:`._routes`).

    Args:
        rig: The rig (its ``[daq]`` table: device name, model, range, rate).
        host: Address to bind; 127.0.0.1 by default (``"[::]"`` or ``0.0.0.0`` to accept remote clients).
        port: TCP port; 0 picks a free one (read ``.port``).
        speed: ``math.inf`` for virtual time, 1.0 for real time.
        physics: When the rig has a ``[physics]`` table, attach the simulated array and plate, and
            answer ``daqctl.sim.v1.Plant`` beside NI's services.
        record: Keep the played samples on the server's card (tests); ``serve`` runs without.
        tls: Serve TLS (mutual TLS with a client CA) instead of plain TCP.
        rtsi_cable: The devices the RTSI cable registered in NI MAX joins (default: every card);
            a route to a card off it is refused with DAQmx's -89125.

    Returns:
        The running server.

    Raises:
        ConfigError: a card is asked for channels one PCI-6733 does not have.
    """
    roles = card_roles(rig.daq)
    for role in roles:
        require_one_card(rig.daq, where=f"the simulated NI device server ({role.device})", role=role)
    clock = SimClock(speed)
    cards = {
        role.device: SimCard(pci6733_capabilities(rig.daq), record=record, clock=clock, name=role.device)
        for role in roles
    }
    card = cards[roles[0].device]
    plant = _attach_plant(rig, card, several=len(cards) > 1) if physics and rig.physics is not None else None
    sessions = SessionRepository()
    faults = FaultInjector()
    routes = Routes(tuple(cards), rtsi_cable)
    daqmx = SimDaqmxServicer(
        card, sessions, faults, device=rig.daq.device, product_type=rig.daq.model, cards=cards, routes=routes
    )
    utilities = SessionUtilitiesServicer(card, sessions, faults, rig.daq.device, cards=cards)
    server = grpc.server(
        futures.ThreadPoolExecutor(max_workers=16, thread_name_prefix="sim-grpc"),
        options=[("grpc.max_receive_message_length", MAX_MESSAGE_BYTES)],
    )
    pb_grpc.add_NiDAQmxServicer_to_server(daqmx, server)
    session_pb2_grpc.add_SessionUtilitiesServicer_to_server(utilities, server)
    handlers = [probe_handler(card, sessions, cards)]
    if plant is not None:
        from daqctl.sim_backend.plant_service import plant_handler

        handlers.append(plant_handler(plant, card))
    server.add_generic_rpc_handlers(tuple(handlers))
    where = f"{host}:{port}"
    bound = server.add_secure_port(where, tls.credentials()) if tls is not None else server.add_insecure_port(where)
    if bound == 0:
        raise DaqError(f"cannot bind the simulated gRPC server to {where}", code="daq.grpc_bind")
    server.start()
    log.info(
        "simulated NI-DAQmx gRPC server for %s (%s) on %s:%d%s",
        ", ".join(cards),
        rig.daq.model,
        host,
        bound,
        " (TLS)" if tls else "",
    )
    return SimGrpcServer(server, host, bound, card, sessions, faults, daqmx, plant, cards)


def _attach_plant(rig: Rig, card: SimCard, *, several: bool) -> ArrayPlant | None:
    """The rig's plant listening to ``card``, compiled before any client connects (``None`` for several cards).

    A cold compile (numba, force maps) inside a generation would outlast the client's wait
    timeout, so a throwaway plant is run first. The plant integrates one stream of every
    channel's samples, and several cards each play their own: not simulated behind this server
    yet, so no plate is reported (as a real server reports none).
    """
    if several:
        log.warning("several cards: the simulated device server attaches no plant (no plate motion reported)")
        return None
    from daqctl.sim_backend.physics import ArrayPlant

    ArrayPlant(rig).on_played(
        0.0, rig.daq.sample_rate_hz, tuple(rig.daq.channels), np.zeros((len(rig.daq.channels), 64))
    )
    plant = ArrayPlant(rig)
    card.add_listener(plant.on_played)
    return plant


def serve(
    rig: Rig, host: str = "127.0.0.1", port: int = 31763, *, speed: float = math.inf, tls: ServerTls | None = None
) -> None:
    """Run the simulated device server until interrupted (``daqctl sim-grpc-server``)."""
    srv = start_server(rig, host=host, port=port, speed=speed, record=False, tls=tls)
    print(
        f"simulated NI-DAQmx gRPC server: {rig.daq.model} as {', '.join(srv.cards)} on {host}:{srv.port}"
        f"{' (TLS)' if tls else ''}",
        flush=True,
    )
    try:
        srv.wait()
    except KeyboardInterrupt:
        pass
    finally:
        srv.stop()

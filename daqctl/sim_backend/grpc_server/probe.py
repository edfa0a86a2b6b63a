"""``daqctl.sim.v1.Probe``: what the simulated cards output right now, and which sessions the server holds.

A voltmeter on the simulated card: tests and users see whether the outputs
are at 0 V because a client made them so, not because the simulator was kind
(it never is). JSON messages over gRPC generic handlers, beside NI's services
on the same port, like ``daqctl.sim.v1.Plant``. A real NI device server answers
``UNIMPLEMENTED``: its card can only be measured with a voltmeter.
"""

from __future__ import annotations

import json
from typing import Any

import grpc

from daqctl.errors import DaqError
from daqctl.sim_backend.grpc_server.card import SimCard
from daqctl.sim_backend.grpc_server.model import SessionRepository

SERVICE = "daqctl.sim.v1.Probe"


def _encode(obj: Any) -> bytes:
    return json.dumps(obj).encode()


def _decode(data: bytes) -> Any:
    return json.loads(data) if data else {}


def _device_entry(card: SimCard) -> dict[str, Any]:
    return {
        "outputs_v": card.output_levels(),
        "zero_changes": [[t, z] for t, z in card.zero_change_log()],
        "start_sample": card.start_sample,
    }


def snapshot(card: SimCard, sessions: SessionRepository, cards: dict[str, SimCard] | None = None) -> dict[str, Any]:
    """``{"outputs_v": {...}, "sessions": [...], "reservations": {...}, "zero_changes": [...], "devices": {...}}``.

    ``zero_changes``: ``[wall time, all at 0 V]`` each time the card's outputs reached 0 V on
    every channel or left it (:attr:`SimCard.zero_changes`), oldest first. ``devices``: each
    device's own outputs, zero changes and ``start_sample`` (:attr:`SimCard.start_sample`: the
    sample index its last generation started on; cards started by one start edge share it). With
    several devices (``cards``) ``outputs_v`` names every card's channels as the rig does
    (``Dev2/ao3``) and the top-level ``zero_changes`` is left out: each card has its own.
    """
    every = cards if cards is not None else {card.name: card}
    answer: dict[str, Any] = {
        "sessions": [
            {
                "name": t.name,
                "device": t.device,
                "channels": list(t.channels),
                "state": t.state(),
                "samples_generated": t.samples_generated(),
                # What the client's CfgSampClkTiming, CfgDigEdgeStartTrig and ExportSignal asked for.
                "sample_clock_source": t.clock_source,
                "start_trigger_source": t.start_trigger,
                "exports": dict(t.exports),
                "start_order": t.start_order,
            }
            for t in sessions.tasks()
        ],
        "reservations": sessions.reservations(),
        "devices": {name: _device_entry(c) for name, c in every.items()},
    }
    if len(every) == 1:
        answer["outputs_v"] = card.output_levels()
        answer["zero_changes"] = [[t, z] for t, z in card.zero_change_log()]
    else:
        answer["outputs_v"] = {f"{name}/{ch}": v for name, c in every.items() for ch, v in c.output_levels().items()}
    return answer


def probe_handler(
    card: SimCard, sessions: SessionRepository, cards: dict[str, SimCard] | None = None
) -> grpc.GenericRpcHandler:
    """The ``daqctl.sim.v1.Probe`` service (one method, ``Outputs``)."""

    def outputs(request: Any, context: Any) -> dict[str, Any]:
        return snapshot(card, sessions, cards)

    return grpc.method_handlers_generic_handler(
        SERVICE,
        {
            "Outputs": grpc.unary_unary_rpc_method_handler(
                outputs, request_deserializer=_decode, response_serializer=_encode
            )
        },
    )


def read_probe(channel: grpc.Channel, *, timeout_s: float = 5.0, where: str = "the server") -> dict[str, Any]:
    """Ask a simulated device server what its card outputs and which sessions it holds.

    Raises:
        DaqError: the server does not answer the probe (``daq.no_probe``: a real NI server, or
            not daqctl's), or cannot be reached (``daq.device_lost``).
    """
    call = channel.unary_unary(f"/{SERVICE}/Outputs", request_serializer=_encode, response_deserializer=_decode)
    try:
        answer: dict[str, Any] = call({}, timeout=timeout_s)
    except grpc.RpcError as e:
        code = e.code() if isinstance(e, grpc.Call) else None
        if code == grpc.StatusCode.UNIMPLEMENTED:
            raise DaqError(
                f"{where} does not answer {SERVICE}: it is not daqctl's simulated device server "
                "(a real card is measured with a voltmeter, not probed)",
                code="daq.no_probe",
            ) from None
        name = code.name if code is not None else type(e).__name__
        raise DaqError(f"{where} did not answer the probe: gRPC {name}", code="daq.device_lost") from None
    return answer

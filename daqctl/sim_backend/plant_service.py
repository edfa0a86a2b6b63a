"""The simulated plant, reachable beside the simulated NI-DAQmx gRPC device server.

NI's gRPC protocol carries samples, not physics: so that a run over the simulated server reports the same plate
motion as ``--backend sim``, the server also answers ``daqctl.sim.v1.Plant`` on the same port.
How: docs/internals/simulator.md."""

from __future__ import annotations

import json
import logging
from typing import Any, Protocol

import grpc
import numpy as np
from numpy.typing import NDArray

log = logging.getLogger(__name__)

SERVICE = "daqctl.sim.v1.Plant"


def _encode(obj: Any) -> bytes:
    return json.dumps(obj).encode()


def _decode(data: bytes) -> Any:
    return json.loads(data) if data else {}


class _Clocked(Protocol):
    @property
    def generation_start_s(self) -> float | None: ...


def plant_handler(plant: Any, card: _Clocked) -> grpc.GenericRpcHandler:
    """The ``daqctl.sim.v1.Plant`` service over ``plant`` (an ArrayPlant) driven by ``card``."""

    def status(request: Any, context: Any) -> dict[str, Any]:
        x, y, turn = plant.plate_pose()
        return {
            "generation_start_s": card.generation_start_s,
            "plate_position_um": [x, y],
            "plate_rotation_mrad": turn,
            "corners": plant.corners(),
        }

    def camera(request: Any, context: Any) -> dict[str, Any]:
        # One reading, one draw of the camera's noise: as in-process, a call is one photograph.
        return {"camera_position_um": list(plant.camera_position_um())}

    def positions_at(request: Any, context: Any) -> dict[str, Any]:
        times = np.asarray(request.get("times_s", []), dtype=np.float64)
        if times.size > 1_000_000 or not np.isfinite(times).all():
            context.abort(grpc.StatusCode.INVALID_ARGUMENT, "times_s: at most 1e6 finite times")
        x, y = plant.positions_at_um(times)
        return {"x_um": np.asarray(x).tolist(), "y_um": np.asarray(y).tolist()}

    def forget_before(request: Any, context: Any) -> dict[str, Any]:
        t_s = request.get("t_s")
        if not isinstance(t_s, (int, float)) or isinstance(t_s, bool) or not np.isfinite(t_s):
            context.abort(grpc.StatusCode.INVALID_ARGUMENT, "t_s: a finite device time")
        plant.forget_before(float(t_s))
        return {}

    def unary(fn: Any) -> grpc.RpcMethodHandler:
        return grpc.unary_unary_rpc_method_handler(fn, request_deserializer=_decode, response_serializer=_encode)

    return grpc.method_handlers_generic_handler(
        SERVICE,
        {
            "Status": unary(status),
            "Camera": unary(camera),
            "PositionsAt": unary(positions_at),
            "ForgetBefore": unary(forget_before),
        },
    )


class RemotePlant:
    """Client of ``daqctl.sim.v1.Plant``: the plant of a simulated device server, read over gRPC."""

    def __init__(self, channel: grpc.Channel, *, timeout_s: float = 5.0) -> None:
        self._channel = channel
        self._timeout_s = timeout_s
        self._status = self._channel.unary_unary(
            f"/{SERVICE}/Status", request_serializer=_encode, response_deserializer=_decode
        )
        self._positions = self._channel.unary_unary(
            f"/{SERVICE}/PositionsAt", request_serializer=_encode, response_deserializer=_decode
        )
        self._camera = self._channel.unary_unary(
            f"/{SERVICE}/Camera", request_serializer=_encode, response_deserializer=_decode
        )
        self._forget = self._channel.unary_unary(
            f"/{SERVICE}/ForgetBefore", request_serializer=_encode, response_deserializer=_decode
        )

    @classmethod
    def connect(cls, channel: grpc.Channel, *, timeout_s: float = 2.0, where: str = "") -> RemotePlant | None:
        """The server's plant over ``channel`` (closed with it), or ``None`` when it has none (a real NI server)."""
        remote = cls(channel, timeout_s=timeout_s)
        try:
            remote.status()
        except grpc.RpcError as e:
            code = e.code() if isinstance(e, grpc.Call) else e
            log.info("no simulated plant at %s (%s): plate motion not reported", where or "the server", code)
            remote.close()
            return None
        return remote

    def close(self) -> None:
        """Close the channel."""
        self._channel.close()

    def status(self) -> dict[str, Any]:
        """Generation start time, plate position and rotation, MPM corners."""
        out: dict[str, Any] = self._status({}, timeout=self._timeout_s)
        return out

    @property
    def generation_start_s(self) -> float | None:
        """Server clock time of the last generation's first sample."""
        t = self.status()["generation_start_s"]
        return None if t is None else float(t)

    @property
    def first_block_s(self) -> float | None:
        """Same as :attr:`generation_start_s` (what plate_motion falls back on)."""
        return self.generation_start_s

    def positions_at_um(self, times_s: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Plate position at server-clock times, µm."""
        r = self._positions({"times_s": np.asarray(times_s, dtype=np.float64).tolist()}, timeout=self._timeout_s)
        return np.asarray(r["x_um"], dtype=np.float64), np.asarray(r["y_um"], dtype=np.float64)

    def plate_pose(self) -> tuple[float, float, float]:
        """True plate pose: x, y (µm) and turn about z (mrad), from one Status call."""
        st = self.status()
        x, y = st["plate_position_um"]
        return float(x), float(y), float(st["plate_rotation_mrad"])

    def camera_position_um(self) -> tuple[float, float]:
        """What the simulated camera reads, µm."""
        x, y = self._camera({}, timeout=self._timeout_s)["camera_position_um"]
        return float(x), float(y)

    def corners(self) -> dict[str, str]:
        """Each simulated MPM's corner."""
        return dict(self.status()["corners"])

    def forget_before(self, t_s: float) -> None:
        """Let the server's plant drop its history before server-clock time ``t_s`` (a run's, once reported).

        A server without the RPC (an older daqctl) keeps its own bounded history: logged, not raised.
        """
        try:
            self._forget({"t_s": float(t_s)}, timeout=self._timeout_s)
        except grpc.RpcError as e:
            code = e.code() if isinstance(e, grpc.Call) else e
            log.info("the device server's plant did not forget its history (%s)", code)

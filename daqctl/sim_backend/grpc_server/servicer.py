# ruff: noqa: N802  -- RPC handler names are fixed by NI's protos (CreateTask, WriteAnalogF64, Reserve, ...)
"""The protobuf adapter: NI's ``nidaqmx_grpc.NiDAQmx`` and ``nidevice_grpc.SessionUtilities`` services.

Each handler decodes a request, asks the device (:mod:`._device`), the task set-up
(:mod:`._setup`), the playback (:mod:`._playback`) or the session repository (:mod:`.model`),
and encodes the answer; errors follow NI's convention (:mod:`.errors`), faults are asked of the
:class:`~.faults.FaultInjector`. Every RPC not defined here answers ``UNIMPLEMENTED``
(:data:`IMPLEMENTED_RPCS`). What it keeps of the card and of NI's server:
docs/internals/drivers.md, "The simulated device server".
"""

from __future__ import annotations

import collections
import functools
import logging
from collections.abc import Callable
from typing import Any, TypeVar

import grpc
import numpy as np
import session_pb2
import session_pb2_grpc
from nidaqmx._stubs import nidaqmx_pb2 as pb
from nidaqmx._stubs import nidaqmx_pb2_grpc as pb_grpc
from session_pb2 import Session

from daqctl.sim_backend.grpc_server._device import SimDevice, SimDevices
from daqctl.sim_backend.grpc_server._playback import Playback, decode_block
from daqctl.sim_backend.grpc_server._routes import EDGE_RISING, Routes
from daqctl.sim_backend.grpc_server._setup import TaskSetup
from daqctl.sim_backend.grpc_server.card import SimCard
from daqctl.sim_backend.grpc_server.errors import NiError, ServerError, error_text
from daqctl.sim_backend.grpc_server.faults import FaultInjector
from daqctl.sim_backend.grpc_server.model import SessionRepository, SimTask

log = logging.getLogger(__name__)

DATA_LAYOUT_GROUP_BY_CHANNEL = 0

_R = TypeVar("_R")
_Handler = Callable[[Any, Any, Any], _R]


def _rpc(fn: _Handler[_R]) -> _Handler[_R]:
    """Wrap a handler: count it, ask the fault injector, map errors to NI's convention."""
    name = fn.__name__

    @functools.wraps(fn)
    def wrapper(self: _Servicer, request: Any, context: Any) -> _R:
        self.calls[name] += 1
        try:
            self.faults.before_rpc(name)
            return fn(self, request, context)
        except NiError as e:
            log.debug("%s -> DAQmx %d: %s", name, e.code, e.message)
            context.set_trailing_metadata((("ni-error", str(e.code)),))
            context.abort(grpc.StatusCode.UNKNOWN, e.message)
            raise  # context.abort raises; never reached
        except ServerError as e:
            log.debug("%s -> %s: %s", name, e.status.name, e.message)
            context.abort(e.status, e.message)
            raise

    return wrapper


def _attr(request: Any) -> int:
    return int(request.attribute_raw or request.attribute)


class _Servicer:
    """What both NI services share: the card, the sessions, the faults, a call counter."""

    def __init__(self, card: SimCard, sessions: SessionRepository, faults: FaultInjector) -> None:
        self.card = card
        self.sessions = sessions
        self.faults = faults
        self.calls: collections.Counter[str] = collections.Counter()


class SessionUtilitiesServicer(_Servicer, session_pb2_grpc.SessionUtilitiesServicer):
    """``nidevice_grpc.SessionUtilities``: reservations and server reset, as NI's server has them."""

    def __init__(
        self,
        card: SimCard,
        sessions: SessionRepository,
        faults: FaultInjector,
        device: str,
        cards: dict[str, SimCard] | None = None,
    ) -> None:
        super().__init__(card, sessions, faults)
        self.device = device
        #: Every device of the server and its card, master first (default: ``device`` alone).
        self.cards = cards if cards is not None else {device: card}

    @_rpc
    def Reserve(self, request: Any, context: Any) -> Any:
        """Grant the reservation, waiting while another client holds it (until the call's deadline)."""
        self.sessions.reserve(request.reservation_id, request.client_id, context.is_active)
        return session_pb2.ReserveResponse(is_reserved=True)

    @_rpc
    def IsReservedByClient(self, request: Any, context: Any) -> Any:
        """Whether that client holds that reservation."""
        held = self.sessions.is_reserved_by(request.reservation_id, request.client_id)
        return session_pb2.IsReservedByClientResponse(is_reserved=held)

    @_rpc
    def Unreserve(self, request: Any, context: Any) -> Any:
        """Release a reservation its holder names."""
        done = self.sessions.unreserve(request.reservation_id, request.client_id)
        return session_pb2.UnreserveResponse(is_unreserved=done)

    @_rpc
    def ResetServer(self, request: Any, context: Any) -> Any:
        """Close every session and drop every reservation; the card keeps its last value."""
        for task in self.sessions.reset():
            task.abort()
        return session_pb2.ResetServerResponse(is_server_reset=True)

    @_rpc
    def EnumerateDevices(self, request: Any, context: Any) -> Any:
        """Every simulated device."""
        devices = [
            session_pb2.DeviceProperties(name=name, model=card.capabilities.model, vendor="NI")
            for name, card in self.cards.items()
        ]
        return session_pb2.EnumerateDevicesResponse(devices=devices)


class SimDaqmxServicer(_Servicer, pb_grpc.NiDAQmxServicer):  # type: ignore[misc]  # base class is untyped
    """``nidaqmx_grpc.NiDAQmx`` on the simulated card; unlisted RPCs are UNIMPLEMENTED.

    Args:
        card: The simulated card of ``device`` (the master's, in a rig of several cards).
        sessions: The session repository (shared with SessionUtilities).
        faults: Asked before every RPC, generation and on-demand write.
        device: The DAQmx device name (the rig's ``[daq].device``, the master).
        product_type: What every device reports itself as (the rig's ``[daq].model``).
        cards: Every device of the server and its card, master first (default: ``device`` alone).
        routes: The trigger lines between the cards (default: one RTSI cable joining them all).
    """

    def __init__(
        self,
        card: SimCard,
        sessions: SessionRepository,
        faults: FaultInjector,
        *,
        device: str,
        product_type: str,
        cards: dict[str, SimCard] | None = None,
        routes: Routes | None = None,
    ) -> None:
        super().__init__(card, sessions, faults)
        self.device = device
        self.product_type = product_type
        self.cards = cards if cards is not None else {device: card}
        self._devices = SimDevices(
            [SimDevice(c, faults, name=name, product_type=product_type) for name, c in self.cards.items()]
        )
        self._device = self._devices.first
        self.routes = routes if routes is not None else Routes(self._devices.names)
        self._setup = TaskSetup(self._devices)
        self._playback = Playback(self._devices, sessions, self.routes)

    def _task(self, request: Any) -> SimTask:
        return self.sessions.get(request.task.name)

    # ---- system and device -----------------------------------------------------------

    @_rpc
    def GetSystemInfoAttributeUInt32(self, request: Any, context: Any) -> Any:
        """Driver version parts."""
        return pb.GetSystemInfoAttributeUInt32Response(status=0, value=self._devices.system_uint32(_attr(request)))

    @_rpc
    def GetSystemInfoAttributeString(self, request: Any, context: Any) -> Any:
        """Device names."""
        return pb.GetSystemInfoAttributeStringResponse(status=0, value=self._devices.system_string(_attr(request)))

    @_rpc
    def GetDeviceAttributeString(self, request: Any, context: Any) -> Any:
        """Product type and AO physical channels."""
        value = self._devices.get(request.device_name).string(request.device_name, _attr(request))
        return pb.GetDeviceAttributeStringResponse(status=0, value=value)

    @_rpc
    def GetDeviceAttributeBool(self, request: Any, context: Any) -> Any:
        """Whether the device is simulated (it is)."""
        value = self._devices.get(request.device_name).boolean(request.device_name, _attr(request))
        return pb.GetDeviceAttributeBoolResponse(status=0, value=value)

    @_rpc
    def GetDeviceAttributeUInt32(self, request: Any, context: Any) -> Any:
        """Serial number (0 on the simulator)."""
        value = self._devices.get(request.device_name).uint32(request.device_name, _attr(request))
        return pb.GetDeviceAttributeUInt32Response(status=0, value=value)

    @_rpc
    def GetDeviceAttributeDouble(self, request: Any, context: Any) -> Any:
        """AO maximum update rate."""
        value = self._devices.get(request.device_name).double(request.device_name, _attr(request))
        return pb.GetDeviceAttributeDoubleResponse(status=0, value=value)

    @_rpc
    def GetErrorString(self, request: Any, context: Any) -> Any:
        """The text of a DAQmx error code."""
        return pb.GetErrorStringResponse(status=0, error_string=error_text(request.error_code))

    # ---- task lifetime and set-up -------------------------------------------------------

    @_rpc
    def CreateTask(self, request: Any, context: Any) -> Any:
        """Create a named session, or attach to the one of that name (per the initialization behavior)."""
        task, new = self.sessions.create(request.session_name, int(request.initialization_behavior))
        return pb.CreateTaskResponse(status=0, task=Session(name=task.name), new_session_initialized=new)

    @_rpc
    def ClearTask(self, request: Any, context: Any) -> Any:
        """Abort the task and forget the session; the card keeps its last value."""
        task = self._task(request)
        task.abort()
        self.sessions.remove(task.name)
        return pb.ClearTaskResponse(status=0)

    @_rpc
    def GetTaskAttributeString(self, request: Any, context: Any) -> Any:
        """Task name and channel names."""
        value = self._setup.task_string(self._task(request), _attr(request))
        return pb.GetTaskAttributeStringResponse(status=0, value=value)

    @_rpc
    def GetTaskAttributeUInt32(self, request: Any, context: Any) -> Any:
        """Number of channels."""
        value = self._setup.task_uint32(self._task(request), _attr(request))
        return pb.GetTaskAttributeUInt32Response(status=0, value=value)

    @_rpc
    def CreateAOVoltageChan(self, request: Any, context: Any) -> Any:
        """Add AO channels (``Dev1/ao0:3``, comma lists) with a range inside the card's."""
        self._setup.add_ao_channels(self._task(request), request.physical_channel, request.min_val, request.max_val)
        return pb.CreateAOVoltageChanResponse(status=0)

    @_rpc
    def SetChanAttributeString(self, request: Any, context: Any) -> Any:
        """A channel's description (``DAQmx_ChanDescr``)."""
        self._setup.set_description(self._task(request), request.channel, _attr(request), request.value)
        return pb.SetChanAttributeStringResponse(status=0)

    @_rpc
    def GetChanAttributeString(self, request: Any, context: Any) -> Any:
        """A channel's description."""
        value = self._setup.description(self._task(request), request.channel, _attr(request))
        return pb.GetChanAttributeStringResponse(status=0, value=value)

    @_rpc
    def GetChanAttributeInt32(self, request: Any, context: Any) -> Any:
        """A channel's type (analog output: the only kind the card has)."""
        value = self._setup.channel_type(self._task(request), request.channel, _attr(request))
        return pb.GetChanAttributeInt32Response(status=0, value_raw=value)

    @_rpc
    def CfgSampClkTiming(self, request: Any, context: Any) -> Any:
        """Hardware-timed finite generation on the onboard sample clock, or another card's (``source``)."""
        mode = int(request.sample_mode_raw or request.sample_mode)
        edge = int(request.active_edge_raw or request.active_edge or EDGE_RISING)
        self._setup.configure_timing(
            self._task(request), request.rate, mode, int(request.samps_per_chan), request.source, edge
        )
        return pb.CfgSampClkTimingResponse(status=0)

    @_rpc
    def CfgDigEdgeStartTrig(self, request: Any, context: Any) -> Any:
        """A digital edge start trigger (a slave card's: the master's start trigger, or an RTSI line)."""
        edge = int(request.trigger_edge_raw or request.trigger_edge or EDGE_RISING)
        self._setup.set_start_trigger(self._task(request), request.trigger_source, edge)
        return pb.CfgDigEdgeStartTrigResponse(status=0)

    @_rpc
    def ExportSignal(self, request: Any, context: Any) -> Any:
        """Export the AO sample clock or start trigger to a terminal (the master's, to an RTSI line)."""
        signal = int(request.signal_id_raw or request.signal_id)
        self._setup.export_signal(self._task(request), signal, request.output_terminal)
        return pb.ExportSignalResponse(status=0)

    @_rpc
    def SetWriteAttributeInt32(self, request: Any, context: Any) -> Any:
        """Regeneration mode."""
        task = self._task(request)
        self._setup.set_regeneration(task, _attr(request), int(request.value_raw or request.value))
        return pb.SetWriteAttributeInt32Response(status=0)

    @_rpc
    def GetWriteAttributeUInt32(self, request: Any, context: Any) -> Any:
        """Number of channels (the client checks the data against it) and space available."""
        value = self._setup.write_uint32(self._task(request), _attr(request))
        return pb.GetWriteAttributeUInt32Response(status=0, value=value)

    @_rpc
    def GetWriteAttributeUInt64(self, request: Any, context: Any) -> Any:
        """Total samples per channel generated."""
        value = self._setup.write_uint64(self._task(request), _attr(request))
        return pb.GetWriteAttributeUInt64Response(status=0, value=value)

    @_rpc
    def SetBufferAttributeUInt32(self, request: Any, context: Any) -> Any:
        """Output buffer size, samples per channel."""
        self._setup.set_buffer(self._task(request), _attr(request), int(request.value))
        return pb.SetBufferAttributeUInt32Response(status=0)

    @_rpc
    def GetBufferAttributeUInt32(self, request: Any, context: Any) -> Any:
        """Output buffer size."""
        value = self._setup.buffer(self._task(request), _attr(request))
        return pb.GetBufferAttributeUInt32Response(status=0, value=value)

    @_rpc
    def GetTimingAttributeDouble(self, request: Any, context: Any) -> Any:
        """Sample clock rate and its maximum."""
        value = self._setup.timing(self._task(request), _attr(request))
        return pb.GetTimingAttributeDoubleResponse(status=0, value=value)

    # ---- writing and running ----------------------------------------------------------

    @_rpc
    def WriteAnalogF64(self, request: Any, context: Any) -> Any:
        """Queue samples (timed task) or set the outputs now (on-demand task)."""
        task = self._task(request)
        n = int(request.num_samps_per_chan)
        grouped = (request.data_layout_raw or request.data_layout) == DATA_LAYOUT_GROUP_BY_CHANNEL
        block = decode_block(task, np.array(request.write_array, dtype=np.float64), n, grouped)
        self._playback.write(
            task, block, auto_start=request.auto_start, timeout_s=float(request.timeout), is_active=context.is_active
        )
        return pb.WriteAnalogF64Response(status=0, samps_per_chan_written=n)

    @_rpc
    def StartTask(self, request: Any, context: Any) -> Any:
        """Start the generation on the card's clock."""
        self._playback.start(self._task(request))
        return pb.StartTaskResponse(status=0)

    @_rpc
    def WaitUntilTaskDone(self, request: Any, context: Any) -> Any:
        """Block until the generation has ended on the card's clock, or time out (-200560)."""
        self._playback.wait(self._task(request), float(request.time_to_wait), context.is_active)
        return pb.WaitUntilTaskDoneResponse(status=0)

    @_rpc
    def IsTaskDone(self, request: Any, context: Any) -> Any:
        """Whether the generation has ended (an on-demand or idle task counts as done)."""
        return pb.IsTaskDoneResponse(status=0, is_task_done=self._playback.is_done(self._task(request)))

    @_rpc
    def StopTask(self, request: Any, context: Any) -> Any:
        """Stop: the generation ends where it is, the card holds its last value."""
        self._task(request).stop()
        return pb.StopTaskResponse(status=0)

    @_rpc
    def TaskControl(self, request: Any, context: Any) -> Any:
        """Start, stop, abort, unreserve; verify, commit and reserve do nothing on the simulator."""
        self._playback.control(self._task(request), int(request.action_raw or request.action))
        return pb.TaskControlResponse(status=0)


def implemented_rpcs(*classes: type) -> tuple[str, ...]:
    """RPC handler names a servicer class defines itself (every other one is UNIMPLEMENTED)."""
    return tuple(sorted(n for c in classes for n, v in vars(c).items() if callable(v) and n[:1].isupper()))


#: RPCs the simulated server answers; every other one is UNIMPLEMENTED.
IMPLEMENTED_RPCS: tuple[str, ...] = implemented_rpcs(SimDaqmxServicer, SessionUtilitiesServicer)

# ruff: noqa: N802  -- RPC handler names are fixed by NI's protos (CreateTask, WriteAnalogF64, Reserve, ...)
"""The protobuf adapter: NI's ``nidaqmx_grpc.NiDAQmx`` and ``nidevice_grpc.SessionUtilities`` services.

Each handler decodes a request, asks the task model (:mod:`.model`), the
generation (:mod:`.generation`) or the card (:mod:`.card`), and encodes the
answer. Errors follow NI's convention (:mod:`.errors`). Faults are asked of the
:class:`~.faults.FaultInjector` at fixed points and never decided here.

It implements the RPCs a finite and a streamed AO session, an on-demand task,
the driver's ownership record and ``daqctl doctor`` call
(:data:`IMPLEMENTED_RPCS`, confirmed by running the real client against it);
every other RPC answers ``UNIMPLEMENTED``, which the client reports as "not
supported by the NI gRPC Device Server".

What it keeps of the card and of NI's server: a PCI-6733 takes only an even
total number of samples per write (-200692 ``ODD_TOTAL_NUM_SAMPS_TO_WRITE``);
gRPC's 4 MiB receive limit is kept (set by the server), so a client must split
long writes; sessions outlive their client. It zeros nothing by itself: abort,
stop, clear, an underflow or a vanished client leave the card at its last value.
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
from nidaqmx.error_codes import DAQmxErrors
from nidaqmx.utils import unflatten_channel_string
from session_pb2 import Session

from daqctl.drivers.base import Volts
from daqctl.rig.config import coerced_rate_hz
from daqctl.sim_backend.grpc_server.card import SimCard
from daqctl.sim_backend.grpc_server.errors import NiError, ServerError, error_text
from daqctl.sim_backend.grpc_server.faults import FaultInjector
from daqctl.sim_backend.grpc_server.generation import Generation
from daqctl.sim_backend.grpc_server.model import MODE_FINITE, SessionRepository, SimTask

log = logging.getLogger(__name__)

# DAQmx attribute ids (nidaqmx/_task, system, _out_stream, _timing, channel sources).
ATTR_SYS_MAJOR = 0x1272
ATTR_SYS_MINOR = 0x1923
ATTR_SYS_UPDATE = 0x2F22
ATTR_SYS_DEV_NAMES = 0x193B
ATTR_TASK_NAME = 0x1276
ATTR_TASK_CHANNELS = 0x1273
ATTR_TASK_NUM_CHANS = 0x2181
ATTR_DEV_PRODUCT_TYPE = 0x0631
ATTR_DEV_SERIAL = 0x0632
ATTR_DEV_IS_SIMULATED = 0x22CA
ATTR_DEV_AO_MAX_RATE = 0x2997
ATTR_DEV_AO_PHYS_CHANS = 0x231E
ATTR_CHAN_DESCR = 0x1926
ATTR_CHAN_TYPE = 0x187F
CHAN_TYPE_AO = 10102
ATTR_WRITE_NUM_CHANS = 0x217E
ATTR_WRITE_SPACE_AVAIL = 0x1460
ATTR_WRITE_REGEN_MODE = 0x1453
ATTR_WRITE_TOTAL_GENERATED = 0x192B
ATTR_BUF_OUTPUT_SIZE = 0x186D
ATTR_TIMING_SAMP_CLK_RATE = 0x1344
ATTR_TIMING_SAMP_CLK_MAX_RATE = 0x22C8

REGEN_ALLOW = 10097
REGEN_DONT_ALLOW = 10158
TASK_ACTION_START, TASK_ACTION_STOP, TASK_ACTION_ABORT, TASK_ACTION_UNRESERVE = 0, 1, 6, 5
DATA_LAYOUT_GROUP_BY_CHANNEL = 0

#: Simulated driver version reported to clients (what ``System.driver_version`` reads).
SIM_DRIVER_VERSION = (25, 5, 0)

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


def _unsimulated(kind: str, attr: int) -> NiError:
    return NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, f"{kind} attribute 0x{attr:x} not simulated")


class _Servicer:
    """What both NI services share: the card, the sessions, the faults, a call counter."""

    def __init__(self, card: SimCard, sessions: SessionRepository, faults: FaultInjector) -> None:
        self.card = card
        self.sessions = sessions
        self.faults = faults
        self.calls: collections.Counter[str] = collections.Counter()


class SessionUtilitiesServicer(_Servicer, session_pb2_grpc.SessionUtilitiesServicer):
    """``nidevice_grpc.SessionUtilities``: reservations and server reset, as NI's server has them."""

    def __init__(self, card: SimCard, sessions: SessionRepository, faults: FaultInjector, device: str) -> None:
        super().__init__(card, sessions, faults)
        self.device = device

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
        """The one simulated device."""
        dev = session_pb2.DeviceProperties(name=self.device, model=self.card.capabilities.model, vendor="NI")
        return session_pb2.EnumerateDevicesResponse(devices=[dev])


class SimDaqmxServicer(_Servicer, pb_grpc.NiDAQmxServicer):  # type: ignore[misc]  # base class is untyped
    """``nidaqmx_grpc.NiDAQmx`` on the simulated card; unlisted RPCs are UNIMPLEMENTED.

    Args:
        card: The simulated card that plays every sample.
        sessions: The session repository (shared with SessionUtilities).
        faults: Asked before every RPC, generation and on-demand write.
        device: The DAQmx device name (the rig's ``[daq].device``).
        product_type: What the device reports itself as (the rig's ``[daq].model``).
    """

    def __init__(
        self, card: SimCard, sessions: SessionRepository, faults: FaultInjector, *, device: str, product_type: str
    ) -> None:
        super().__init__(card, sessions, faults)
        self.device = device
        self.product_type = product_type

    # ---- system and device -----------------------------------------------------------

    @_rpc
    def GetSystemInfoAttributeUInt32(self, request: Any, context: Any) -> Any:
        """Driver version parts."""
        values = dict(zip((ATTR_SYS_MAJOR, ATTR_SYS_MINOR, ATTR_SYS_UPDATE), SIM_DRIVER_VERSION, strict=True))
        attr = _attr(request)
        if attr not in values:
            raise _unsimulated("system", attr)
        return pb.GetSystemInfoAttributeUInt32Response(status=0, value=values[attr])

    @_rpc
    def GetSystemInfoAttributeString(self, request: Any, context: Any) -> Any:
        """Device names."""
        attr = _attr(request)
        if attr != ATTR_SYS_DEV_NAMES:
            raise _unsimulated("system", attr)
        return pb.GetSystemInfoAttributeStringResponse(status=0, value=self.device)

    def _check_device(self, name: str) -> None:
        if name != self.device:
            raise NiError(DAQmxErrors.INVALID_DEVICE_ID.value, f"Device identifier is invalid: {name!r}")
        self.faults.check_device()

    @_rpc
    def GetDeviceAttributeString(self, request: Any, context: Any) -> Any:
        """Product type and AO physical channels."""
        self._check_device(request.device_name)
        attr = _attr(request)
        if attr == ATTR_DEV_PRODUCT_TYPE:
            value = self.product_type
        elif attr == ATTR_DEV_AO_PHYS_CHANS:
            value = ", ".join(f"{self.device}/{c}" for c in self.card.channels)
        else:
            raise _unsimulated("device", attr)
        return pb.GetDeviceAttributeStringResponse(status=0, value=value)

    @_rpc
    def GetDeviceAttributeBool(self, request: Any, context: Any) -> Any:
        """Whether the device is simulated (it is)."""
        self._check_device(request.device_name)
        if _attr(request) != ATTR_DEV_IS_SIMULATED:
            raise _unsimulated("device", _attr(request))
        return pb.GetDeviceAttributeBoolResponse(status=0, value=True)

    @_rpc
    def GetDeviceAttributeUInt32(self, request: Any, context: Any) -> Any:
        """Serial number (0 on the simulator)."""
        self._check_device(request.device_name)
        if _attr(request) != ATTR_DEV_SERIAL:
            raise _unsimulated("device", _attr(request))
        return pb.GetDeviceAttributeUInt32Response(status=0, value=0)

    @_rpc
    def GetDeviceAttributeDouble(self, request: Any, context: Any) -> Any:
        """AO maximum update rate."""
        self._check_device(request.device_name)
        if _attr(request) != ATTR_DEV_AO_MAX_RATE:
            raise _unsimulated("device", _attr(request))
        return pb.GetDeviceAttributeDoubleResponse(status=0, value=self.card.capabilities.max_rate_hz)

    @_rpc
    def GetErrorString(self, request: Any, context: Any) -> Any:
        """The text of a DAQmx error code."""
        return pb.GetErrorStringResponse(status=0, error_string=error_text(request.error_code))

    # ---- task lifetime ---------------------------------------------------------------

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

    def _task(self, request: Any) -> SimTask:
        return self.sessions.get(request.task.name)

    @_rpc
    def GetTaskAttributeString(self, request: Any, context: Any) -> Any:
        """Task name and channel names."""
        task = self._task(request)
        attr = _attr(request)
        if attr == ATTR_TASK_NAME:
            value = task.name
        elif attr == ATTR_TASK_CHANNELS:
            value = ", ".join(f"{self.device}/{c}" for c in task.channels)
        else:
            raise _unsimulated("task", attr)
        return pb.GetTaskAttributeStringResponse(status=0, value=value)

    @_rpc
    def GetTaskAttributeUInt32(self, request: Any, context: Any) -> Any:
        """Number of channels."""
        task = self._task(request)
        if _attr(request) != ATTR_TASK_NUM_CHANS:
            raise _unsimulated("task", _attr(request))
        return pb.GetTaskAttributeUInt32Response(status=0, value=len(task.channels))

    @_rpc
    def CreateAOVoltageChan(self, request: Any, context: Any) -> Any:
        """Add AO channels (``Dev1/ao0:3``, comma lists) with a range inside the card's."""
        task = self._task(request)
        caps = self.card.capabilities
        if task.running:
            raise NiError(DAQmxErrors.CAN_NOT_PERFORM_OP_WHILE_TASK_RUNNING.value)
        if request.min_val < caps.min_v or request.max_val > caps.max_v or request.min_val >= request.max_val:
            raise NiError(
                DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value,
                f"AO range [{request.min_val}, {request.max_val}] V is not supported by the {self.product_type} "
                f"([{caps.min_v}, {caps.max_v}] V)",
            )
        added: list[str] = []
        for phys in unflatten_channel_string(request.physical_channel):
            dev, _, chan = phys.strip().partition("/")
            self._check_device(dev)
            if chan not in self.card.channels:
                raise NiError(
                    DAQmxErrors.PHYSICAL_CHAN_DOES_NOT_EXIST.value,
                    f"Physical channel {phys!r} does not exist on {self.device}",
                )
            if chan in task.channels or chan in added:
                raise NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, f"{phys} is already in the task")
            added.append(chan)
        task.channels.extend(added)
        return pb.CreateAOVoltageChanResponse(status=0)

    def _channel_of(self, task: SimTask, name: str) -> str:
        chan = name.strip().partition("/")[2] or name.strip()
        if chan not in task.channels:
            raise NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, f"channel {name!r} is not in task {task.name!r}")
        return chan

    @_rpc
    def SetChanAttributeString(self, request: Any, context: Any) -> Any:
        """A channel's description (``DAQmx_ChanDescr``)."""
        task = self._task(request)
        if _attr(request) != ATTR_CHAN_DESCR:
            raise _unsimulated("channel", _attr(request))
        task.descriptions[self._channel_of(task, request.channel)] = request.value
        return pb.SetChanAttributeStringResponse(status=0)

    @_rpc
    def GetChanAttributeString(self, request: Any, context: Any) -> Any:
        """A channel's description."""
        task = self._task(request)
        if _attr(request) != ATTR_CHAN_DESCR:
            raise _unsimulated("channel", _attr(request))
        value = task.descriptions.get(self._channel_of(task, request.channel), "")
        return pb.GetChanAttributeStringResponse(status=0, value=value)

    @_rpc
    def GetChanAttributeInt32(self, request: Any, context: Any) -> Any:
        """A channel's type (analog output: the only kind the card has)."""
        task = self._task(request)
        if _attr(request) != ATTR_CHAN_TYPE:
            raise _unsimulated("channel", _attr(request))
        self._channel_of(task, request.channel)
        return pb.GetChanAttributeInt32Response(status=0, value_raw=CHAN_TYPE_AO)

    @_rpc
    def CfgSampClkTiming(self, request: Any, context: Any) -> Any:
        """Hardware-timed finite generation on the onboard sample clock."""
        task = self._task(request)
        if task.running:
            raise NiError(DAQmxErrors.CAN_NOT_PERFORM_OP_WHILE_TASK_RUNNING.value)
        max_rate = self.card.capabilities.max_rate_hz
        if not 0 < request.rate <= max_rate:
            raise NiError(
                DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value,
                f"Sample clock rate {request.rate:g} Hz outside (0, {max_rate:g}] Hz",
            )
        if (request.sample_mode_raw or request.sample_mode) != MODE_FINITE:
            raise NiError(
                DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value,
                "the simulated server supports finite generations only (daqctl never runs continuous)",
            )
        if request.samps_per_chan < 2:
            raise NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, "samps_per_chan must be at least 2")
        task.timed = True
        # DAQmx coerces a rate the 20 MHz timebase cannot divide down to ("Clock Frequency
        # Coercion"); the coerced rate is what SampClkRate reads back and what the card plays.
        task.rate_hz = coerced_rate_hz(float(request.rate), self.card.capabilities.timebase_hz)
        task.samps_per_chan = int(request.samps_per_chan)
        task.pending = []
        task.pending_samples = 0
        task.generation = None
        task.stopped_count = 0
        return pb.CfgSampClkTimingResponse(status=0)

    @_rpc
    def SetWriteAttributeInt32(self, request: Any, context: Any) -> Any:
        """Regeneration mode."""
        task = self._task(request)
        value = request.value_raw or request.value
        if _attr(request) != ATTR_WRITE_REGEN_MODE or value not in (REGEN_ALLOW, REGEN_DONT_ALLOW):
            raise NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, f"write attribute 0x{_attr(request):x}={value}")
        task.regen_allowed = value == REGEN_ALLOW
        return pb.SetWriteAttributeInt32Response(status=0)

    @_rpc
    def GetWriteAttributeUInt32(self, request: Any, context: Any) -> Any:
        """Number of channels (the client checks the data against it) and space available."""
        task = self._task(request)
        attr = _attr(request)
        if attr == ATTR_WRITE_NUM_CHANS:
            value = len(task.channels)
        elif attr == ATTR_WRITE_SPACE_AVAIL:
            gen = task.generation
            value = task.buffer_samples - task.pending_samples if gen is None else gen.space()
        else:
            raise _unsimulated("write", attr)
        return pb.GetWriteAttributeUInt32Response(status=0, value=value)

    @_rpc
    def GetWriteAttributeUInt64(self, request: Any, context: Any) -> Any:
        """Total samples per channel generated."""
        task = self._task(request)
        if _attr(request) != ATTR_WRITE_TOTAL_GENERATED:
            raise _unsimulated("write", _attr(request))
        return pb.GetWriteAttributeUInt64Response(status=0, value=task.samples_generated())

    @_rpc
    def SetBufferAttributeUInt32(self, request: Any, context: Any) -> Any:
        """Output buffer size, samples per channel."""
        task = self._task(request)
        if _attr(request) != ATTR_BUF_OUTPUT_SIZE or request.value < 2:
            raise NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, f"buffer attribute 0x{_attr(request):x}")
        task.buf_size = int(request.value)
        return pb.SetBufferAttributeUInt32Response(status=0)

    @_rpc
    def GetBufferAttributeUInt32(self, request: Any, context: Any) -> Any:
        """Output buffer size."""
        task = self._task(request)
        if _attr(request) != ATTR_BUF_OUTPUT_SIZE:
            raise _unsimulated("buffer", _attr(request))
        return pb.GetBufferAttributeUInt32Response(status=0, value=task.buffer_samples)

    @_rpc
    def GetTimingAttributeDouble(self, request: Any, context: Any) -> Any:
        """Sample clock rate and its maximum."""
        task = self._task(request)
        attr = _attr(request)
        if attr == ATTR_TIMING_SAMP_CLK_RATE:
            value = task.rate_hz
        elif attr == ATTR_TIMING_SAMP_CLK_MAX_RATE:
            value = self.card.capabilities.max_rate_hz
        else:
            raise _unsimulated("timing", attr)
        return pb.GetTimingAttributeDoubleResponse(status=0, value=value)

    # ---- writing ---------------------------------------------------------------------

    @_rpc
    def WriteAnalogF64(self, request: Any, context: Any) -> Any:
        """Queue samples (timed task) or set the outputs now (on-demand task)."""
        task = self._task(request)
        nchan = len(task.channels)
        n = int(request.num_samps_per_chan)
        data = np.array(request.write_array, dtype=np.float64)
        if nchan == 0 or n < 1 or data.size != nchan * n:
            raise NiError(
                DAQmxErrors.WRITE_NUM_CHANS_MISMATCH.value, f"{data.size} values for {nchan} channel(s) x {n} sample(s)"
            )
        grouped = (request.data_layout_raw or request.data_layout) == DATA_LAYOUT_GROUP_BY_CHANNEL
        block = data.reshape(nchan, n) if grouped else data.reshape(n, nchan).T.copy()
        if not task.timed:
            self._write_on_demand(task, block)
            return pb.WriteAnalogF64Response(status=0, samps_per_chan_written=n)
        self.faults.check_device()
        if (nchan * n) % 2 and self.product_type == "PCI-6733":
            raise NiError(
                DAQmxErrors.ODD_TOTAL_NUM_SAMPS_TO_WRITE.value,
                f"{nchan} channel(s) x {n} sample(s) is odd; the {self.product_type} needs an even total",
            )
        gen = task.generation
        if gen is None:
            self._queue_before_start(task, block)
            if request.auto_start:
                self._start(task)
        else:
            gen.write(block, float(request.timeout), context.is_active)
        return pb.WriteAnalogF64Response(status=0, samps_per_chan_written=n)

    def _queue_before_start(self, task: SimTask, block: Volts) -> None:
        n = block.shape[1]
        if task.pending_samples + n > task.samps_per_chan:
            raise NiError(
                DAQmxErrors.INVALID_NUM_SAMPS_TO_WRITE.value,
                f"{task.pending_samples + n} samples exceed the {task.samps_per_chan} configured",
            )
        if task.pending_samples + n > task.buffer_samples:
            raise NiError(
                DAQmxErrors.SAMPLES_CAN_NOT_YET_BE_WRITTEN.value,
                f"buffer of {task.buffer_samples} samples full before start",
            )
        task.pending.append(block)
        task.pending_samples += n

    def _write_on_demand(self, task: SimTask, block: Volts) -> None:
        self.faults.before_on_demand_write()
        self.sessions.check_channels_free(task, task.channels)
        self.card.write_on_demand(task.channels, block[:, -1])

    # ---- running ---------------------------------------------------------------------

    @_rpc
    def StartTask(self, request: Any, context: Any) -> Any:
        """Start the generation on the card's clock."""
        self._start(self._task(request))
        return pb.StartTaskResponse(status=0)

    def _start(self, task: SimTask) -> None:
        if not task.timed:
            return
        if task.running:
            raise NiError(DAQmxErrors.CAN_NOT_PERFORM_OP_WHILE_TASK_RUNNING.value)
        if task.pending_samples == 0:
            raise NiError(DAQmxErrors.OUTPUT_BUFFER_EMPTY.value)
        self.faults.check_device()
        self.sessions.check_channels_free(task, task.channels)
        blocks = list(task.pending)
        total = task.samps_per_chan
        if task.regen_allowed and task.pending_samples < total:
            # Regeneration: the card repeats what is in the buffer until the count is reached
            # (a sequence shorter than its count plays again from its start), which is why the driver
            # turns it off.
            tiled = np.concatenate(blocks, axis=1)
            blocks = [np.tile(tiled, -(-total // task.pending_samples))[:, :total]]
        gen = Generation(
            self.card,
            self.faults,
            name=task.name,
            channels=tuple(task.channels),
            rate_hz=task.rate_hz,
            total=total,
            buffer_samples=task.buffer_samples,
            blocks=blocks,
        )
        task.pending = []
        task.pending_samples = 0
        task.generation = gen
        task.released = False
        gen.start()

    @_rpc
    def WaitUntilTaskDone(self, request: Any, context: Any) -> Any:
        """Block until the generation has ended on the card's clock, or time out (-200560)."""
        gen = self._task(request).generation
        if gen is not None:
            gen.wait(float(request.time_to_wait), context.is_active)
        return pb.WaitUntilTaskDoneResponse(status=0)

    @_rpc
    def IsTaskDone(self, request: Any, context: Any) -> Any:
        """Whether the generation has ended (an on-demand or idle task counts as done)."""
        gen = self._task(request).generation
        if gen is not None and not gen.running and gen.error is not None:
            raise gen.error
        return pb.IsTaskDoneResponse(status=0, is_task_done=gen is None or not gen.running)

    @_rpc
    def StopTask(self, request: Any, context: Any) -> Any:
        """Stop: the generation ends where it is, the card holds its last value."""
        task = self._task(request)
        task.stop()
        return pb.StopTaskResponse(status=0)

    @_rpc
    def TaskControl(self, request: Any, context: Any) -> Any:
        """Start, stop, abort, unreserve; verify, commit and reserve do nothing on the simulator."""
        task = self._task(request)
        action = request.action_raw or request.action
        if action == TASK_ACTION_START:
            self._start(task)
        elif action == TASK_ACTION_ABORT:
            task.abort()
        elif action in (TASK_ACTION_STOP, TASK_ACTION_UNRESERVE):
            task.stop()
        elif action not in (2, 3, 4):
            raise NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, f"task action {action}")
        return pb.TaskControlResponse(status=0)


def implemented_rpcs(*classes: type) -> tuple[str, ...]:
    """RPC handler names a servicer class defines itself (every other one is UNIMPLEMENTED)."""
    return tuple(sorted(n for c in classes for n, v in vars(c).items() if callable(v) and n[:1].isupper()))


#: RPCs the simulated server answers; every other one is UNIMPLEMENTED.
IMPLEMENTED_RPCS: tuple[str, ...] = implemented_rpcs(SimDaqmxServicer, SessionUtilitiesServicer)

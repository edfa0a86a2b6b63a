# ruff: noqa: N802  -- RPC handler names are fixed by NI's nidaqmx.proto (CreateTask, WriteAnalogF64, ...)
"""A simulated NI gRPC Device Server for NI-DAQmx, backed by :class:`SimDaq`.

CI machines have no card and no NI driver, and a mocked ``nidaqmx`` would test
nothing. This server speaks NI's own protocol (service ``nidaqmx_grpc.NiDAQmx``,
built from the stubs that ship inside ``nidaqmx``), so the real ``nidaqmx``
client and :class:`~daqctl.drivers.nidaqmx_driver.NidaqmxDriver` run unchanged
against it over a real gRPC channel, and every sample they write is played by a
:class:`SimDaq` (and so reaches the physics listeners attached to it).

It implements the subset of RPCs that a finite and a streamed AO session, the
driver's on-demand zero task and ``daqctl doctor`` call (:data:`IMPLEMENTED_RPCS`,
confirmed by running the real client against it). Every other RPC answers
``UNIMPLEMENTED``, which the client reports as "not supported by the NI gRPC
Device Server". Errors follow the real server's convention: ``StatusCode.UNKNOWN``,
the message as details and trailing metadata ``ni-error=<code>``.

What it models of the card and the real server:

* the card plays on its own clock: once started, a generation runs in a server
  thread whether or not the client is waiting (real time when ``speed`` is
  finite; virtual time otherwise, where a finite generation completes at start);
* the output buffer: a streamed writer blocks while the buffer is full and a
  non-regenerating generation whose buffer runs dry stops with -200290;
* a PCI-6733 takes only an even total number of samples per write (-200692,
  ``ODD_TOTAL_NUM_SAMPS_TO_WRITE``): 16-bit samples travel in 32-bit words;
* a running task reserves the channels: an on-demand write elsewhere fails -50103;
* gRPC's default 4 MiB receive limit is kept, so a client must split long writes;
* named sessions outlive their client; ``CreateTask`` with the same name attaches.

What it adds for safety and tests: when an RPC of a running task is cancelled
(the client process died or closed its channel) or a running generation is left
without RPCs for ``orphan_timeout_s``, the generation is aborted and the
simulated card is set to 0 V (the real card would underflow and hold its last
value, which is why the driver zeros on every exit path and the rig needs a
hardware backstop). On-demand writes must be 0 V: a non-zero static output is
refused, as daqctl never asks for one.
"""

from __future__ import annotations

import collections
import functools
import logging
import math
import threading
import time
from collections.abc import Callable
from concurrent import futures
from dataclasses import dataclass, field
from typing import Any, TypeVar

import grpc
import numpy as np
from nidaqmx._stubs import nidaqmx_pb2 as pb
from nidaqmx._stubs import nidaqmx_pb2_grpc as pb_grpc
from nidaqmx.error_codes import DAQmxErrors
from nidaqmx.utils import unflatten_channel_string
from session_pb2 import Session

from daqctl.config import Rig
from daqctl.drivers.base import GenerationState, Timing, Volts
from daqctl.errors import DaqctlError, DaqError
from daqctl.sim_backend.simdaq import Fault, SimDaq, pci6733_capabilities

log = logging.getLogger(__name__)

#: gRPC's default message limit, kept on purpose: a client must split long writes.
MAX_MESSAGE_BYTES = 4 * 1024 * 1024

# DAQmx attribute ids (nidaqmx/_task, system, _out_stream, _timing sources).
ATTR_SYS_MAJOR = 0x1272
ATTR_SYS_MINOR = 0x1923
ATTR_SYS_UPDATE = 0x2F22
ATTR_SYS_DEV_NAMES = 0x193B
ATTR_TASK_NAME = 0x1276
ATTR_TASK_CHANNELS = 0x1273
ATTR_TASK_NUM_CHANS = 0x2181
ATTR_TASK_COMPLETE = 0x1274
ATTR_DEV_PRODUCT_TYPE = 0x0631
ATTR_DEV_SERIAL = 0x0632
ATTR_DEV_IS_SIMULATED = 0x22CA
ATTR_DEV_AO_MAX_RATE = 0x2997
ATTR_DEV_AO_PHYS_CHANS = 0x231E
ATTR_WRITE_NUM_CHANS = 0x217E
ATTR_WRITE_SPACE_AVAIL = 0x1460
ATTR_WRITE_REGEN_MODE = 0x1453
ATTR_WRITE_TOTAL_GENERATED = 0x192B
ATTR_BUF_OUTPUT_SIZE = 0x186D
ATTR_TIMING_SAMP_CLK_RATE = 0x1344
ATTR_TIMING_SAMP_CLK_MAX_RATE = 0x22C8

REGEN_ALLOW = 10097
REGEN_DONT_ALLOW = 10158
MODE_FINITE = 10178
MODE_CONTINUOUS = 10123
TASK_ACTION_START, TASK_ACTION_STOP, TASK_ACTION_ABORT = 0, 1, 6
TASK_ACTION_UNRESERVE = 5
INIT_AUTO, INIT_NEW, INIT_ATTACH = 0, 1, 2
DATA_LAYOUT_GROUP_BY_CHANNEL = 0

#: Simulated driver version reported to clients (what ``System.driver_version`` reads).
SIM_DRIVER_VERSION = (25, 5, 0)

#: SimDaq faults the servicer can inject, and the DAQmx codes their errors carry.
FAULT_CODES: dict[Fault, int] = {
    Fault.WRITE_ERROR: DAQmxErrors.DAC_UNDERFLOW.value,  # -200018
    Fault.TIMEOUT: DAQmxErrors.WAIT_UNTIL_DONE_DOES_NOT_INDICATE_DONE.value,  # -200560
    Fault.DEVICE_LOST: DAQmxErrors.DEV_CANNOT_BE_ACCESSED.value,  # -201003
}

_NAMED_CODES: dict[int, str] = {
    -200018: "DAC conversion attempted before data to be converted was available (simulated).",
    -200077: "Requested value is not a supported value for this property.",
    -200088: "Task specified is invalid or does not exist.",
    -200089: "Task name specified conflicts with an existing task name.",
    -200170: "Physical channel specified does not exist on this device.",
    -200220: "Device identifier is invalid.",
    -200290: "The generation has stopped to prevent the regeneration of old samples.",
    -200292: "Some or all of the samples to write could not be written to the buffer yet.",
    -200462: "Generation cannot be started because the output buffer is empty.",
    -200479: "Specified operation cannot be performed while the task is running.",
    -200524: "Write cannot be performed, because the number of channels in the data does not match the task.",
    -200560: "Wait Until Done did not indicate that the task was done within the specified timeout.",
    -200692: "Total number of samples to write must be even for this device.",
    -201003: "Device cannot be accessed.",
    -201452: "The operation was aborted.",
    -50103: "The specified resource is reserved.",
}


class NiError(Exception):
    """A DAQmx error the server reports with ``StatusCode.UNKNOWN`` and ``ni-error=<code>``."""

    def __init__(self, code: int, message: str = "") -> None:
        self.code = int(code)
        self.message = message or _NAMED_CODES.get(self.code, f"DAQmx error {self.code}")
        super().__init__(f"{self.code}: {self.message}")


def _from_daqctl(e: DaqctlError) -> NiError:
    code = e.daqmx_code if isinstance(e, DaqError) and e.daqmx_code is not None else -200077
    return NiError(code, e.message)


@dataclass
class _Generation:
    """One started generation, played by its own thread on the SimDaq (the card's clock)."""

    timing: Timing
    buffer_samples: int
    blocks: collections.deque[Volts]
    written: int
    cond: threading.Condition = field(default_factory=threading.Condition)
    done: threading.Event = field(default_factory=threading.Event)
    error: NiError | None = None
    aborted: bool = False
    start_wall: float = 0.0
    fed: int = 0
    thread: threading.Thread | None = None

    @property
    def running(self) -> bool:
        return not self.done.is_set()


@dataclass
class _Task:
    name: str
    session_id: int
    channels: list[str] = field(default_factory=list)
    timed: bool = False
    rate_hz: float = 0.0
    sample_mode: int = MODE_FINITE
    samps_per_chan: int = 0
    regen_allowed: bool = True
    buf_size: int | None = None
    pending: list[Volts] = field(default_factory=list)
    pending_samples: int = 0
    generation: _Generation | None = None
    last_rpc_wall: float = field(default_factory=time.monotonic)
    inflight: int = 0


_R = TypeVar("_R")
_Handler = Callable[["SimDaqmxServicer", Any, Any], _R]


def _rpc(fn: _Handler[_R]) -> _Handler[_R]:
    """Wrap a handler: count it, fire injected errors, map errors to the NI convention."""
    name = fn.__name__

    @functools.wraps(fn)
    def wrapper(self: SimDaqmxServicer, request: Any, context: Any) -> _R:
        return self._dispatch(name, fn, request, context)

    return wrapper


class SimDaqmxServicer(pb_grpc.NiDAQmxServicer):  # type: ignore[misc]  # base class is untyped
    """The ``nidaqmx_grpc.NiDAQmx`` service on a :class:`SimDaq`; unlisted RPCs are UNIMPLEMENTED.

    Args:
        rig: The rig whose ``[daq]`` table names the device and its limits.
        simdaq: The simulated card that plays every sample (opened here, left open).
        orphan_timeout_s: A running generation with no RPC for this long is aborted (0 V).
    """

    def __init__(self, rig: Rig, simdaq: SimDaq, *, orphan_timeout_s: float = 10.0) -> None:
        self.rig = rig
        self.simdaq = simdaq
        self.device = rig.daq.device
        self.product_type: str = rig.daq.model
        self.card_channels = simdaq.capabilities.channels
        self.orphan_timeout_s = orphan_timeout_s
        self.calls: collections.Counter[str] = collections.Counter()
        #: On-demand writes of 0 V (the driver's zero task), in arrival order.
        self.zero_writes = 0
        self._tasks: dict[str, _Task] = {}
        self._next_id = 1
        self._unnamed = 0
        self._injected: dict[str, collections.deque[NiError]] = collections.defaultdict(collections.deque)
        self._lock = threading.RLock()
        self._closed = threading.Event()
        if simdaq.state is GenerationState.CLOSED:
            simdaq.open()
        self._watchdog = threading.Thread(target=self._watch_orphans, name="sim-grpc-orphans", daemon=True)
        self._watchdog.start()

    # ---- test controls -----------------------------------------------------------------

    def inject_error(self, rpc_name: str, code: int, message: str = "") -> None:
        """Make the next call of ``rpc_name`` (e.g. ``"WriteAnalogF64"``) fail with DAQmx ``code``."""
        self._injected[rpc_name].append(NiError(code, message or f"injected DAQmx error {code}"))

    def inject_fault(self, kind: Fault, *, at_sample: int = 0) -> int:
        """Arm a SimDaq fault for the next generation; return the DAQmx code clients will see.

        Raises:
            ValueError: the fault has no DAQmx equivalent (a converter fault is not DAQmx's to report).
        """
        if kind not in FAULT_CODES:
            raise ValueError(f"{kind.value} has no NI-DAQmx error code; inject it on the SimDaq directly")
        self.simdaq.inject_fault(kind, at_sample=at_sample)
        return FAULT_CODES[kind]

    def task_names(self) -> list[str]:
        """Names of the sessions the server holds."""
        with self._lock:
            return list(self._tasks)

    def shutdown(self) -> None:
        """Abort every generation (0 V) and stop the watchdog."""
        self._closed.set()
        with self._lock:
            tasks = list(self._tasks.values())
        for t in tasks:
            self._abort_generation(t, reason="server shutdown")
        self._watchdog.join(timeout=2.0)

    # ---- dispatch --------------------------------------------------------------------

    def _dispatch(self, name: str, fn: _Handler[_R], request: Any, context: Any) -> _R:
        self.calls[name] += 1
        task = self._task_of(request)
        finished = threading.Event()
        if task is not None:
            with self._lock:
                task.inflight += 1
                task.last_rpc_wall = time.monotonic()

            def on_rpc_end() -> None:
                with self._lock:
                    task.inflight -= 1
                    task.last_rpc_wall = time.monotonic()
                if not finished.is_set():
                    # Cancelled: the client closed its channel or died mid-call.
                    self._abort_generation(task, reason=f"{name} cancelled by the client")

            context.add_callback(on_rpc_end)
        try:
            injected = self._injected.get(name)
            if injected:
                raise injected.popleft()
            return fn(self, request, context)
        except NiError as e:
            log.debug("%s -> DAQmx %d: %s", name, e.code, e.message)
            finished.set()
            context.set_trailing_metadata((("ni-error", str(e.code)),))
            context.abort(grpc.StatusCode.UNKNOWN, e.message)
            raise  # context.abort raises; this is never reached
        except DaqctlError as e:
            err = _from_daqctl(e)
            finished.set()
            context.set_trailing_metadata((("ni-error", str(err.code)),))
            context.abort(grpc.StatusCode.UNKNOWN, err.message)
            raise
        finally:
            finished.set()

    def _task_of(self, request: Any) -> _Task | None:
        if not hasattr(request, "task") or not request.HasField("task"):
            return None
        with self._lock:
            return self._tasks.get(request.task.name)

    def _get_task(self, request: Any) -> _Task:
        task = self._task_of(request)
        if task is None:
            raise NiError(DAQmxErrors.INVALID_TASK.value)
        return task

    # ---- system and device -----------------------------------------------------------

    @_rpc
    def GetSystemInfoAttributeUInt32(self, request: Any, context: Any) -> Any:
        """Driver version parts."""
        values = {
            ATTR_SYS_MAJOR: SIM_DRIVER_VERSION[0],
            ATTR_SYS_MINOR: SIM_DRIVER_VERSION[1],
            ATTR_SYS_UPDATE: SIM_DRIVER_VERSION[2],
        }
        attr = request.attribute_raw or request.attribute
        if attr not in values:
            raise NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, f"system attribute 0x{attr:x} not simulated")
        return pb.GetSystemInfoAttributeUInt32Response(status=0, value=values[attr])

    @_rpc
    def GetSystemInfoAttributeString(self, request: Any, context: Any) -> Any:
        """Device names."""
        attr = request.attribute_raw or request.attribute
        if attr != ATTR_SYS_DEV_NAMES:
            raise NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, f"system attribute 0x{attr:x} not simulated")
        return pb.GetSystemInfoAttributeStringResponse(status=0, value=self.device)

    def _check_device(self, name: str) -> None:
        if name != self.device:
            raise NiError(DAQmxErrors.INVALID_DEVICE_ID.value, f"Device identifier is invalid: {name!r}")

    @_rpc
    def GetDeviceAttributeString(self, request: Any, context: Any) -> Any:
        """Product type and AO physical channels."""
        self._check_device(request.device_name)
        attr = request.attribute_raw or request.attribute
        if attr == ATTR_DEV_PRODUCT_TYPE:
            value = self.product_type
        elif attr == ATTR_DEV_AO_PHYS_CHANS:
            value = ", ".join(f"{self.device}/{c}" for c in self.card_channels)
        else:
            raise NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, f"device attribute 0x{attr:x} not simulated")
        return pb.GetDeviceAttributeStringResponse(status=0, value=value)

    @_rpc
    def GetDeviceAttributeBool(self, request: Any, context: Any) -> Any:
        """Whether the device is simulated (it is)."""
        self._check_device(request.device_name)
        attr = request.attribute_raw or request.attribute
        if attr != ATTR_DEV_IS_SIMULATED:
            raise NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, f"device attribute 0x{attr:x} not simulated")
        return pb.GetDeviceAttributeBoolResponse(status=0, value=True)

    @_rpc
    def GetDeviceAttributeUInt32(self, request: Any, context: Any) -> Any:
        """Serial number (0 on the simulator)."""
        self._check_device(request.device_name)
        attr = request.attribute_raw or request.attribute
        if attr != ATTR_DEV_SERIAL:
            raise NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, f"device attribute 0x{attr:x} not simulated")
        return pb.GetDeviceAttributeUInt32Response(status=0, value=0)

    @_rpc
    def GetDeviceAttributeDouble(self, request: Any, context: Any) -> Any:
        """AO maximum update rate."""
        self._check_device(request.device_name)
        attr = request.attribute_raw or request.attribute
        if attr != ATTR_DEV_AO_MAX_RATE:
            raise NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, f"device attribute 0x{attr:x} not simulated")
        return pb.GetDeviceAttributeDoubleResponse(status=0, value=self.simdaq.capabilities.max_rate_hz)

    @_rpc
    def GetErrorString(self, request: Any, context: Any) -> Any:
        """The text of a DAQmx error code."""
        text = _NAMED_CODES.get(request.error_code, "")
        return pb.GetErrorStringResponse(status=0, error_string=text)

    # ---- task lifetime ---------------------------------------------------------------

    @_rpc
    def CreateTask(self, request: Any, context: Any) -> Any:
        """Create a named session, or attach to the one a previous client left."""
        with self._lock:
            name = request.session_name
            if not name:
                self._unnamed += 1
                name = f"_unnamedTask<{self._unnamed}>"
            behaviour = int(request.initialization_behavior)
            existing = self._tasks.get(name)
            if existing is not None:
                if behaviour == INIT_NEW:
                    raise NiError(DAQmxErrors.DUPLICATE_TASK.value, f"Task name {name!r} already exists")
                return pb.CreateTaskResponse(status=0, task=Session(name=name), new_session_initialized=False)
            if behaviour == INIT_ATTACH:
                raise NiError(DAQmxErrors.INVALID_TASK.value, f"No session named {name!r} to attach to")
            task = _Task(name=name, session_id=self._next_id)
            self._next_id += 1
            self._tasks[name] = task
            return pb.CreateTaskResponse(status=0, task=Session(name=name), new_session_initialized=True)

    @_rpc
    def ClearTask(self, request: Any, context: Any) -> Any:
        """Abort (0 V if it was running) and forget the session."""
        task = self._get_task(request)
        self._abort_generation(task, reason="task cleared")
        with self._lock:
            self._tasks.pop(task.name, None)
        return pb.ClearTaskResponse(status=0)

    @_rpc
    def GetTaskAttributeString(self, request: Any, context: Any) -> Any:
        """Task name and channel names."""
        task = self._get_task(request)
        attr = request.attribute_raw or request.attribute
        if attr == ATTR_TASK_NAME:
            value = task.name
        elif attr == ATTR_TASK_CHANNELS:
            value = ", ".join(f"{self.device}/{c}" for c in task.channels)
        else:
            raise NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, f"task attribute 0x{attr:x} not simulated")
        return pb.GetTaskAttributeStringResponse(status=0, value=value)

    @_rpc
    def GetTaskAttributeUInt32(self, request: Any, context: Any) -> Any:
        """Number of channels."""
        task = self._get_task(request)
        attr = request.attribute_raw or request.attribute
        if attr != ATTR_TASK_NUM_CHANS:
            raise NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, f"task attribute 0x{attr:x} not simulated")
        return pb.GetTaskAttributeUInt32Response(status=0, value=len(task.channels))

    @_rpc
    def CreateAOVoltageChan(self, request: Any, context: Any) -> Any:
        """Add AO channels (``Dev1/ao0:3``, comma lists) with a range inside the card's."""
        task = self._get_task(request)
        caps = self.simdaq.capabilities
        if task.generation is not None and task.generation.running:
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
            if chan not in self.card_channels:
                raise NiError(
                    DAQmxErrors.PHYSICAL_CHAN_DOES_NOT_EXIST.value,
                    f"Physical channel {phys!r} does not exist on {self.device}",
                )
            if chan in task.channels or chan in added:
                raise NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, f"{phys} is already in the task")
            added.append(chan)
        task.channels.extend(added)
        return pb.CreateAOVoltageChanResponse(status=0)

    @_rpc
    def CfgSampClkTiming(self, request: Any, context: Any) -> Any:
        """Hardware-timed generation on the onboard sample clock."""
        task = self._get_task(request)
        if task.generation is not None and task.generation.running:
            raise NiError(DAQmxErrors.CAN_NOT_PERFORM_OP_WHILE_TASK_RUNNING.value)
        max_rate = self.simdaq.capabilities.max_rate_hz
        if not 0 < request.rate <= max_rate:
            raise NiError(
                DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value,
                f"Sample clock rate {request.rate:g} Hz outside (0, {max_rate:g}] Hz",
            )
        mode = request.sample_mode_raw or request.sample_mode
        if mode != MODE_FINITE:
            raise NiError(
                DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value,
                "the simulated server supports finite generations only (daqctl never runs continuous)",
            )
        if request.samps_per_chan < 2:
            raise NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, "samps_per_chan must be at least 2")
        task.timed = True
        task.rate_hz = float(request.rate)
        task.sample_mode = mode
        task.samps_per_chan = int(request.samps_per_chan)
        task.pending = []
        task.pending_samples = 0
        task.generation = None
        return pb.CfgSampClkTimingResponse(status=0)

    @_rpc
    def SetWriteAttributeInt32(self, request: Any, context: Any) -> Any:
        """Regeneration mode."""
        task = self._get_task(request)
        attr = request.attribute_raw or request.attribute
        value = request.value_raw or request.value
        if attr != ATTR_WRITE_REGEN_MODE or value not in (REGEN_ALLOW, REGEN_DONT_ALLOW):
            raise NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, f"write attribute 0x{attr:x}={value}")
        task.regen_allowed = value == REGEN_ALLOW
        return pb.SetWriteAttributeInt32Response(status=0)

    @_rpc
    def GetWriteAttributeUInt32(self, request: Any, context: Any) -> Any:
        """Number of channels (the client checks the data against it) and space available."""
        task = self._get_task(request)
        attr = request.attribute_raw or request.attribute
        if attr == ATTR_WRITE_NUM_CHANS:
            value = len(task.channels)
        elif attr == ATTR_WRITE_SPACE_AVAIL:
            value = self._space(task)
        else:
            raise NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, f"write attribute 0x{attr:x} not simulated")
        return pb.GetWriteAttributeUInt32Response(status=0, value=value)

    @_rpc
    def GetWriteAttributeUInt64(self, request: Any, context: Any) -> Any:
        """Total samples per channel generated."""
        task = self._get_task(request)
        attr = request.attribute_raw or request.attribute
        if attr != ATTR_WRITE_TOTAL_GENERATED:
            raise NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, f"write attribute 0x{attr:x} not simulated")
        gen = task.generation
        value = 0 if gen is None else self._played_estimate(gen)
        return pb.GetWriteAttributeUInt64Response(status=0, value=value)

    @_rpc
    def SetBufferAttributeUInt32(self, request: Any, context: Any) -> Any:
        """Output buffer size, samples per channel."""
        task = self._get_task(request)
        attr = request.attribute_raw or request.attribute
        if attr != ATTR_BUF_OUTPUT_SIZE or request.value < 2:
            raise NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, f"buffer attribute 0x{attr:x}={request.value}")
        task.buf_size = int(request.value)
        return pb.SetBufferAttributeUInt32Response(status=0)

    @_rpc
    def GetBufferAttributeUInt32(self, request: Any, context: Any) -> Any:
        """Output buffer size."""
        task = self._get_task(request)
        attr = request.attribute_raw or request.attribute
        if attr != ATTR_BUF_OUTPUT_SIZE:
            raise NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, f"buffer attribute 0x{attr:x} not simulated")
        return pb.GetBufferAttributeUInt32Response(status=0, value=self._buffer_samples(task))

    @_rpc
    def GetTimingAttributeDouble(self, request: Any, context: Any) -> Any:
        """Sample clock rate and its maximum."""
        task = self._get_task(request)
        attr = request.attribute_raw or request.attribute
        if attr == ATTR_TIMING_SAMP_CLK_RATE:
            value = task.rate_hz
        elif attr == ATTR_TIMING_SAMP_CLK_MAX_RATE:
            value = self.simdaq.capabilities.max_rate_hz
        else:
            raise NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, f"timing attribute 0x{attr:x} not simulated")
        return pb.GetTimingAttributeDoubleResponse(status=0, value=value)

    # ---- writing ---------------------------------------------------------------------

    @_rpc
    def WriteAnalogF64(self, request: Any, context: Any) -> Any:
        """Queue samples (timed task) or set the outputs now (on-demand task, 0 V only)."""
        task = self._get_task(request)
        nchan = len(task.channels)
        n = int(request.num_samps_per_chan)
        data = np.array(request.write_array, dtype=np.float64)
        if nchan == 0 or n < 1 or data.size != nchan * n:
            raise NiError(
                DAQmxErrors.WRITE_NUM_CHANS_MISMATCH.value, f"{data.size} values for {nchan} channel(s) x {n} sample(s)"
            )
        layout = request.data_layout_raw or request.data_layout
        block = data.reshape(nchan, n) if layout == DATA_LAYOUT_GROUP_BY_CHANNEL else data.reshape(n, nchan).T.copy()
        if not task.timed:
            return self._write_on_demand(task, block)
        if (nchan * n) % 2 and self.product_type == "PCI-6733":
            raise NiError(
                DAQmxErrors.ODD_TOTAL_NUM_SAMPS_TO_WRITE.value,
                f"{nchan} channel(s) x {n} sample(s) is odd; the {self.product_type} needs an even total",
            )
        gen = task.generation
        if gen is None:
            if task.pending_samples + n > task.samps_per_chan:
                raise NiError(
                    DAQmxErrors.INVALID_NUM_SAMPS_TO_WRITE.value,
                    f"{task.pending_samples + n} samples exceed the {task.samps_per_chan} configured",
                )
            if task.pending_samples + n > self._buffer_samples(task):
                raise NiError(
                    DAQmxErrors.SAMPLES_CAN_NOT_YET_BE_WRITTEN.value,
                    f"buffer of {self._buffer_samples(task)} samples full before start",
                )
            task.pending.append(block)
            task.pending_samples += n
            if request.auto_start:
                self._start(task)
            return pb.WriteAnalogF64Response(status=0, samps_per_chan_written=n)
        self._stream_write(task, gen, block, float(request.timeout), context)
        return pb.WriteAnalogF64Response(status=0, samps_per_chan_written=n)

    def _write_on_demand(self, task: _Task, block: Volts) -> Any:
        if np.any(block != 0.0):
            raise NiError(
                DAQmxErrors.DEVICE_DOES_NOT_SUPPORT_THIS_OPERATION.value,
                "the simulated server accepts on-demand writes of 0 V only",
            )
        self._check_reservation(task)
        self.simdaq.write_zeros()
        self.zero_writes += 1
        return pb.WriteAnalogF64Response(status=0, samps_per_chan_written=block.shape[1])

    def _check_reservation(self, task: _Task) -> None:
        with self._lock:
            for other in self._tasks.values():
                gen = other.generation
                if other is not task and gen is not None and gen.running and set(other.channels) & set(task.channels):
                    raise NiError(
                        DAQmxErrors.PAL_RESOURCE_RESERVED.value, f"channels are reserved by running task {other.name!r}"
                    )

    def _buffer_samples(self, task: _Task) -> int:
        return task.buf_size if task.buf_size is not None else task.samps_per_chan

    def _played_estimate(self, gen: _Generation) -> int:
        if not self.simdaq.realtime:
            return gen.fed
        elapsed = (time.monotonic() - gen.start_wall) * self.simdaq.speed
        return min(gen.written, int(elapsed * gen.timing.sample_rate_hz))

    def _space(self, task: _Task) -> int:
        gen = task.generation
        if gen is None:
            return self._buffer_samples(task) - task.pending_samples
        return max(0, gen.buffer_samples - (gen.written - self._played_estimate(gen)))

    def _stream_write(self, task: _Task, gen: _Generation, block: Volts, timeout_s: float, context: Any) -> None:
        n = block.shape[1]
        if gen.written + n > gen.timing.samples_per_channel:
            raise NiError(
                DAQmxErrors.INVALID_NUM_SAMPS_TO_WRITE.value,
                f"{gen.written + n} samples exceed the {gen.timing.samples_per_channel} configured",
            )
        if n > gen.buffer_samples:
            raise NiError(
                DAQmxErrors.SAMPLES_CAN_NOT_YET_BE_WRITTEN.value,
                f"{n} samples never fit the {gen.buffer_samples}-sample buffer",
            )
        deadline = math.inf if timeout_s < 0 else time.monotonic() + timeout_s
        with gen.cond:
            while True:
                if gen.error is not None:
                    raise gen.error
                if not gen.running:
                    raise NiError(DAQmxErrors.OPERATION_ABORTED.value, "the generation is not running")
                space = gen.buffer_samples - (gen.written - self._played_estimate(gen))
                # In virtual time the card plays as soon as the feeder hands it the block.
                queued = sum(b.shape[1] for b in gen.blocks)
                fits = space >= n if self.simdaq.realtime else queued + n <= gen.buffer_samples
                if fits:
                    break
                if time.monotonic() >= deadline or not context.is_active():
                    raise NiError(DAQmxErrors.SAMPLES_CAN_NOT_YET_BE_WRITTEN.value)
                gen.cond.wait(0.005)
            gen.blocks.append(block)
            gen.written += n
            gen.cond.notify_all()

    # ---- running ---------------------------------------------------------------------

    @_rpc
    def StartTask(self, request: Any, context: Any) -> Any:
        """Start the generation on the card's clock."""
        self._start(self._get_task(request))
        return pb.StartTaskResponse(status=0)

    def _start(self, task: _Task) -> None:
        if not task.timed:
            return
        if task.generation is not None and task.generation.running:
            raise NiError(DAQmxErrors.CAN_NOT_PERFORM_OP_WHILE_TASK_RUNNING.value)
        if task.pending_samples == 0:
            raise NiError(DAQmxErrors.OUTPUT_BUFFER_EMPTY.value)
        self._check_reservation(task)
        blocks = collections.deque(task.pending)
        written = task.pending_samples
        total = task.samps_per_chan
        if task.regen_allowed and written < total:
            # Regeneration: the card repeats what is in the buffer until the count is reached
            # (nidaqmx-python #454), which is why the driver turns it off.
            tiled = np.concatenate(list(blocks), axis=1)
            reps = -(-total // written)
            blocks = collections.deque([np.tile(tiled, reps)[:, :total]])
            written = total
        timing = Timing(tuple(task.channels), task.rate_hz, total, streamed=self._buffer_samples(task) < total)
        gen = _Generation(
            timing=timing,
            buffer_samples=self._buffer_samples(task),
            blocks=blocks,
            written=written,
            start_wall=time.monotonic(),
        )
        task.pending = []
        task.pending_samples = 0
        task.generation = gen
        gen.thread = threading.Thread(target=self._play, args=(task, gen), name=f"sim-grpc-{task.name}", daemon=True)
        gen.thread.start()

    def _play(self, task: _Task, gen: _Generation) -> None:
        """The card: configure the SimDaq, feed it every block in order, wait for the end."""
        sim = self.simdaq
        rate = gen.timing.sample_rate_hz
        total = gen.timing.samples_per_channel
        try:
            sim.configure(gen.timing)
            with gen.cond:
                first = list(gen.blocks)
                gen.blocks.clear()
            for b in first:
                sim.write(b)
                gen.fed += b.shape[1]
            with gen.cond:
                if gen.aborted:
                    return
                gen.start_wall = time.monotonic()
                sim.start()
                gen.cond.notify_all()
            while gen.fed < total:
                block = self._next_block(task, gen, rate)
                if block is None:
                    return
                sim.write(block)
                with gen.cond:
                    gen.fed += block.shape[1]
                    gen.cond.notify_all()
                self._play_due()
            remaining_s = (total - self._played_estimate(gen)) / rate / sim.speed if sim.realtime else 0.0
            sim.wait(remaining_s + 5.0)
        except DaqctlError as e:
            if not gen.aborted:
                gen.error = _from_daqctl(e)
                log.info("generation of %s failed: %s", task.name, e.message)
        except Exception:  # a simulator bug must still end the generation at 0 V
            log.exception("simulated generation of %s crashed", task.name)
            gen.error = NiError(-200077, "simulated card crashed")
            self._zero_quietly()
        finally:
            with gen.cond:
                gen.done.set()
                gen.cond.notify_all()

    def _next_block(self, task: _Task, gen: _Generation, rate: float) -> Volts | None:
        """The next written block; ``None`` after an abort, an underflow or an orphaned task."""
        with gen.cond:
            while not gen.blocks:
                if gen.aborted:
                    return None
                if self.simdaq.realtime:
                    run_dry_at = gen.start_wall + gen.fed / rate / self.simdaq.speed
                    if time.monotonic() > run_dry_at + 0.05:
                        gen.error = NiError(DAQmxErrors.GEN_STOPPED_TO_PREVENT_REGEN_OF_OLD_SAMPLES.value)
                        break
                with self._lock:
                    idle = task.inflight == 0 and time.monotonic() - task.last_rpc_wall > self.orphan_timeout_s
                if idle:
                    gen.error = NiError(
                        DAQmxErrors.GEN_STOPPED_TO_PREVENT_REGEN_OF_OLD_SAMPLES.value,
                        f"no data for {self.orphan_timeout_s:g} s; generation stopped",
                    )
                    break
                gen.cond.wait(0.005)
                self._play_due()
            else:
                return gen.blocks.popleft()
        log.warning("generation of %s stopped: %s; outputs to 0 V", task.name, gen.error)
        self.simdaq.abort()
        return None

    def _play_due(self) -> None:
        """Real time: let the SimDaq play what its clock has reached while the feeder waits for data.

        SimDaq plays a streamed generation only inside ``write`` (when its buffer is full) and
        ``wait``; between the client's writes nothing would reach the listeners without this.
        """
        sim = self.simdaq
        if sim.realtime and sim.state is GenerationState.RUNNING:
            sim.play_due()

    @_rpc
    def WaitUntilTaskDone(self, request: Any, context: Any) -> Any:
        """Block until the generation has played on the simulator's clock, or time out."""
        task = self._get_task(request)
        gen = task.generation
        if gen is None:
            return pb.WaitUntilTaskDoneResponse(status=0)
        timeout = float(request.time_to_wait)
        deadline = math.inf if timeout < 0 else time.monotonic() + timeout
        while not gen.done.wait(min(0.05, max(0.0, deadline - time.monotonic()))):
            if time.monotonic() >= deadline:
                raise NiError(DAQmxErrors.WAIT_UNTIL_DONE_DOES_NOT_INDICATE_DONE.value)
            if not context.is_active():
                return pb.WaitUntilTaskDoneResponse(status=0)
        if gen.error is not None:
            raise gen.error
        if gen.aborted:
            raise NiError(DAQmxErrors.OPERATION_ABORTED.value)
        return pb.WaitUntilTaskDoneResponse(status=0)

    @_rpc
    def IsTaskDone(self, request: Any, context: Any) -> Any:
        """Whether the generation has ended (an on-demand or idle task counts as done)."""
        task = self._get_task(request)
        gen = task.generation
        if gen is not None and gen.done.is_set() and gen.error is not None:
            raise gen.error
        return pb.IsTaskDoneResponse(status=0, is_task_done=gen is None or gen.done.is_set())

    @_rpc
    def StopTask(self, request: Any, context: Any) -> Any:
        """Stop: abort a running generation (0 V); a finished one keeps its last value."""
        task = self._get_task(request)
        self._abort_generation(task, reason="stopped")
        task.generation = None
        return pb.StopTaskResponse(status=0)

    @_rpc
    def TaskControl(self, request: Any, context: Any) -> Any:
        """Start, stop, abort, unreserve."""
        task = self._get_task(request)
        action = request.action_raw or request.action
        if action == TASK_ACTION_START:
            self._start(task)
        elif action in (TASK_ACTION_STOP, TASK_ACTION_ABORT, TASK_ACTION_UNRESERVE):
            self._abort_generation(task, reason="aborted")
            if action != TASK_ACTION_ABORT:
                task.generation = None
        elif action not in (2, 3, 4):  # verify, commit, reserve: nothing to do on the simulator
            raise NiError(DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value, f"task action {action}")
        return pb.TaskControlResponse(status=0)

    def _abort_generation(self, task: _Task, *, reason: str) -> None:
        gen = task.generation
        if gen is None or not gen.running:
            return
        log.info("aborting generation of %s (%s): outputs to 0 V", task.name, reason)
        with gen.cond:
            gen.aborted = True
            gen.cond.notify_all()
        self.simdaq.abort()
        if gen.thread is not None and gen.thread is not threading.current_thread():
            gen.thread.join(timeout=5.0)
        self._zero_quietly()

    def _zero_quietly(self) -> None:
        try:
            self.simdaq.abort()  # SimDaq zeros every channel on abort
        except Exception:
            log.exception("could not zero the simulated card")

    def _watch_orphans(self) -> None:
        """Abort generations that are running with no client RPC for ``orphan_timeout_s``."""
        while not self._closed.wait(0.2):
            now = time.monotonic()
            with self._lock:
                stale = [
                    t
                    for t in self._tasks.values()
                    if t.generation is not None
                    and t.generation.running
                    and t.inflight == 0
                    and now - t.last_rpc_wall > self.orphan_timeout_s
                ]
            for t in stale:
                if t.generation is not None:
                    t.generation.error = NiError(
                        DAQmxErrors.GEN_STOPPED_TO_PREVENT_REGEN_OF_OLD_SAMPLES.value,
                        f"no client RPC for {self.orphan_timeout_s:g} s",
                    )
                self._abort_generation(t, reason="orphaned: no client RPC")


#: RPCs the simulated server answers; every other one is UNIMPLEMENTED.
IMPLEMENTED_RPCS: tuple[str, ...] = tuple(
    sorted(n for n, v in vars(SimDaqmxServicer).items() if callable(v) and n[:1].isupper())
)


class SimGrpcServer:
    """A running simulated device server: ``.port``, ``.simdaq``, ``.servicer``, ``.stop()``."""

    def __init__(self, server: Any, port: int, simdaq: SimDaq, servicer: SimDaqmxServicer, plant: Any = None) -> None:
        self._server = server
        self.port = port
        self.simdaq = simdaq
        self.servicer = servicer
        #: The physics of the array and plate the card drives (``None`` without ``[physics]``).
        self.plant = plant

    @property
    def address(self) -> str:
        """``host:port`` to pass to ``--grpc``."""
        return f"127.0.0.1:{self.port}"

    def stop(self, grace_s: float = 0.5) -> None:
        """Abort any generation (0 V), then stop serving."""
        self.servicer.shutdown()
        self._server.stop(grace_s).wait(timeout=5.0)

    def wait(self, timeout_s: float | None = None) -> bool:
        """Block until the server stops."""
        return bool(self._server.wait_for_termination(timeout_s))


def start_server(
    rig: Rig,
    *,
    host: str = "127.0.0.1",
    port: int = 0,
    simdaq: SimDaq | None = None,
    speed: float = math.inf,
    orphan_timeout_s: float = 10.0,
    physics: bool = True,
    record: bool = True,
) -> SimGrpcServer:
    """Start a simulated NI-DAQmx gRPC device server for ``rig``'s card.

    Args:
        rig: The rig (its ``[daq]`` table: device name, model, range, rate).
        host: Address to bind; 127.0.0.1 by default (``"[::]"`` or ``0.0.0.0`` to accept remote clients).
        port: TCP port; 0 picks a free one (read ``.port``).
        simdaq: The simulated card to play on (attach physics listeners to it first); a new
            one on ``speed`` otherwise.
        speed: ``math.inf`` for virtual time, 1.0 for real time.
        orphan_timeout_s: A running generation left without RPCs this long is aborted to 0 V.
        physics: When the server makes its own card and the rig has a ``[physics]`` table, attach
            the simulated array and plate, and answer ``daqctl.sim.v1.Plant`` beside NI's service.
        record: Keep the played samples on the server's card (tests); ``serve`` runs without.

    Returns:
        The running server.
    """
    sim = simdaq if simdaq is not None else SimDaq(pci6733_capabilities(rig.daq), speed=speed, record=record)
    plant = None
    if simdaq is None and physics and rig.physics is not None:
        from daqctl.sim_backend.physics import ArrayPlant, attach_plant

        # Compile the physics (numba, force maps) on a throwaway plant before any client
        # connects: a cold compile inside a generation would outlast the client's wait timeout.
        ArrayPlant(rig).on_played(
            0.0, rig.daq.sample_rate_hz, tuple(rig.daq.channels), np.zeros((len(rig.daq.channels), 64))
        )
        plant = attach_plant(sim, rig)
    servicer = SimDaqmxServicer(rig, sim, orphan_timeout_s=orphan_timeout_s)
    server = grpc.server(
        futures.ThreadPoolExecutor(max_workers=16, thread_name_prefix="sim-grpc"),
        options=[("grpc.max_receive_message_length", MAX_MESSAGE_BYTES)],
    )
    pb_grpc.add_NiDAQmxServicer_to_server(servicer, server)
    if plant is not None:
        from daqctl.sim_backend.plant_service import plant_handler

        server.add_generic_rpc_handlers((plant_handler(plant, sim),))
    bound = server.add_insecure_port(f"{host}:{port}")
    if bound == 0:
        servicer.shutdown()
        raise DaqError(f"cannot bind the simulated gRPC server to {host}:{port}", code="daq.grpc_bind")
    server.start()
    log.info("simulated NI-DAQmx gRPC server for %s (%s) on %s:%d", rig.daq.device, rig.daq.model, host, bound)
    return SimGrpcServer(server, bound, sim, servicer, plant)


def serve(rig: Rig, host: str = "127.0.0.1", port: int = 31763, *, speed: float = math.inf) -> None:
    """Run the simulated device server until interrupted (``daqctl sim-grpc-server``)."""
    srv = start_server(rig, host=host, port=port, speed=speed, record=False)
    print(f"simulated NI-DAQmx gRPC server: {rig.daq.model} as {rig.daq.device} on {host}:{srv.port}", flush=True)
    try:
        srv.wait()
    except KeyboardInterrupt:
        pass
    finally:
        srv.stop()

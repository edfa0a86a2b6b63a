"""The NI PCI-6733 driver on the official ``nidaqmx`` package (local C library or NI gRPC Device Server).

One AO task over the rig's channels, hardware-timed on the card's onboard
sample clock, always *finite* with regeneration off: a sequence that fits is
written whole before start; a longer one (``Timing.streamed``) is fed in chunks
through a bounded output buffer while it plays
(:class:`nidaqmx.stream_writers.AnalogMultiChannelWriter`, ``auto_start=False``).
Start is explicit, the wait uses the caller's timeout, abort is
``DAQmxTaskControl(Abort)`` (the documented way to interrupt a wait from another
thread).

0 V on every exit path: the card keeps generating the last value after a task
stops and a device reset does not zero the 671x/673x AO channels (NI,
"Initialized States for Terminals and Output Channels"). So a second,
on-demand task over *every* AO channel of the card writes 0 V when the driver
opens, closes, aborts, after every DAQmx error (through
:class:`~daqctl.drivers.base.AnalogOutputBase`), at interpreter exit (atexit)
and on SIGTERM/SIGINT (zero, then the previous handler or exit). The main task
is aborted first, so it does not hold the channels the zero task needs.

Even channel count: the PCI-6733 takes only an even *total* number of samples
per write (channels × samples per channel; DAQmx -200692
``ODD_TOTAL_NUM_SAMPS_TO_WRITE``, the reason labscript-devices' NI_DAQmx
requires an even AO channel count). A sequence's length is whatever the compiler
makes it, so an odd channel count is padded with the lowest-numbered card
channel not in the task, held at 0 V for the whole generation (it is not in the
rig, so no converter that the rig knows of is on it). Verify on the rig:
``docs/hardware-testing.md``.

gRPC: a message is limited to 4 MiB by default on the NI server, so one
``WriteAnalogF64`` carries at most :func:`max_samples_per_write` samples per
channel, computed from the channel count; longer blocks are split here.

``nidaqmx`` and ``grpc`` are imported when the driver opens, so ``import daqctl``
works on a machine without them. No ``nidaqmx`` exception leaves this module:
every one becomes a :class:`~daqctl.errors.DaqError` (or ``DeviceLost``,
``DaqTimeout``, ``GenerationAborted``) with the DAQmx code and message kept.
"""

from __future__ import annotations

import atexit
import contextlib
import importlib
import importlib.metadata
import logging
import signal
import threading
import time
import weakref
from collections.abc import Iterator
from dataclasses import dataclass
from types import FrameType
from typing import Any

import numpy as np

from daqctl.config import DaqConfig
from daqctl.drivers.base import AnalogOutputBase, Capabilities, GenerationAborted, GenerationState, Timing, Volts
from daqctl.drivers.pci6733 import pci6733_capabilities
from daqctl.errors import DaqctlError, DaqError, DaqTimeout, DeviceLost

log = logging.getLogger(__name__)

#: gRPC's default maximum message size (the NI gRPC Device Server keeps it).
GRPC_MAX_MESSAGE_BYTES = 4 * 1024 * 1024
#: Room left for the request's other fields and protobuf framing.
_GRPC_HEADROOM_BYTES = 64 * 1024
#: Output buffer of a streamed generation: at least this many seconds of samples ...
STREAM_BUFFER_S = 2.0
#: ... and at least this many samples per channel.
STREAM_BUFFER_MIN_SAMPLES = 262_144
#: ... and at least this many of the rig's chunks (a player writes some before start).
STREAM_BUFFER_CHUNKS = 4
#: Extra time allowed for a blocking write, s.
WRITE_MARGIN_S = 10.0

# DAQmx codes the driver reacts to (nidaqmx.error_codes.DAQmxErrors).
_TIMEOUT_CODES = frozenset({-200560, -200221, -200292, -200284})
_LOST_CODES = frozenset({-201003, -200045, -88705, -50405})
_ABORTED_CODES = frozenset({-201452, -88709, -88710})
_RESOURCE_RESERVED = -50103


def nidaqmx_capabilities(daq: DaqConfig) -> Capabilities:
    """Capabilities of the PCI-6733 named by the rig's ``[daq]`` table."""
    return pci6733_capabilities(daq)


def max_samples_per_write(n_channels: int, message_bytes: int = GRPC_MAX_MESSAGE_BYTES) -> int:
    """Samples per channel that fit one ``WriteAnalogF64`` message (even, ≥ 2).

    A packed ``repeated double`` costs 8 bytes per value; the rest of the request
    (task session, flags, tags) fits in the headroom.
    """
    per_sample = 8 * max(1, n_channels)
    n = (message_bytes - _GRPC_HEADROOM_BYTES) // per_sample
    return max(2, n - n % 2)


def padded_channels(channels: tuple[str, ...], card_channels: tuple[str, ...]) -> tuple[str, ...]:
    """``channels`` plus, when their count is odd, the first card channel not among them (held at 0 V)."""
    if len(channels) % 2 == 0:
        return channels
    spare = next((c for c in card_channels if c not in channels), None)
    if spare is None:  # an odd card: nothing to pad with (never the case on the 8-channel PCI-6733)
        return channels
    return (*channels, spare)


def _import_nidaqmx() -> Any:
    try:
        nidaqmx = importlib.import_module("nidaqmx")
        for sub in ("constants", "errors", "stream_writers", "system"):
            importlib.import_module(f"nidaqmx.{sub}")
        return nidaqmx
    except ImportError as e:
        raise DaqError(
            f"the nidaqmx package is not installed ({e}); install nidaqmx[grpc]", code="daq.no_nidaqmx"
        ) from None


class NidaqmxDriver(AnalogOutputBase):
    """The PCI-6733 through ``nidaqmx``: local NI-DAQmx, or an NI gRPC Device Server at ``grpc_address``.

    Args:
        daq: The rig's ``[daq]`` table (device name, model, channels, range).
        grpc_address: ``"host:port"`` of an NI gRPC Device Server; ``None`` for the local C library.
        session_name: Name of the server session of the main task (the zero task uses
            ``<session_name>-zero``). A client that restarts with the same name finds the task
            a dead predecessor left, aborts and clears it.
        connect_timeout_s: How long to wait for the gRPC server when opening.
        exit_handlers: Zero the outputs at interpreter exit and on SIGTERM/SIGINT.
    """

    def __init__(
        self,
        daq: DaqConfig,
        *,
        grpc_address: str | None = None,
        session_name: str = "daqctl",
        connect_timeout_s: float = 5.0,
        exit_handlers: bool = True,
    ) -> None:
        super().__init__(nidaqmx_capabilities(daq))
        self.daq = daq
        self.grpc_address = grpc_address
        self.session_name = session_name
        self.connect_timeout_s = connect_timeout_s
        self.exit_handlers = exit_handlers
        self._nidaqmx: Any = None
        self._grpc_channel: Any = None
        self._task: Any = None
        self._task_channels: tuple[str, ...] = ()
        self._writer: Any = None
        self._zero_task: Any = None
        self._zero_writer: Any = None
        self._rows: tuple[str, ...] = ()
        self._buffer_samples = 0
        self._started = False
        self._prestart = 0
        self._abort_requested = False
        self._clock_origin = time.monotonic()
        self._clock_offset_s = 0.0
        self._start_clock_s = 0.0
        #: Number of ``WriteAnalogF64`` calls of the timed task (tests check the 4 MiB split).
        self.write_calls = 0

    # ---- helpers -------------------------------------------------------------------------

    @property
    def task_channels(self) -> tuple[str, ...]:
        """Channels of the AO task in buffer order, padding channel included."""
        return self._task_channels

    @property
    def max_samples_per_write(self) -> int:
        """Samples per channel per ``WriteAnalogF64`` (gRPC limit; unlimited on the local library)."""
        if self.grpc_address is None:
            return 1 << 30
        return max_samples_per_write(len(self._task_channels) or len(self._caps.channels))

    def _physical(self, channels: tuple[str, ...]) -> str:
        return ", ".join(f"{self.daq.device}/{c}" for c in channels)

    def _grpc_options(self, name: str) -> Any:
        if self._grpc_channel is None:
            return None
        return self._nidaqmx.GrpcSessionOptions(self._grpc_channel, name)

    @contextlib.contextmanager
    def _daqmx(self, what: str) -> Iterator[None]:
        """Translate anything ``nidaqmx``/``grpc`` raises into the project's errors."""
        try:
            yield
        except DaqctlError:
            raise
        except Exception as e:
            raise self._translate(e, what) from e

    def _translate(self, e: Exception, what: str) -> DaqError:
        errors = getattr(self._nidaqmx, "errors", None)
        where = f"{self.daq.device} ({self.grpc_address or 'local NI-DAQmx'})"
        if errors is not None and isinstance(e, errors.DaqError):
            code = int(e.error_code)
            text = " ".join(str(e).split())
            msg = f"{what} on {where}: DAQmx error {code}: {text}"
            if self._abort_requested:
                return GenerationAborted(msg, code="daq.aborted", daqmx_code=code)
            if code in _TIMEOUT_CODES:
                return DaqTimeout(msg, code="daq.timeout", daqmx_code=code)
            if code in _LOST_CODES:
                return DeviceLost(msg, code="daq.device_lost", daqmx_code=code)
            if code in _ABORTED_CODES:
                return GenerationAborted(msg, code="daq.aborted", daqmx_code=code)
            return DaqError(msg, code="daq.daqmx", daqmx_code=code)
        if errors is not None and isinstance(e, errors.RpcError):
            rpc = str(getattr(e.rpc_code, "name", e.rpc_code))
            msg = f"{what} on {where}: gRPC {rpc}: {e.description}"
            if rpc == "UNIMPLEMENTED":
                return DaqError(msg, code="daq.unsupported")
            if rpc in ("UNAVAILABLE", "CANCELLED", "DEADLINE_EXCEEDED"):
                return DeviceLost(msg, code="daq.device_lost")
            return DaqError(msg, code="daq.rpc")
        if errors is not None and isinstance(e, errors.Error):  # DaqNotFoundError, DaqNotSupportedError, ...
            return DaqError(f"{what} on {where}: {e}", code="daq.no_driver")
        if isinstance(e, ValueError) and "closed channel" in str(e):  # grpc: the channel was closed under us
            return DeviceLost(f"{what} on {where}: the gRPC channel is closed", code="daq.device_lost")
        return DaqError(f"{what} on {where}: {type(e).__name__}: {e}", code="daq.internal")

    def _new_task(self, name: str, channels: tuple[str, ...]) -> Any:
        """An AO task over ``channels``; a leftover server session of that name is aborted and cleared first."""
        nidaqmx = self._nidaqmx
        task = nidaqmx.Task(name, grpc_options=self._grpc_options(name))
        # nidaqmx keeps CreateTask's ``new_session_initialized`` here; False means the server
        # attached us to a session a previous client left behind (it may still be generating).
        if not getattr(task, "_close_on_exit", True):
            log.warning("session %r was left on the server by a previous client: aborting and clearing it", name)
            with contextlib.suppress(Exception):
                task.control(nidaqmx.constants.TaskMode.TASK_ABORT)
            task.close()
            task = nidaqmx.Task(name, grpc_options=self._grpc_options(name))
        try:
            task.ao_channels.add_ao_voltage_chan(
                self._physical(channels), min_val=self._caps.min_v, max_val=self._caps.max_v
            )
        except Exception:
            with contextlib.suppress(Exception):
                task.close()
            raise
        return task

    def _close_main_task(self) -> None:
        task, self._task, self._writer, self._task_channels = self._task, None, None, ()
        if task is not None:
            with contextlib.suppress(Exception):
                task.close()

    # ---- hooks -------------------------------------------------------------------------

    def clock_s(self) -> float:
        """Host monotonic time, never behind the card's sample clock (each generation advances it by its length)."""
        return time.monotonic() - self._clock_origin + self._clock_offset_s

    def _samples_generated(self) -> int:
        if (
            self._task is None
            or self._timing is None
            or (not self._started and self._state is not GenerationState.DONE)
        ):
            return super()._samples_generated()
        with self._daqmx("reading the samples generated"):
            return int(self._task.out_stream.total_samp_per_chan_generated)

    def self_test(self) -> bool:
        """Write 0 V to every channel on demand and read the zero task's state back: ``True`` when done."""
        self.write_zeros()
        with self._daqmx("reading the task state"):
            return bool(self._zero_task.is_task_done())

    def _open(self) -> None:
        self._nidaqmx = _import_nidaqmx()
        with self._daqmx("connecting"):
            if self.grpc_address is not None:
                grpc = importlib.import_module("grpc")
                self._grpc_channel = grpc.insecure_channel(self.grpc_address)
                try:
                    grpc.channel_ready_future(self._grpc_channel).result(timeout=self.connect_timeout_s)
                except grpc.FutureTimeoutError:
                    self._grpc_channel.close()
                    self._grpc_channel = None
                    raise DeviceLost(
                        f"NI gRPC Device Server at {self.grpc_address} not reachable within "
                        f"{self.connect_timeout_s:g} s",
                        code="daq.device_lost",
                    ) from None
        with self._daqmx("opening the zero task"):
            self._open_zero_task()
        with self._daqmx("reading the product type"):
            device = self._nidaqmx.system.Device(self.daq.device, grpc_options=self._grpc_options(""))
            product = device.product_type
        if product != self.daq.model:
            raise DaqError(
                f"{self.daq.device} is a {product}, but the rig declares a {self.daq.model}", code="daq.device_mismatch"
            )
        with self._daqmx("creating the AO task"):
            chans = padded_channels(tuple(self.daq.channels), self._caps.channels)
            self._task = self._new_task(self.session_name, chans)
            self._task_channels = chans
        if self.exit_handlers:
            _register(self)

    def _open_zero_task(self) -> None:
        stream_writers = self._nidaqmx.stream_writers
        self._zero_task = self._new_task(f"{self.session_name}-zero", self._caps.channels)
        self._zero_writer = stream_writers.AnalogMultiChannelWriter(self._zero_task.out_stream, auto_start=True)
        self._zero_writer.verify_array_shape = False

    def _close(self) -> None:
        _unregister(self)
        self._close_main_task()
        zero, self._zero_task, self._zero_writer = self._zero_task, None, None
        if zero is not None:
            with contextlib.suppress(Exception):
                zero.close()
        if self._grpc_channel is not None:
            with contextlib.suppress(Exception):
                self._grpc_channel.close()
            self._grpc_channel = None

    def _configure(self, timing: Timing) -> None:
        nidaqmx = self._nidaqmx
        stream_writers = nidaqmx.stream_writers
        chans = padded_channels(timing.channels, self._caps.channels)
        total = timing.samples_per_channel
        buffer = total
        if timing.streamed:
            # Room for what a player writes before start (a few chunks) and a couple of seconds of margin.
            wanted = max(
                STREAM_BUFFER_MIN_SAMPLES,
                int(STREAM_BUFFER_S * timing.sample_rate_hz),
                STREAM_BUFFER_CHUNKS * self.daq.chunk_samples,
            )
            buffer = min(total, wanted)
        with self._daqmx("configuring the AO task"):
            if self._task is None or chans != self._task_channels:
                self._close_main_task()
                self._task = self._new_task(self.session_name, chans)
                self._task_channels = chans
            task = self._task
            task.timing.cfg_samp_clk_timing(
                timing.sample_rate_hz,
                sample_mode=nidaqmx.constants.AcquisitionType.FINITE,
                samps_per_chan=total,
            )
            task.out_stream.regen_mode = nidaqmx.constants.RegenerationMode.DONT_ALLOW_REGENERATION
            task.out_stream.output_buf_size = buffer
            self._writer = stream_writers.AnalogMultiChannelWriter(task.out_stream, auto_start=False)
            self._writer.verify_array_shape = False  # the base class checked the shape
        self._rows = timing.channels
        self._buffer_samples = buffer
        self._started = False
        self._prestart = 0
        self._abort_requested = False

    def _write(self, block: Volts) -> None:
        timing = self._timing
        assert timing is not None and self._writer is not None
        n = block.shape[1]
        if not self._started and self._prestart + n > self._buffer_samples:
            raise DaqError(
                f"a streamed generation takes at most {self._buffer_samples} samples per channel before start "
                f"({self._prestart + n} written); start it, then keep writing",
                code="daq.write",
            )
        if len(self._task_channels) != block.shape[0]:
            full = np.zeros((len(self._task_channels), n))
            full[: block.shape[0]] = block
        else:
            full = block
        step = self.max_samples_per_write
        rate = timing.sample_rate_hz
        for a in range(0, n, step):
            piece = np.ascontiguousarray(full[:, a : a + step])
            timeout = WRITE_MARGIN_S + (piece.shape[1] / rate if self._started else 0.0)
            with self._daqmx("writing samples"):
                self._writer.write_many_sample(piece, timeout=timeout)
            self.write_calls += 1
        if not self._started:
            self._prestart += n

    def _start(self) -> None:
        self._abort_requested = False
        with self._daqmx("starting the generation"):
            self._task.start()
        self._started = True
        self._start_clock_s = self.clock_s()

    def _wait(self, timeout_s: float) -> None:
        timing = self._timing
        assert timing is not None
        with self._daqmx("waiting for the generation"):
            self._task.wait_until_done(timeout=timeout_s)
        # The card's clock cannot be behind its sample count (a simulated server may be faster).
        behind = self._start_clock_s + timing.duration_s - self.clock_s()
        if behind > 0:
            self._clock_offset_s += behind

    def _abort(self) -> None:
        task = self._task
        if task is None:
            return
        if self._state is GenerationState.RUNNING:
            self._abort_requested = True
        with self._daqmx("aborting the generation"):
            task.control(self._nidaqmx.constants.TaskMode.TASK_ABORT)
        self._started = False

    def _write_zeros(self) -> None:
        if self._nidaqmx is None:
            raise DaqError("nidaqmx was never loaded: nothing to zero", code="daq.state")
        zeros = np.zeros(len(self._caps.channels))
        with self._daqmx("writing 0 V"):
            if self._zero_task is None:
                self._open_zero_task()
            try:
                self._zero_writer.write_one_sample(zeros, timeout=WRITE_MARGIN_S)
            except self._nidaqmx.errors.DaqError as e:
                if int(e.error_code) != _RESOURCE_RESERVED or self._task is None:
                    raise
                # The main task still holds the channels: release them, then zero.
                self._task.control(self._nidaqmx.constants.TaskMode.TASK_UNRESERVE)
                self._zero_writer.write_one_sample(zeros, timeout=WRITE_MARGIN_S)


# ---- what ``daqctl doctor`` asks ---------------------------------------------------------------


@dataclass(frozen=True)
class SystemProbe:
    """What the NI-DAQmx system (local or behind a gRPC server) reports."""

    driver_version: str
    devices: tuple[str, ...]


@dataclass(frozen=True)
class DeviceProbe:
    """What one device reports about itself."""

    name: str
    product_type: str
    is_simulated: bool | None


def nidaqmx_version() -> str:
    """Version of the installed ``nidaqmx`` package.

    Raises:
        DaqError: ``nidaqmx`` is not installed (``daq.no_nidaqmx``).
    """
    _import_nidaqmx()
    return importlib.metadata.version("nidaqmx")


class Probe:
    """Read-only questions to NI-DAQmx (driver version, devices, product type), errors translated.

    Args:
        grpc_address: ``"host:port"`` of an NI gRPC Device Server, or ``None`` for the local C library.
        connect_timeout_s: How long to wait for the gRPC server.
    """

    def __init__(self, grpc_address: str | None = None, *, connect_timeout_s: float = 5.0) -> None:
        self._helper = NidaqmxDriver(
            DaqConfig(), grpc_address=grpc_address, exit_handlers=False, connect_timeout_s=connect_timeout_s
        )
        self._helper._nidaqmx = _import_nidaqmx()
        self.grpc_address = grpc_address
        self._system: Any = None

    def connect(self) -> SystemProbe:
        """Reach the C library or the gRPC server and list the devices."""
        h = self._helper
        nidaqmx = h._nidaqmx
        if self.grpc_address is not None and h._grpc_channel is None:
            grpc = importlib.import_module("grpc")
            channel = grpc.insecure_channel(self.grpc_address)
            try:
                grpc.channel_ready_future(channel).result(timeout=h.connect_timeout_s)
            except grpc.FutureTimeoutError:
                channel.close()
                raise DeviceLost(
                    f"no NI gRPC Device Server answers at {self.grpc_address} (waited {h.connect_timeout_s:g} s)",
                    code="daq.device_lost",
                ) from None
            h._grpc_channel = channel
        with h._daqmx("asking NI-DAQmx for its version"):
            self._system = nidaqmx.system.System(grpc_options=h._grpc_options(""))
            v = self._system.driver_version
            version = f"{v.major_version}.{v.minor_version}.{v.update_version}"
        with h._daqmx("listing the devices"):
            devices = tuple(self._system.devices.device_names)
        return SystemProbe(version, devices)

    def device(self, name: str) -> DeviceProbe:
        """Product type (and whether it is simulated) of device ``name``."""
        h = self._helper
        with h._daqmx(f"reading the product type of {name}"):
            dev = h._nidaqmx.system.Device(name, grpc_options=h._grpc_options(""))
            product = str(dev.product_type)
        simulated: bool | None
        try:
            with h._daqmx(f"asking whether {name} is simulated"):
                simulated = bool(dev.is_simulated)
        except DaqError:
            simulated = None
        return DeviceProbe(name, product, simulated)

    def close(self) -> None:
        """Close the gRPC channel, if any."""
        channel, self._helper._grpc_channel = self._helper._grpc_channel, None
        if channel is not None:
            channel.close()


# ---- process exit: zero every open driver -----------------------------------------------------

_open_drivers: weakref.WeakSet[NidaqmxDriver] = weakref.WeakSet()
_handlers_lock = threading.Lock()
_handlers_installed = False
_previous_handlers: dict[int, Any] = {}


def _register(driver: NidaqmxDriver) -> None:
    global _handlers_installed
    _open_drivers.add(driver)
    with _handlers_lock:
        if _handlers_installed:
            return
        _handlers_installed = True
        atexit.register(zero_all_drivers)
        if threading.current_thread() is not threading.main_thread():
            log.warning("driver opened outside the main thread: no SIGTERM/SIGINT handler installed (atexit only)")
            return
        for sig in (signal.SIGTERM, signal.SIGINT):
            _previous_handlers[sig] = signal.getsignal(sig)
            signal.signal(sig, _on_signal)


def _unregister(driver: NidaqmxDriver) -> None:
    _open_drivers.discard(driver)


def zero_all_drivers() -> None:
    """Abort and zero every open :class:`NidaqmxDriver` (atexit, signals); never raises."""
    for driver in list(_open_drivers):
        try:
            driver.abort()
        except Exception:  # at exit there is no one left to tell but the log
            log.exception("could not zero %s at exit", driver.daq.device)


def _on_signal(signum: int, frame: FrameType | None) -> None:
    log.warning("signal %d: zeroing every open DAQ output", signum)
    zero_all_drivers()
    previous = _previous_handlers.get(signum)
    if callable(previous):
        previous(signum, frame)  # e.g. Python's SIGINT handler raises KeyboardInterrupt
    elif previous == signal.SIG_IGN:
        return
    else:
        raise SystemExit(128 + signum)


__all__ = [
    "DeviceProbe",
    "NidaqmxDriver",
    "Probe",
    "SystemProbe",
    "max_samples_per_write",
    "nidaqmx_capabilities",
    "nidaqmx_version",
    "padded_channels",
    "zero_all_drivers",
]

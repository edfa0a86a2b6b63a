"""The NI PCI-6733 driver on the official ``nidaqmx`` package (local C library or NI gRPC Device Server).

One finite, hardware-timed AO task over the rig's channels (regeneration off; long sequences
streamed in chunks), a second task over every AO channel that writes 0 V on every exit path,
and the card's own count of samples generated as the only proof that a generation finished.
Who may touch the card is :mod:`daqctl.drivers.nidaqmx.ownership`'s. Why each of these, and
the card's quirks it works around (even sample totals, gRPC's 4 MiB messages, coerced rates):
docs/ni-driver.md, "How a sequence is played".
"""

from __future__ import annotations

import atexit
import contextlib
import importlib
import logging
import signal
import threading
import time
import weakref
from collections.abc import Iterator
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np

from daqctl.drivers.base import AnalogOutputBase, Capabilities, GenerationAborted, GenerationState, Timing, Volts
from daqctl.drivers.card_state import card_key
from daqctl.drivers.nidaqmx.grpc_link import GrpcLink
from daqctl.drivers.nidaqmx.ownership import NidaqmxOwnership, record_session, reservation_id, session_names
from daqctl.drivers.ownership import DeviceLock, Owner, OwnerJournal
from daqctl.drivers.pci6733 import pci6733_capabilities
from daqctl.errors import DaqctlError, DaqError, DaqTimeout, DeviceLost
from daqctl.rig.config import DaqConfig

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
#: Extra time allowed for a write, s: a streamed write waits for room in the buffer for at most
#: its own length plus this (the buffer holds seconds of samples; data later than this is late).
WRITE_MARGIN_S = 3.0
#: After the link failed (no answer before a deadline, or unavailable), the abort and zero path
#: gives each call this long until a call succeeds again: a healthy server answers in
#: milliseconds, and a dead one must not hold an e-stop for a full deadline per call.
SUSPECT_LINK_TIMEOUT_S = 0.5
#: One ``WaitUntilTaskDone`` call waits at most this long; the wait polls in slices so every
#: RPC is short (a hung server is found within a slice plus its deadline margin).
WAIT_SLICE_S = 1.0

# DAQmx codes the driver reacts to (nidaqmx.error_codes.DAQmxErrors).
_TIMEOUT_CODES = frozenset({-200560, -200221, -200292, -200284})
_LOST_CODES = frozenset({-201003, -200045, -88705, -50405})
_ABORTED_CODES = frozenset({-201452, -88709, -88710})
_UNDERFLOW_CODES = frozenset({-200290, -200018, -200016})
_INVALID_TASK = -200088
_RESOURCE_RESERVED = -50103
_WAIT_NOT_DONE = -200560
_LINK_DOWN_RPC = frozenset({"UNAVAILABLE", "CANCELLED", "DEADLINE_EXCEEDED"})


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
    """The PCI-6733 through ``nidaqmx``: local NI-DAQmx, or an NI gRPC Device Server.

    Args:
        daq: The rig's ``[daq]`` table (device name, model, channels, range).
        grpc_address: ``"host:port"`` of an NI gRPC Device Server (a plain link); ``None`` for the
            local C library, unless ``link`` is given.
        link: The gRPC link in full (TLS, deadlines); overrides ``grpc_address``.
        program: Who opens the card, for the owner record (``daqctl run``, ``daqctl serve``).
        rig_name: The rig's name, for the owner record.
        take_over: Reclaim the card from an owner that cannot be proven gone (logged).
        owner_journal: Where a long-lived owner (the service) keeps its owner id across crashes.
        lock_directory: The per-card lock files (default :func:`daqctl.drivers.ownership.lock_dir`).
        connect_timeout_s: How long to wait for the gRPC server when opening (with ``grpc_address``).
        exit_handlers: Zero the outputs at interpreter exit and on SIGTERM/SIGINT.
    """

    def __init__(
        self,
        daq: DaqConfig,
        *,
        grpc_address: str | None = None,
        link: GrpcLink | None = None,
        program: str = "daqctl",
        rig_name: str = "rig",
        take_over: bool = False,
        owner_journal: OwnerJournal | None = None,
        lock_directory: Path | None = None,
        connect_timeout_s: float = 5.0,
        exit_handlers: bool = True,
    ) -> None:
        super().__init__(nidaqmx_capabilities(daq))
        self.daq = daq
        if link is None and grpc_address is not None:
            link = GrpcLink(grpc_address, connect_timeout_s=connect_timeout_s)
        self.link = link
        self.grpc_address = link.address if link is not None else None
        self.program = program
        self.rig_name = rig_name
        self.take_over = take_over
        self.owner_journal = owner_journal
        self.lock_directory = lock_directory
        self.exit_handlers = exit_handlers
        #: Who this driver is on the card while it is open.
        self.owner: Owner | None = None
        self._ownership = NidaqmxOwnership(self)
        self._device_lock: DeviceLock | None = None
        self._nidaqmx: Any = None
        self._grpc_channel: Any = None
        self._reserved = False
        self._record_task: Any = None
        self._task: Any = None
        self._task_channels: tuple[str, ...] = ()
        self._writer: Any = None
        self._zero_task: Any = None
        self._zero_writer: Any = None
        self._buffer_samples = 0
        self._started = False
        #: A start was sent for the configured generation (its count is the card's to tell).
        self._began = False
        self._prestart = 0
        self._abort_requested = False
        self._link_failed_at: float | None = None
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
    def device_key(self) -> str:
        """Names this card whatever the link (lock file, journal, state file): ``<host>/Dev1``.

        The local library and a device server on this machine reach one card: one key
        (:func:`~daqctl.drivers.card_state.card_key`).
        """
        return card_key(self.daq.device, self.grpc_address)

    @property
    def max_samples_per_write(self) -> int:
        """Samples per channel per ``WriteAnalogF64`` (gRPC limit; unlimited on the local library)."""
        if self.grpc_address is None:
            return 1 << 30
        return max_samples_per_write(len(self._task_channels) or len(self._caps.channels))

    def _physical(self, channels: tuple[str, ...]) -> str:
        return ", ".join(f"{self.daq.device}/{c}" for c in channels)

    def _grpc_options(self, name: str, behavior: str = "AUTO") -> Any:
        """gRPC session options for session ``name``; ``None`` only for the local library.

        Raises:
            DeviceLost: the driver has a gRPC link that is not (or no longer) open. Returning
                ``None`` then would make nidaqmx load the *local* library, another card.
        """
        if self.link is None:
            return None
        if self._grpc_channel is None:
            raise DeviceLost(
                f"no open link to the NI gRPC Device Server at {self.link.address}: nothing is sent to "
                f"{self.daq.device}, and nothing through any other link",
                code="daq.device_lost",
            )
        sib = self._nidaqmx.grpc_session_options.SessionInitializationBehavior
        return self._nidaqmx.GrpcSessionOptions(self._grpc_channel, name, initialization_behavior=sib[behavior])

    @contextlib.contextmanager
    def _daqmx(self, what: str) -> Iterator[None]:
        """Translate anything ``nidaqmx``/``grpc`` raises into the project's errors.

        Once the link has failed, every call gets :data:`SUSPECT_LINK_TIMEOUT_S` until one succeeds.
        """
        with contextlib.ExitStack() as stack:
            if self.link is not None and self._link_failed_at is not None:
                stack.enter_context(self.link.deadline(SUSPECT_LINK_TIMEOUT_S))
            try:
                yield
            except DaqctlError:
                raise
            except Exception as e:
                err = self._translate(e, what)
                if isinstance(err, DeviceLost) and err.daqmx_code is None:
                    self._link_failed_at = time.monotonic()  # the link, not the card: calls get short
                raise err from e
        self._link_failed_at = None

    @contextlib.contextmanager
    def _short_calls(self) -> Iterator[None]:
        """The abort and zero path: every RPC of this thread gets the link's short deadline.

        Shorter still (:data:`SUSPECT_LINK_TIMEOUT_S`) once the link has failed and no call has
        succeeded since.
        """
        if self.link is None:
            yield
            return
        seconds = self.link.abort_timeout_s if self._link_failed_at is None else SUSPECT_LINK_TIMEOUT_S
        with self.link.deadline(seconds):
            yield

    def _where(self) -> str:
        return f"{self.daq.device} ({self.grpc_address or 'local NI-DAQmx'})"

    def _translate(self, e: Exception, what: str) -> DaqError:
        errors = getattr(self._nidaqmx, "errors", None)
        where = self._where()
        if errors is not None and isinstance(e, errors.DaqError):
            code = int(e.error_code)
            text = " ".join(str(e).split())
            msg = f"{what} on {where}: DAQmx error {code}: {text}"
            if self._abort_requested and code not in _LOST_CODES and code != _INVALID_TASK:
                return GenerationAborted(msg, code="daq.aborted", daqmx_code=code)
            if code in _TIMEOUT_CODES:
                return DaqTimeout(msg, code="daq.timeout", daqmx_code=code)
            if code in _LOST_CODES:
                return DeviceLost(msg, code="daq.device_lost", daqmx_code=code)
            if code in _ABORTED_CODES:
                # Not this driver's abort: another client (a take-over) or the server stopped it.
                return DaqError(
                    f"{what} on {where}: the generation was aborted by another client or the server "
                    f"(DAQmx error {code})",
                    code="daq.aborted_elsewhere",
                    daqmx_code=code,
                )
            if code == _INVALID_TASK:
                return DaqError(
                    f"{what} on {where}: this client's session no longer exists on the server (cleared by "
                    f"another client taking the card over, or a server reset) (DAQmx error {code})",
                    code="daq.session_lost",
                    daqmx_code=code,
                )
            if code in _UNDERFLOW_CODES:
                return DaqError(
                    f"{what} on {where}: the card ran out of samples (underflow) (DAQmx error {code}: {text})",
                    code="daq.underflow",
                    daqmx_code=code,
                )
            return DaqError(msg, code="daq.daqmx", daqmx_code=code)
        if errors is not None and isinstance(e, errors.RpcError):
            return self._rpc_error(str(getattr(e.rpc_code, "name", e.rpc_code)), str(e.description), what)
        grpc = importlib.import_module("grpc") if self.link is not None else None
        if grpc is not None and isinstance(e, grpc.RpcError) and isinstance(e, grpc.Call):
            return self._rpc_error(e.code().name, str(e.details()), what)
        if errors is not None and isinstance(e, errors.Error):  # DaqNotFoundError, DaqNotSupportedError, ...
            return DaqError(f"{what} on {where}: {e}", code="daq.no_driver")
        if isinstance(e, ValueError) and "closed channel" in str(e):  # grpc: the channel was closed under us
            return DeviceLost(f"{what} on {where}: the gRPC channel is closed", code="daq.device_lost")
        return DaqError(f"{what} on {where}: {type(e).__name__}: {e}", code="daq.internal")

    def _rpc_error(self, rpc: str, description: str, what: str) -> DaqError:
        msg = f"{what} on {self._where()}: gRPC {rpc}: {description}"
        if rpc == "UNIMPLEMENTED":
            return DaqError(msg, code="daq.unsupported")
        if rpc == "DEADLINE_EXCEEDED":
            return DeviceLost(
                f"{what} on {self._where()}: no answer before the deadline: the server or the link is down "
                "(gRPC DEADLINE_EXCEEDED)",
                code="daq.device_lost",
            )
        if rpc in _LINK_DOWN_RPC:
            return DeviceLost(msg, code="daq.device_lost")
        return DaqError(msg, code="daq.rpc")

    def _new_task(self, name: str, channels: tuple[str, ...]) -> Any:
        """A new AO task over ``channels`` in a new session ``name`` (never someone else's)."""
        nidaqmx = self._nidaqmx
        task = nidaqmx.Task(name, grpc_options=self._grpc_options(name, "INITIALIZE_SERVER_SESSION"))
        try:
            task.ao_channels.add_ao_voltage_chan(
                self._physical(channels), min_val=self._caps.min_v, max_val=self._caps.max_v
            )
        except Exception:
            with contextlib.suppress(Exception):
                task.close()
            raise
        return task

    def _attach(self, name: str) -> Any:
        """The existing session ``name``, or ``None`` when the server has none of that name."""
        try:
            return self._nidaqmx.Task(name, grpc_options=self._grpc_options(name, "ATTACH_TO_SERVER_SESSION"))
        except self._nidaqmx.errors.RpcError as e:
            if getattr(e.rpc_code, "name", "") == "FAILED_PRECONDITION":
                return None
            raise

    def _close_main_task(self) -> None:
        task, self._task, self._writer, self._task_channels = self._task, None, None, ()
        if task is not None:
            with contextlib.suppress(Exception):
                task.close()

    # ---- ownership (daqctl.drivers.nidaqmx.ownership) ----------------------------------

    def _read_record(self) -> tuple[Any, Owner | None]:
        """The owner record session on the device server (attached, not ours) and the owner it names."""
        return self._ownership.read_record()

    def owns_card(self) -> bool:
        """Whether the server still grants this driver the card's reservation (``True`` locally)."""
        return self._ownership.owns_card()

    # ---- hooks -------------------------------------------------------------------------

    def clock_s(self) -> float:
        """Host monotonic time, never behind the card's sample clock (each generation advances it by its length)."""
        return time.monotonic() - self._clock_origin + self._clock_offset_s

    def _samples_generated(self) -> int:
        # DAQmx answers TotalSampPerChanGenerated on a task that ran, was stopped or aborted,
        # until it is cleared: an abort must not make the driver forget what the card played.
        if not self._began:
            return 0
        if self._task is None:
            raise DaqError(
                f"the AO task on {self._where()} is gone: what the last generation played cannot be read",
                code="daq.state",
            )
        with self._daqmx("reading the samples generated"):
            return int(self._task.out_stream.total_samp_per_chan_generated)

    def _incomplete_reason(self) -> str:
        try:
            if not self.owns_card():
                _, holder = self._read_record()
                who = holder.describe() if holder is not None else "another client"
                return f"the card was taken over by {who}"
        except Exception:  # the reason is a courtesy; the short count is the fact
            log.debug("could not tell why the generation stopped short", exc_info=True)
        return "the generation stopped before its end (aborted by another client, or the server)"

    def self_test(self) -> bool:
        """Write 0 V to every channel on demand and read the zero task's state back: ``True`` when done."""
        self.write_zeros()
        with self._daqmx("reading the task state"):
            return bool(self._zero_task.is_task_done())

    def _open(self) -> None:
        self._nidaqmx = _import_nidaqmx()
        owner, lock = self._ownership.take_lock()
        self._device_lock = lock
        self.owner = owner
        try:
            self._open_owned(owner, lock)
        except BaseException:
            self._release(forget=not self._reserved)
            raise
        if self.exit_handlers:
            _register(self)

    def _open_owned(self, owner: Owner, lock: DeviceLock) -> None:
        if self.link is not None:
            self._grpc_channel, _ = self.link.connect()
        with self._daqmx("reading the product type"):
            product = self._nidaqmx.system.Device(self.daq.device, grpc_options=self._grpc_options("")).product_type
        if product != self.daq.model:
            raise DaqError(
                f"{self.daq.device} is a {product}, but the rig declares a {self.daq.model}; nothing was written",
                code="daq.device_mismatch",
            )
        if self.link is not None:
            self._ownership.claim_on_server(owner, lock)
        with self._daqmx("opening the zero task"):
            self._open_zero_task()
        if self.link is None:
            with self._daqmx("reserving the card's channels"):
                self._ownership.check_local_reservation()
        with self._daqmx("creating the AO task"):
            chans = padded_channels(tuple(self.daq.channels), self._caps.channels)
            self._task = self._new_task(session_names(self.daq.device, owner.id)[0], chans)
            self._task_channels = chans

    def _open_zero_task(self) -> None:
        assert self.owner is not None
        stream_writers = self._nidaqmx.stream_writers
        self._zero_task = self._new_task(session_names(self.daq.device, self.owner.id)[1], self._caps.channels)
        self._zero_writer = stream_writers.AnalogMultiChannelWriter(self._zero_task.out_stream, auto_start=True)
        self._zero_writer.verify_array_shape = False

    def _close(self) -> None:
        _unregister(self)
        # Each clean-up RPC is short: a dead link must not hold the close for long, and what it
        # leaves on the server (sessions, reservation) the next owner reclaims.
        with self._short_calls():
            self._release(forget=True)

    def _release(self, *, forget: bool) -> None:
        """Give back everything this driver holds: tasks, owner record, reservation, channel, lock.

        ``forget``: drop the lock file's owner record too. It is kept when something could not be
        given back on the server, so the next owner on this machine knows whom to reclaim from.
        Once the link fails, the rest is not tried: each call would only wait out its deadline.
        """
        tasks = [t for t in (self._task, self._zero_task, self._record_task) if t is not None]
        self._task, self._writer, self._task_channels = None, None, ()
        self._zero_task, self._zero_writer, self._record_task = None, None, None
        link_ok, left_behind = True, False
        for task in tasks:
            if not link_ok:
                left_behind = True
                continue
            try:
                task.close()  # ClearTask
            except Exception as e:
                left_behind = True
                link_ok = not isinstance(self._translate(e, "clearing a session"), DeviceLost)
        if not self._ownership.unreserve(link_ok):
            left_behind = True
        if left_behind:
            log.warning("left sessions of %s on %s: the next owner reclaims them", self.daq.device, self.grpc_address)
        if self._grpc_channel is not None:
            with contextlib.suppress(Exception):
                self._grpc_channel.close()
            self._grpc_channel = None
        if self._device_lock is not None:
            self._device_lock.release(forget=forget and not left_behind)
            self._device_lock = None
        self.owner = None

    def _configure(self, timing: Timing) -> float:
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
                assert self.owner is not None
                self._close_main_task()
                self._task = self._new_task(session_names(self.daq.device, self.owner.id)[0], chans)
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
        with self._daqmx("reading back the sample clock rate"):
            # DAQmx coerces a rate its timebase cannot divide down to (300 kHz plays at 20 MHz / 67):
            # the base class refuses to play at any rate but the one the sequence was checked for.
            actual_hz = float(task.timing.samp_clk_rate)
        self._buffer_samples = buffer
        self._started = False
        self._began = False
        self._prestart = 0
        self._abort_requested = False
        return actual_hz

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
        self._began = True  # before the call: a start that fails may still have reached the card
        with self._daqmx("starting the generation"):
            self._task.start()
        self._started = True
        self._start_clock_s = self.clock_s()

    def _wait(self, timeout_s: float) -> None:
        timing = self._timing
        assert timing is not None
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            try:
                with self._daqmx("waiting for the generation"):
                    self._task.wait_until_done(timeout=max(0.0, min(WAIT_SLICE_S, left)))
                break
            except DaqTimeout as e:
                if e.daqmx_code != _WAIT_NOT_DONE or time.monotonic() >= deadline:
                    raise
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
        with self._daqmx("aborting the generation"), self._short_calls():
            task.control(self._nidaqmx.constants.TaskMode.TASK_ABORT)
        self._started = False

    def _write_zeros(self) -> None:
        if self._nidaqmx is None or self.owner is None:
            raise DaqError(f"{self.daq.device} is not open: nothing was written", code="daq.state")
        zeros = np.zeros(len(self._caps.channels))
        with self._daqmx("writing 0 V"), self._short_calls():
            if self._zero_task is None:
                self._open_zero_task()  # through the same link: _grpc_options refuses a closed one
            try:
                self._zero_writer.write_one_sample(zeros, timeout=WRITE_MARGIN_S)
            except self._nidaqmx.errors.DaqError as e:
                if int(e.error_code) != _RESOURCE_RESERVED or self._task is None:
                    raise
                # The main task still holds the channels: release them, then zero.
                self._task.control(self._nidaqmx.constants.TaskMode.TASK_UNRESERVE)
                self._zero_writer.write_one_sample(zeros, timeout=WRITE_MARGIN_S)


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
    "NidaqmxDriver",
    "max_samples_per_write",
    "nidaqmx_capabilities",
    "padded_channels",
    "record_session",
    "reservation_id",
    "session_names",
    "zero_all_drivers",
]

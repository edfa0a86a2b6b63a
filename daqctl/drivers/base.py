"""The analog-output driver interface, and the base class that every backend shares.

One Protocol for the hardware role (:class:`AnalogOutput`), separate
implementations (the NI-DAQmx driver, the simulated DAQ): no ``if simulate:``
inside a driver.

:class:`AnalogOutputBase` holds what no backend may skip (safety lives in one place): the
public methods check their arguments and the card's limits, then call a private
hook that acts; every failure of a hook is followed by an attempt to write 0 V
to every channel before the error propagates. A backend implements only the
``_hooks``.

The card keeps generating the last value it was given after a task stops, and
a device reset does not change the AO channels of the 671x/673x series (NI,
"Initialized States for Terminals and Output Channels"). Hence: opening writes
0 V first; close, abort and every error path write 0 V.
"""

from __future__ import annotations

import enum
import logging
import threading
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol, TypeVar, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from daqctl.errors import DaqctlError, DaqError
from daqctl.rig import PCI6733_TIMEBASE_HZ

log = logging.getLogger(__name__)

_T = TypeVar("_T")

Volts = NDArray[np.float64]


@dataclass(frozen=True)
class Capabilities:
    """What a card can do: channels, output range, resolution, update rate, buffer."""

    model: str
    channels: tuple[str, ...]
    min_v: float
    max_v: float
    resolution_bits: int
    max_rate_hz: float
    #: Largest finite generation, samples per channel, written before start.
    max_finite_samples: int
    #: Buffered output on this card needs an even number of channels (labscript-devices' NI_DAQmx
    #: requires it for the PCI-6733); the NI driver pads with an idle zero channel.
    even_channel_count: bool = False
    #: Sample clock timebase: the card makes ``timebase_hz / N`` and coerces any other rate.
    timebase_hz: float = PCI6733_TIMEBASE_HZ

    @property
    def lsb_v(self) -> float:
        """One DAC code step, V."""
        return (self.max_v - self.min_v) / float(2**self.resolution_bits)


class GenerationState(enum.Enum):
    """Where a driver is in the task state model (NI DAQmx task states, simplified)."""

    CLOSED = "closed"
    IDLE = "idle"
    CONFIGURED = "configured"
    RUNNING = "running"
    DONE = "done"


@dataclass(frozen=True)
class Timing:
    """Hardware timing of one generation.

    Attributes:
        channels: Channels of the task, in buffer row order.
        sample_rate_hz: Sample-clock rate.
        samples_per_channel: Total samples per channel of the generation.
        streamed: ``False``: the whole buffer is written before start (finite, regeneration off).
            ``True``: chunks keep being written while the card plays (non-regenerating stream).
    """

    channels: tuple[str, ...]
    sample_rate_hz: float
    samples_per_channel: int
    streamed: bool = False

    @property
    def duration_s(self) -> float:
        """Device time of the whole generation."""
        return self.samples_per_channel / self.sample_rate_hz


@runtime_checkable
class AnalogOutput(Protocol):
    """A hardware-timed multi-channel analog-output card (the PCI-6733 role)."""

    @property
    def capabilities(self) -> Capabilities:
        """What the card can do."""
        ...

    @property
    def state(self) -> GenerationState:
        """Where the driver is in its task state model."""
        ...

    def open(self) -> None:
        """Open the device and write 0 V to every channel before anything else."""
        ...

    def close(self) -> None:
        """Stop any generation, write 0 V to every channel, release the device."""
        ...

    def configure(self, timing: Timing) -> None:
        """Set up the sample clock and buffer for one finite or streamed generation."""
        ...

    def write(self, block: Volts) -> None:
        """Queue samples, shape ``(channels, n)``; in a streamed generation this may block for space."""
        ...

    def start(self) -> None:
        """Start the generation on the card's sample clock."""
        ...

    def wait(self, timeout_s: float) -> None:
        """Block until the generation has played every sample, or raise on timeout/abort/fault."""
        ...

    def abort(self) -> None:
        """Stop the generation now (safe from another thread) and write 0 V to every channel."""
        ...

    def write_zeros(self) -> None:
        """Write 0 V to every channel on demand, outside any timed generation."""
        ...

    def clock_s(self) -> float:
        """The device's clock, s: used to cool the I²t accumulators between sequences."""
        ...

    def samples_generated(self) -> int:
        """Samples per channel the card generated in the current (or last) generation (progress; 0 if unreadable)."""
        ...

    def generated_count(self) -> int | None:
        """The card's own count of samples per channel generated by the last generation, whatever ended it.

        Read after an abort too (what the corners and pulses played follow); ``None`` when the
        card cannot answer (its task is gone): then nobody knows how much played.
        """
        ...


class GenerationAborted(DaqError):
    """The generation was aborted (cancel, e-stop) before it played every sample."""


class AnalogOutputBase(ABC):
    """Shared behaviour of every backend: checks in public methods, zeros on every exit path."""

    def __init__(self, capabilities: Capabilities) -> None:
        self._caps = capabilities
        self._state = GenerationState.CLOSED
        self._timing: Timing | None = None
        self._written = 0
        #: Set by abort(), cleared by configure(): tells a late wait() it was aborted, not misused.
        self._aborted = False
        self._lock = threading.RLock()

    # ---- public API: check, then act -------------------------------------------------

    @property
    def capabilities(self) -> Capabilities:
        """What the card can do."""
        return self._caps

    @property
    def state(self) -> GenerationState:
        """Where the driver is in its task state model."""
        return self._state

    @property
    def timing(self) -> Timing | None:
        """Timing of the configured generation, if any."""
        return self._timing

    def open(self) -> None:
        """Open the device and write 0 V to every channel before anything else.

        A failed open writes nothing: the backend was not reached (or not owned), so there is
        no link a zero could honestly go through; ``_open`` gives back what it took.
        """
        with self._lock:
            if self._state is not GenerationState.CLOSED:
                return
            self._typed(self._open)
            self._state = GenerationState.IDLE
            self._guarded(self._write_zeros)

    def close(self) -> None:
        """Stop any generation, write 0 V everywhere, release the device (idempotent)."""
        if self._state is GenerationState.CLOSED:
            return
        try:
            self._stop_quietly()
            self._write_zeros()
        finally:
            try:
                self._close()
            finally:
                self._state = GenerationState.CLOSED
                self._timing = None

    def configure(self, timing: Timing) -> None:
        """Check the timing against the card's limits, then configure it."""
        self._require_open()
        caps = self._caps
        if not timing.channels:
            raise DaqError("a generation needs at least one channel", code="daq.config")
        unknown = [c for c in timing.channels if c not in caps.channels]
        if unknown:
            raise DaqError(f"channel(s) {', '.join(unknown)} not on the {caps.model}", code="daq.config")
        if len(set(timing.channels)) != len(timing.channels):
            raise DaqError("a channel appears twice in the task", code="daq.config")
        if not 0 < timing.sample_rate_hz <= caps.max_rate_hz:
            raise DaqError(
                f"sample rate {timing.sample_rate_hz:g} Hz outside (0, {caps.max_rate_hz:g}] Hz",
                code="daq.config",
            )
        if timing.samples_per_channel < 2:
            raise DaqError("a generation needs at least 2 samples per channel", code="daq.config")
        if not timing.streamed and timing.samples_per_channel > caps.max_finite_samples:
            raise DaqError(
                f"{timing.samples_per_channel} samples exceed the finite buffer ({caps.max_finite_samples}); stream it",
                code="daq.config",
            )
        with self._lock:
            if self._state is GenerationState.RUNNING:
                raise DaqError("cannot configure while a generation runs", code="daq.state")
            actual_hz = self._guarded(lambda: self._configure(timing))
            if abs(actual_hz - timing.sample_rate_hz) > 1e-9 * timing.sample_rate_hz:
                # The card would play every pulse longer (or shorter), with another I²t, than the
                # interlocks judged at the sequence's rate: what is checked must be what plays.
                self._timing = None  # nothing may be written into the generation the card set up
                self._safe_zero()
                raise DaqError(
                    f"the {caps.model} would play {actual_hz:.9g} Hz, not the {timing.sample_rate_hz:.9g} Hz the "
                    f"sequence was compiled and checked for (its sample clock is {caps.timebase_hz / 1e6:g} MHz / N): "
                    "nothing was played",
                    code="daq.rate",
                )
            self._timing = timing
            self._written = 0
            self._aborted = False
            self._state = GenerationState.CONFIGURED

    def write(self, block: Volts) -> None:
        """Check shape, finiteness and range of ``block`` against the card, then queue it.

        Raises:
            DaqError: bad shape, NaN/inf, a value outside the card's range, more samples
                than configured; the outputs are left at 0 V.
        """
        timing = self._require_timing()
        if block.dtype != np.float64 or block.ndim != 2 or block.shape[0] != len(timing.channels):
            raise DaqError(
                f"block must be float64 of shape ({len(timing.channels)}, n), got {block.dtype} {block.shape}",
                code="daq.write",
            )
        n = block.shape[1]
        if self._written + n > timing.samples_per_channel:
            raise DaqError(
                f"writing {n} samples would exceed the configured {timing.samples_per_channel}",
                code="daq.write",
            )
        if n and (not np.isfinite(block).all() or block.min() < self._caps.min_v or block.max() > self._caps.max_v):
            self._safe_zero()
            raise DaqError(
                f"block has samples outside [{self._caps.min_v}, {self._caps.max_v}] V or not finite",
                code="daq.range",
            )
        if self._written + n == timing.samples_per_channel and n and np.any(block[:, -1] != 0.0):
            self._safe_zero()
            raise DaqError("the last sample of a generation must be 0 V on every channel", code="daq.last_sample")
        self._guarded(lambda: self._write(block))
        self._written += n

    def start(self) -> None:
        """Start the configured generation."""
        self._require_timing()
        with self._lock:
            if self._state is not GenerationState.CONFIGURED:
                raise DaqError(f"cannot start in state {self._state.value}", code="daq.state")
            self._guarded(self._start)
            self._state = GenerationState.RUNNING

    def wait(self, timeout_s: float) -> None:
        """Block until done; raise :class:`GenerationAborted`, a timeout or a fault otherwise."""
        self._require_timing()
        if self._state is not GenerationState.RUNNING:
            if self._aborted:  # another thread aborted between start and this wait
                raise GenerationAborted("generation aborted", code="daq.aborted")
            raise DaqError(f"cannot wait in state {self._state.value}", code="daq.state")
        self._guarded(lambda: self._wait(timeout_s))
        self._guarded(self._check_complete)
        with self._lock:
            self._stop_quietly()
            self._state = GenerationState.DONE

    def _check_complete(self) -> None:
        """A generation that did not play every sample is never reported finished (the card's own count)."""
        timing = self._timing
        assert timing is not None
        generated = self._samples_generated()
        if generated < timing.samples_per_channel:
            raise DaqError(
                f"the generation ended after {generated} of {timing.samples_per_channel} samples per channel: "
                f"{self._incomplete_reason()}",
                code="daq.incomplete",
            )

    def _incomplete_reason(self) -> str:
        """Why a generation stopped short, as far as the backend can tell (backends override it)."""
        return "the card stopped before the end"

    def abort(self) -> None:
        """Stop now and write 0 V everywhere. Safe from any thread; never raises for a closed driver."""
        if self._state is GenerationState.CLOSED:
            return
        self._aborted = True
        try:
            self._abort()
        finally:
            try:
                self._write_zeros()
            finally:
                self._mark_idle()  # a zero that failed still ends the generation here

    def write_zeros(self) -> None:
        """Write 0 V to every channel on demand.

        A zero that fails is not tried again through the failure path (abort, then zero): it
        just failed, and on a hung link every further try only waits out another deadline.
        """
        self._require_open()
        self._typed(self._write_zeros)

    @abstractmethod
    def clock_s(self) -> float:
        """The device's clock, s."""

    def samples_generated(self) -> int:
        """Samples per channel generated so far (progress; the time from e-stop to 0 V)."""
        count = self.generated_count()
        return 0 if count is None else count

    def generated_count(self) -> int | None:
        """The card's own count of samples generated by the last generation, after an abort too; ``None`` if unreadable.

        DAQmx answers ``TotalSampPerChanGenerated`` on a task that was aborted or stopped, until
        the task is cleared: a generation cut short by a cancel or an e-stop is judged by what
        the card really played, never by the driver's state (which is idle after an abort).
        """
        try:
            return self._samples_generated()
        except Exception:  # informative for progress; the callers that need the truth see None
            log.debug("reading the samples generated failed", exc_info=True)
            return None

    @abstractmethod
    def _samples_generated(self) -> int:
        """The card's own count for the last generation started since :meth:`configure` (0 before its start).

        Raises when the card cannot answer. No default from the driver's own bookkeeping: what
        was written is not what played, and the driver's state is idle after an abort.
        """

    # ---- helpers ------------------------------------------------------------------------

    def _require_open(self) -> None:
        if self._state is GenerationState.CLOSED:
            raise DaqError("the device is not open", code="daq.state")

    def _require_timing(self) -> Timing:
        self._require_open()
        if self._timing is None:
            raise DaqError("no generation is configured", code="daq.state")
        return self._timing

    @staticmethod
    def _typed(action: Callable[[], _T]) -> _T:
        """Run a hook; whatever it raises leaves as a :class:`DaqctlError` (a backend bug as ``daq.internal``)."""
        try:
            return action()
        except DaqctlError:
            raise
        except Exception as e:
            raise DaqError(f"{type(e).__name__}: {e}", code="daq.internal") from e

    def _guarded(self, action: Callable[[], _T]) -> _T:
        """Run a hook; on any failure zero the outputs, then raise a :class:`DaqctlError`."""
        try:
            return self._typed(action)
        except DaqctlError:
            self._safe_zero()
            raise

    def _safe_zero(self) -> None:
        """Best effort 0 V on every channel after a failure; logs (never raises) if that fails too."""
        try:
            self._stop_quietly()
            self._write_zeros()
        except DaqctlError as e:  # the original error matters more; this one is one log line
            log.error("could not write 0 V after a failure: the outputs are unknown: %s", e.message)
        except Exception:
            log.exception("could not write 0 V after a failure: the outputs are unknown")
        self._mark_idle()

    def _mark_idle(self) -> None:
        """Back to idle after an abort or a failure, unless another thread closed the driver meanwhile.

        Never waits: an abort from another thread (the e-stop) must not block behind a start or
        a configure that holds the lock in a hardware call that hangs. That call sets the state
        itself when it returns, and the player aborts a start that returns after an abort.
        """
        if not self._lock.acquire(blocking=False):
            return
        try:
            if self._state is not GenerationState.CLOSED:
                self._state = GenerationState.IDLE
        finally:
            self._lock.release()

    def _stop_quietly(self) -> None:
        try:
            self._abort()
        except Exception:  # stopping an idle task may fail; zeroing follows anyway
            log.debug("stop after failure failed", exc_info=True)

    # ---- hooks a backend implements -------------------------------------------------------

    @abstractmethod
    def _open(self) -> None: ...

    @abstractmethod
    def _close(self) -> None: ...

    @abstractmethod
    def _configure(self, timing: Timing) -> float:
        """Configure the generation; return the sample rate the card will really use (read back, Hz)."""

    @abstractmethod
    def _write(self, block: Volts) -> None: ...

    @abstractmethod
    def _start(self) -> None: ...

    @abstractmethod
    def _wait(self, timeout_s: float) -> None: ...

    @abstractmethod
    def _abort(self) -> None:
        """Stop the generation now; outputs may hold their last value (the base zeros them)."""

    @abstractmethod
    def _write_zeros(self) -> None: ...


def channel_order(channels: Sequence[str]) -> tuple[str, ...]:
    """Channels sorted by their number (ao0, ao1, … ao10), the card's own order."""
    return tuple(sorted(channels, key=lambda c: int(c[2:])))

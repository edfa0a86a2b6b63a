"""Play a checked sequence on any :class:`~daqctl.drivers.base.AnalogOutput`.

Short sequences are one finite generation, written whole before start
(regeneration off); long ones are streamed chunk by chunk while the card plays,
so memory stays flat. Whatever happens (error, cancel, e-stop from another
thread, KeyboardInterrupt) the driver is aborted, which writes 0 V to every
channel; whether that write succeeded is recorded in an :class:`OutputState`
(the card holds its last value when a zero fails), never assumed.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from daqctl.drivers.base import AnalogOutput, GenerationAborted, GenerationState, Timing
from daqctl.safety import CheckedSequence

log = logging.getLogger(__name__)

#: Longest finite generation written whole before start, samples per channel (10 s at 100 kS/s).
FINITE_MAX_SAMPLES = 1_000_000
#: A streamed generation starts once this many chunks' worth of samples are written (chunks end on
#: all-zero instants, so some are shorter than the rig's ``chunk_samples``: count samples, not chunks).
PREFILL_CHUNKS = 2
#: Slack added to a generation's duration when waiting for it, s.
WAIT_MARGIN_S = 5.0

Outcome = Literal["completed", "aborted"]


Outputs = Literal["zero", "unknown", "driven"]


class OutputState:
    """What the card's outputs are known to be, from the outcome of the last hardware calls.

    ``zero``: the last call that set the outputs was a 0 V write (or a generation that played to
    its 0 V tail) and it succeeded, and no start is in flight. ``driven``: a generation was
    started. ``unknown``: a zero failed, a call failed without a confirmed zero after it, or a
    start is still in flight (it may reach the card after any abort did).

    Why a state of its own: the card holds its last value after a stop, an abort or an error,
    so "aborted" does not mean "at 0 V"; the e-stop, ``/status`` and the CLI report only what a
    successful call established. The lock guards the bookkeeping only, never a hardware call.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._state: Outputs = "unknown"
        self._starts_in_flight = 0
        #: Called with the new state after each change, on the thread that made it (calls from
        #: two threads may arrive out of order: a listener that reports should read :attr:`state`).
        self.on_change: Callable[[Outputs], None] | None = None

    @property
    def state(self) -> Outputs:
        """``zero``, ``unknown`` or ``driven``."""
        return self._state

    def _set(self, state: Outputs | None = None, *, starts: int = 0, only_from: Outputs | None = None) -> None:
        """Change the state (and the starts in flight) under the lock; tell the listener after it."""
        with self._lock:
            self._starts_in_flight += starts
            if only_from is not None and self._state != only_from:
                state = None
            if state == "zero" and self._starts_in_flight:
                state = "unknown"  # a start still on its way may land after this zero
            changed = state is not None and state != self._state
            if state is not None:
                self._state = state
            now = self._state
        listener = self.on_change
        if changed and listener is not None:
            listener(now)

    def zeroed(self, ok: bool) -> Outputs:
        """Record the outcome of a 0 V write (an abort, a close, an open)."""
        self._set("zero" if ok else "unknown")
        return self._state

    def completed(self) -> None:
        """A generation played every sample: its last sample is 0 V on every channel."""
        self._set("zero", only_from="driven")

    def failed(self) -> None:
        """A hardware call failed, or a zero was asked for: nothing is known until a zero succeeds."""
        self._set("unknown")

    def start_begins(self) -> None:
        """A start is on its way to the card."""
        self._set("driven", starts=1)

    def start_ends(self, ok: bool) -> None:
        """The start returned (``ok``) or raised."""
        self._set("driven" if ok else "unknown", starts=-1)


def zero_outputs(driver: AnalogOutput, outputs: OutputState) -> bool:
    """Abort any generation and write 0 V on every channel; never raises for a hardware failure.

    Returns:
        Whether the 0 V write succeeded. The outputs are known to be 0 V only if, besides,
        no start was in flight (``outputs.state == "zero"``).
    """
    if driver.state is GenerationState.CLOSED:
        return outputs.state == "zero"  # close wrote 0 V (and recorded how that went)
    try:
        driver.abort()
        ok = True
    except Exception:  # the stop or the zero failed: try the zero alone once more
        log.exception("abort failed; writing 0 V alone")
        try:
            driver.write_zeros()
            ok = True
        except Exception:
            log.exception("could not write 0 V: the outputs are unknown")
            ok = False
    outputs.zeroed(ok)
    return ok


class StartGate:
    """Closes the race between an abort (cancel, e-stop) from another thread and the start.

    The gate's lock is held only to check the stop flag and count the start in, never across
    the hardware call: an e-stop never waits for a ``start()`` that hangs (a slow RPC). After
    :meth:`stop` no start can begin; a start already on its way when the stop came is aborted
    by the player as soon as it returns (it may have reached the card after the e-stop's own
    abort), and until then the outputs are reported ``unknown``.
    """

    def __init__(self, outputs: OutputState | None = None) -> None:
        self._lock = threading.Lock()
        self._stopped = threading.Event()
        self.outputs = outputs or OutputState()

    @property
    def stopped(self) -> bool:
        """Whether an abort was requested."""
        return self._stopped.is_set()

    def stop(self) -> None:
        """Forbid any start from now on; no hardware call, never waits for one."""
        with self._lock:
            self._stopped.set()

    def abort(self, driver: AnalogOutput) -> bool:
        """Forbid any start, then abort the driver (0 V on every channel); whether the 0 V write succeeded."""
        self.stop()
        return zero_outputs(driver, self.outputs)

    def start(self, driver: AnalogOutput) -> None:
        """Start the driver unless an abort was requested; abort again if one came during the start."""
        with self._lock:
            if self._stopped.is_set():
                raise GenerationAborted("aborted before start", code="daq.aborted")
            self.outputs.start_begins()
        try:
            driver.start()
        except BaseException:
            self.outputs.start_ends(ok=False)
            raise
        self.outputs.start_ends(ok=True)
        if self._stopped.is_set():
            raise GenerationAborted("aborted while starting", code="daq.aborted")


@dataclass(frozen=True)
class PlayResult:
    """How a play ended, and the device-clock times of its first sample and its end."""

    outcome: Outcome
    start_s: float
    end_s: float
    samples_written: int


def play(
    driver: AnalogOutput,
    checked: CheckedSequence,
    *,
    on_start: Callable[[float], None] | None = None,
    speed: float = 1.0,
    gate: StartGate | None = None,
) -> PlayResult:
    """Play ``checked`` on ``driver`` and block until it is done or aborted.

    Args:
        driver: An open driver.
        checked: The output of :meth:`~daqctl.safety.interlocks.Interlocks.check` (nothing else plays).
        on_start: Called with the device time of the first sample, once started.
        speed: Device seconds per wall second of the backend (for the wait timeout).
        gate: Shared with whoever may abort from another thread (see :class:`StartGate`).

    Returns:
        ``completed``, or ``aborted`` when another thread aborted the driver (cancel, e-stop).

    Raises:
        DaqError: any backend failure; the driver was aborted and 0 V written before it
            propagates, and ``gate.outputs`` says whether that write succeeded.
        ValueError: ``checked`` is a validation-only check (nothing is written).
    """
    if not checked.playable:
        raise ValueError("a validation-only check cannot be played: check the sequence with the e-stop clear")
    compiled = checked.compiled
    gate = gate or StartGate()
    n = compiled.samples_per_channel
    streamed = n > min(FINITE_MAX_SAMPLES, driver.capabilities.max_finite_samples)
    timing = Timing(compiled.channels, compiled.sample_rate_hz, n, streamed=streamed)
    written = 0
    start_s = driver.clock_s()
    try:
        driver.configure(timing)
        chunks = compiled.chunks()
        prefill = PREFILL_CHUNKS * compiled.rig.daq.chunk_samples
        started = False
        for chunk in chunks:
            if gate.stopped:
                raise GenerationAborted("aborted while writing", code="daq.aborted")
            driver.write(chunk.volts)
            written += chunk.volts.shape[1]
            if streamed and not started and written >= prefill:
                start_s = _start(driver, gate, on_start)
                started = True
        if not started:
            start_s = _start(driver, gate, on_start)
        remaining = (n / compiled.sample_rate_hz) / max(speed, 1e-9)
        driver.wait(timeout_s=remaining + WAIT_MARGIN_S)
        gate.outputs.completed()
        return PlayResult("completed", start_s, start_s + n / compiled.sample_rate_hz, written)
    except GenerationAborted:
        log.info("generation aborted after %d samples written", written)
        # Whoever aborted (an e-stop, a cancel) zeroed and recorded how that went; this second
        # zero records its own outcome. Not "unknown" in between: an e-stop reading the state
        # right after its own confirmed zero would report the outputs unknown for nothing.
        zero_outputs(driver, gate.outputs)
        return PlayResult("aborted", start_s, driver.clock_s(), written)
    except BaseException:
        # The original error propagates; whether the zero after it worked is in gate.outputs.
        gate.outputs.failed()
        zero_outputs(driver, gate.outputs)
        raise


def _start(driver: AnalogOutput, gate: StartGate, on_start: Callable[[float], None] | None) -> float:
    t = driver.clock_s()
    gate.start(driver)
    if on_start is not None:
        on_start(t)
    return t

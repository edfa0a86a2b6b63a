"""One started generation: a thread that plays the output buffer on the card's sample clock.

Once started the card plays on its own, client or not; its last sample, an underflow, an abort or stop, or an
injected fault ends it, and the card holds the last sample played. Nothing here writes 0 V.
A generation waiting for a start trigger is armed: running for DAQmx (not done, its channels held),
playing nothing until the edge comes, if ever. How: docs/internals/drivers.md."""

from __future__ import annotations

import collections
import math
import threading
import time
from collections.abc import Callable

from nidaqmx.error_codes import DAQmxErrors

from daqctl.drivers.base import Volts
from daqctl.sim_backend.grpc_server.card import SimCard
from daqctl.sim_backend.grpc_server.errors import NiError
from daqctl.sim_backend.grpc_server.faults import FaultInjector, GenerationFault
from daqctl.sim_backend.simdaq import Fault

#: Real time: how late the next block may be before the buffer counts as run dry, s of device time.
#: The card itself has no slack; this absorbs the scheduling jitter of a loaded test machine.
UNDERFLOW_SLACK_S = 0.05
#: Real time: how often the generation thread looks at the sample clock, s.
TICK_S = 0.004


class Generation:
    """A generation over ``channels`` of ``total`` samples per channel at ``rate_hz``.

    Args:
        card: The card that plays it.
        faults: Asked for the fault armed for this generation.
        name: The task's name (logs, thread name).
        channels: Buffer row order.
        rate_hz: Sample clock.
        total: Samples per channel of the whole generation.
        buffer_samples: Output buffer, samples per channel (a streamed writer blocks while it is full).
        blocks: What the client wrote before start.
    """

    def __init__(
        self,
        card: SimCard,
        faults: FaultInjector,
        *,
        name: str,
        channels: tuple[str, ...],
        rate_hz: float,
        total: int,
        buffer_samples: int,
        blocks: list[Volts],
    ) -> None:
        self.card = card
        self.name = name
        self.channels = channels
        self.rate_hz = rate_hz
        self.total = total
        self.buffer_samples = buffer_samples
        self._faults = faults
        self._fault: GenerationFault | None = faults.take_generation_fault()
        self._queue: collections.deque[Volts] = collections.deque(blocks)
        self.written: int = int(sum(b.shape[1] for b in blocks))
        #: Samples per channel the card has generated (``TotalSampPerChanGenerated``).
        self.played = 0
        self.error: NiError | None = None
        self.aborted = False
        self.stalled = False
        self._cond = threading.Condition()
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"sim-card-{name}", daemon=True)
        self._t0_s: float | None = None
        self._wall0: float | None = None
        self._began = False

    @property
    def running(self) -> bool:
        """Whether the card is still generating (a stalled clock counts as running)."""
        return not self._done.is_set()

    @property
    def armed(self) -> bool:
        """Started by its task but still waiting for its start edge (nothing played)."""
        return not self._began and not self._done.is_set()

    def start(self, t0_s: float | None = None, wall0: float | None = None, rate_hz: float | None = None) -> bool:
        """Start playing: its first sample at ``t0_s`` of the card's clock (default now), at ``rate_hz``.

        A generation started by a start edge is given the master's start time and wall time
        (``wall0``), and the master's sample clock rate when it is clocked by the master. Returns
        whether it started (an aborted or already started one does not).
        """
        with self._cond:
            if self._began or self.aborted or self._done.is_set():
                return False
            self._began = True
            self._t0_s, self._wall0 = t0_s, wall0
            if rate_hz is not None:
                self.rate_hz = rate_hz
        self._thread.start()
        return True

    def space(self) -> int:
        """Free room in the output buffer, samples per channel."""
        with self._cond:
            return max(0, self.buffer_samples - (self.written - self.played))

    # ---- what clients do to it ---------------------------------------------------------

    def write(self, block: Volts, timeout_s: float, is_active: Callable[[], bool]) -> None:
        """Queue ``block`` while the generation plays; block while the buffer is full (up to ``timeout_s``)."""
        n = block.shape[1]
        if self.written + n > self.total:
            raise NiError(
                DAQmxErrors.INVALID_NUM_SAMPS_TO_WRITE.value,
                f"{self.written + n} samples exceed the {self.total} configured",
            )
        if n > self.buffer_samples:
            raise NiError(
                DAQmxErrors.SAMPLES_CAN_NOT_YET_BE_WRITTEN.value,
                f"{n} samples never fit the {self.buffer_samples}-sample buffer",
            )
        deadline = math.inf if timeout_s < 0 else time.monotonic() + timeout_s
        with self._cond:
            while True:
                if self.error is not None:
                    raise self.error
                if self.aborted or self._done.is_set():
                    raise NiError(DAQmxErrors.OPERATION_ABORTED.value, "the generation is not running")
                if self.written - self.played + n <= self.buffer_samples:
                    break
                if time.monotonic() >= deadline or not is_active():
                    raise NiError(DAQmxErrors.SAMPLES_CAN_NOT_YET_BE_WRITTEN.value)
                self._cond.wait(TICK_S)
            self._queue.append(block)
            self.written += n
            self._cond.notify_all()

    def wait(self, timeout_s: float, is_active: Callable[[], bool]) -> None:
        """Block until the generation has ended; raise its error, an abort, or -200560 after ``timeout_s``."""
        deadline = math.inf if timeout_s < 0 else time.monotonic() + timeout_s
        while not self._done.wait(min(0.05, max(0.0, deadline - time.monotonic()))):
            if time.monotonic() >= deadline:
                raise NiError(DAQmxErrors.WAIT_UNTIL_DONE_DOES_NOT_INDICATE_DONE.value)
            if not is_active():
                return  # the client went away; nobody reads the answer
        if self.error is not None:
            raise self.error
        if self.aborted:
            raise NiError(DAQmxErrors.OPERATION_ABORTED.value)

    def abort(self) -> None:
        """Stop the sample clock now; the card holds the last sample it played."""
        with self._cond:
            if self._done.is_set():
                return
            self.aborted = True
            if not self._began:  # armed, never triggered: nothing plays, it is over
                self._done.set()
            self._cond.notify_all()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)

    # ---- the card's clock ----------------------------------------------------------------

    def _run(self) -> None:
        card = self.card
        t0 = card.begin_generation(self._t0_s, self.rate_hz)
        wall0 = time.monotonic() if self._wall0 is None else self._wall0
        slack = max(1, int(UNDERFLOW_SLACK_S * self.rate_hz))
        try:
            while True:
                with self._cond:
                    if self.aborted:
                        return
                    due = self._due(wall0)
                    fault = self._fault
                    if fault is not None:
                        due = min(due, max(self.played, fault.at_sample))
                    start, pieces = self.played, self._take(due)
                for piece in pieces:  # outside the lock: the physics may take its time
                    card.play(t0 + start / self.rate_hz, self.rate_hz, self.channels, piece)
                    start += piece.shape[1]
                with self._cond:
                    self.played = start
                    self._cond.notify_all()
                    if fault is not None and self.played >= fault.at_sample:
                        self._fire(fault)
                        if self.error is not None:
                            return
                    if self.played >= self.total:
                        return
                    if self.stalled or not self._queue:
                        if card.realtime and not self.stalled and due - self.played > slack:
                            self.error = NiError(DAQmxErrors.GEN_STOPPED_TO_PREVENT_REGEN_OF_OLD_SAMPLES.value)
                            return
                        self._cond.wait(TICK_S if card.realtime else 0.05)
                    elif card.realtime:
                        self._cond.wait(TICK_S)
        finally:
            with self._cond:
                self._done.set()
                self._cond.notify_all()

    def _due(self, wall0: float) -> int:
        """Samples the sample clock has reached (all of them in virtual time)."""
        if self.stalled:
            return self.played
        if not self.card.realtime:
            return self.total
        return min(self.total, int((time.monotonic() - wall0) * self.card.speed * self.rate_hz))

    def _take(self, due: int) -> list[Volts]:
        """Pop queued samples up to sample index ``due`` (exclusive), splitting the head block."""
        pieces: list[Volts] = []
        have = self.played
        while have < due and self._queue:
            head = self._queue[0]
            take = min(head.shape[1], due - have)
            if take == head.shape[1]:
                pieces.append(self._queue.popleft())
            else:
                pieces.append(head[:, :take])
                self._queue[0] = head[:, take:]
            have += take
        return pieces

    def _fire(self, fault: GenerationFault) -> None:
        self._fault = None
        self._faults.fired(fault)
        if fault.kind is Fault.TIMEOUT:
            self.stalled = True  # the sample clock stops; the task stays running until aborted
            return
        what = "DAC underflow" if fault.kind is Fault.WRITE_ERROR else "device lost"
        self.error = NiError(fault.code, f"simulated {what} at sample {self.played}")

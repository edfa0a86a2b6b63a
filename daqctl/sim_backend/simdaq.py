"""A simulated PCI-6733 that behaves as the card does, on virtual or real time.

Samples are played on a sample clock and recorded with their time, the outputs hold the last value played, faults
are injected on demand, and listeners (the physics) get every played block. How: docs/internals/simulator.md."""

from __future__ import annotations

import enum
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from daqctl.drivers.base import (
    AnalogOutputBase,
    Capabilities,
    GenerationAborted,
    GenerationState,
    Timing,
    Volts,
)
from daqctl.drivers.pci6733 import pci6733_capabilities
from daqctl.errors import ConverterFault, DaqError, DaqTimeout, DeviceLost
from daqctl.rig import DaqConfig, coerced_rate_hz

__all__ = ["Fault", "PlayedBlock", "SimDaq", "pci6733_capabilities", "simulated_capabilities"]

Listener = Callable[[float, float, tuple[str, ...], Volts], None]


def simulated_capabilities(daq: DaqConfig) -> Capabilities:
    """A simulated PCI-6733 with every channel the rig names: ``ao0`` up to its highest, eight at least.

    A real card has eight; a rig of one card naming more plays on one simulated card before it is
    decided which real cards its channels are on. Range, resolution and rate stay the card's.
    """
    card = pci6733_capabilities(daq)
    if daq.several_cards:
        # One simulated card of every card's channels (Dev2/ao3): what play_on_plant drives for the
        # physics alone. build_simulator plays such a rig on a card set of SimCards instead.
        return replace(card, channels=tuple(daq.channels))
    highest = max(int(ch.removeprefix("ao")) for ch in daq.channels)
    count = max(len(card.channels), highest + 1)
    return replace(card, channels=tuple(f"ao{i}" for i in range(count)))


#: Host buffer of a streamed generation in real-time mode, samples per channel.
STREAM_BUFFER_SAMPLES = 262_144


class Fault(enum.Enum):
    """Faults the simulated card can be told to produce."""

    WRITE_ERROR = "write_error"
    TIMEOUT = "timeout"
    DEVICE_LOST = "device_lost"
    CONVERTER_FAULT = "converter_fault"


@dataclass
class _ArmedFault:
    kind: Fault
    at_sample: int
    channel: str | None
    persist: bool = False


@dataclass(frozen=True)
class PlayedBlock:
    """A block of played samples and the sample-clock time of its first sample."""

    t_start_s: float
    sample_rate_hz: float
    channels: tuple[str, ...]
    volts: Volts


class SimDaq(AnalogOutputBase):
    """Simulated analog-output card implementing :class:`~daqctl.drivers.base.AnalogOutput`.

    Args:
        capabilities: The card to imitate (default: a PCI-6733).
        speed: ``math.inf`` (default) for virtual time; ``1.0`` for real time; any other
            positive value plays that many device seconds per wall second.
        record: Keep every played block (tests, plots). Bounded by ``max_record_samples``.
        max_record_samples: Beyond this many recorded samples per channel, the oldest
            blocks are dropped (a long service run must not grow without bound).
    """

    def __init__(
        self,
        capabilities: Capabilities | None = None,
        *,
        speed: float = math.inf,
        record: bool = True,
        max_record_samples: int = 2_000_000,
    ) -> None:
        super().__init__(capabilities or pci6733_capabilities())
        if not speed > 0:
            raise ValueError("speed must be positive")
        self.speed = speed
        self.record = record
        self.max_record_samples = max_record_samples
        self.recording: list[PlayedBlock] = []
        self._recorded = 0
        self._listeners: list[Listener] = []
        self._levels = np.zeros(len(self._caps.channels))
        self._queue: list[Volts] = []
        self._queued = 0
        self._played = 0
        self._t0 = 0.0
        self._virtual_s = 0.0
        self._wall_origin = time.monotonic()
        self._running = False
        self._started_once = False
        self._abort_event = threading.Event()
        self._fault: _ArmedFault | None = None
        self._pending_error: DaqError | None = None
        self._lost = False
        self._zeros_fail = False
        self._start_hold: threading.Event | None = None
        self._start_hold_s = 0.0
        #: Set when a held start is waiting inside the card (see :meth:`hold_next_start`).
        self.start_entered = threading.Event()
        self._abort_hold: threading.Event | None = None
        self._abort_hold_s = 0.0
        #: Set when a held abort is waiting inside the card (see :meth:`hold_next_abort`).
        self.abort_entered = threading.Event()
        self.zero_writes = 0
        self.zero_failures = 0

    # ---- simulator controls ------------------------------------------------------------

    @property
    def realtime(self) -> bool:
        """Whether the card plays at wall-clock pace (scaled by ``speed``)."""
        return math.isfinite(self.speed)

    def add_listener(self, listener: Listener) -> None:
        """Call ``listener`` with every block the card plays (the physics hooks in here)."""
        self._listeners.append(listener)

    def inject_fault(
        self, kind: Fault, *, at_sample: int = 0, channel: str | None = None, persist: bool = False
    ) -> None:
        """Arm a one-shot fault, fired when the generation reaches ``at_sample``.

        ``WRITE_ERROR`` fires on the next write; the others when the sample clock reaches
        ``at_sample`` of the next generation. ``CONVERTER_FAULT`` names ``channel``.
        ``persist`` (``DEVICE_LOST`` only): the device stays lost after it fires, every call,
        0 V writes included, failing until :meth:`restore_device`; without it the error is
        reported once and the card answers again (a transient loss, as the gRPC server's).
        """
        self._fault = _ArmedFault(kind, at_sample, channel, persist and kind is Fault.DEVICE_LOST)

    def lose_device(self) -> None:
        """The device stops answering now: every call fails (0 V writes too) until :meth:`restore_device`."""
        self._lost = True

    def restore_device(self) -> None:
        """The lost device answers again (replugged, the server restarted); what it holds is unchanged."""
        self._lost = False

    @property
    def device_lost(self) -> bool:
        """Whether the device is lost (see :meth:`lose_device`)."""
        return self._lost

    def fail_zeros(self, failing: bool = True) -> None:
        """Make every 0 V write fail (``True``) until called with ``False``.

        Stands for a converter or card that stopped answering: aborts still stop the sample
        clock, but the outputs hold the last value they were given, and the write raises.
        """
        self._zeros_fail = failing

    def hold_next_start(self, release: threading.Event, *, timeout_s: float = 30.0) -> None:
        """Make the next start block inside the card until ``release`` is set (at most ``timeout_s``).

        Stands for a start RPC that hangs: the call holds the driver's lock the whole time,
        and whatever reaches the card meanwhile (an abort) is processed before the start is.
        """
        self.start_entered.clear()
        self._start_hold = release
        self._start_hold_s = timeout_s

    def hold_next_abort(self, release: threading.Event, *, timeout_s: float = 30.0) -> None:
        """Make the next abort stop the sample clock at once but return only when ``release`` is set.

        Stands for an abort RPC that is slow to answer: the card took the command (the
        generation stops, a waiting player wakes up), the caller is held (at most ``timeout_s``),
        and its 0 V write comes after it returns.
        """
        self.abort_entered.clear()
        self._abort_hold = release
        self._abort_hold_s = timeout_s

    def output_levels(self) -> dict[str, float]:
        """The voltage each channel is generating right now."""
        return {ch: float(v) for ch, v in zip(self._caps.channels, self._levels, strict=True)}

    def all_zero(self) -> bool:
        """Whether every channel is at exactly 0 V."""
        return bool(np.all(self._levels == 0.0))

    def recorded(self, channels: Sequence[str] | None = None) -> tuple[np.ndarray, Volts]:
        """Concatenate the recording: (times_s, volts of shape (channels, n))."""
        chans = tuple(channels) if channels is not None else None
        times: list[np.ndarray] = []
        blocks: list[Volts] = []
        for b in self.recording:
            if chans is not None and b.channels != chans:
                continue
            n = b.volts.shape[1]
            times.append(b.t_start_s + np.arange(n) / b.sample_rate_hz)
            blocks.append(b.volts)
        if not blocks:
            return np.zeros(0), np.zeros((len(chans or ()), 0))
        return np.concatenate(times), np.concatenate(blocks, axis=1)

    @property
    def generation_start_s(self) -> float | None:
        """Clock time of the first sample of the last generation started (``None`` before any)."""
        return self._t0 if self._started_once else None

    def play_due(self) -> None:
        """Real-time mode: play (and pass to the listeners) every sample the sample clock has reached.

        A caller that holds a running generation without calling :meth:`wait` (the simulated
        gRPC device server between RPCs) calls this so the physics follows the clock.
        """
        with self._lock:
            if self._running and self.realtime:
                self._advance_clock()

    def advance_idle(self, seconds: float) -> None:
        """Let virtual time pass with no generation (coils cool)."""
        self._virtual_s += seconds

    # ---- hooks -------------------------------------------------------------------------

    def clock_s(self) -> float:
        """Virtual time in virtual mode; scaled wall time in real-time mode."""
        if self.realtime:
            return self._virtual_s + (time.monotonic() - self._wall_origin) * self.speed
        return self._virtual_s

    def _samples_generated(self) -> int:
        # As DAQmx: the count of the last generation stays readable after a stop or an abort,
        # until the task is gone (closed), and a new configuration starts it again from 0.
        if self._state is GenerationState.CLOSED:
            raise DaqError("the simulated card is closed: its task and its count are gone", code="daq.state")
        return self._played

    def _open(self) -> None:
        self._check_lost()  # a lost device cannot be opened either: only restore_device() brings it back
        self._pending_error = None

    def _close(self) -> None:
        self._running = False

    def _configure(self, timing: Timing) -> float:
        self._check_lost()
        self._queue = []
        self._queued = 0
        self._played = 0
        self._running = False
        self._abort_event.clear()
        # As DAQmx: a rate the timebase cannot divide down to exactly is coerced to the nearest it can.
        return coerced_rate_hz(timing.sample_rate_hz, self._caps.timebase_hz)

    def _write(self, block: Volts) -> None:
        self._check_lost()
        if self._fault is not None and self._fault.kind is Fault.WRITE_ERROR:
            self._fault = None
            raise DaqError("simulated write error: the card refused the block", code="daq.write", daqmx_code=-200018)
        self._raise_pending()
        timing = self._timing
        assert timing is not None
        if not self._running:
            self._queue.append(block.copy())
            self._queued += block.shape[1]
            return
        # Streamed generation already running: in real time, block while the buffer is full.
        if self.realtime:
            while self._queued - self._played_wall_target() > STREAM_BUFFER_SAMPLES:
                if self._abort_event.wait(0.005):
                    raise GenerationAborted("generation aborted while writing", code="daq.aborted")
                self._advance_clock()
                self._raise_pending()
        self._queue.append(block.copy())
        self._queued += block.shape[1]
        if not self.realtime:
            self._advance_clock()
            self._raise_pending()

    def _start(self) -> None:
        self._held_start()
        self._check_lost()
        self._begin(self.clock_s(), time.monotonic())
        if not self.realtime:
            self._advance_clock()
            self._raise_pending()

    def _held_start(self) -> None:
        """Wait here while a start is held (:meth:`hold_next_start`)."""
        hold, self._start_hold = self._start_hold, None
        if hold is not None:
            self.start_entered.set()
            hold.wait(self._start_hold_s)

    def _begin(self, t0_s: float, wall_s: float) -> None:
        """The sample clock starts: the first sample plays at clock time ``t0_s`` (wall time ``wall_s``)."""
        self._running = True
        self._started_once = True
        self._t0 = t0_s
        self._start_wall = wall_s

    def _advance_clock(self) -> None:
        """Play what the sample clock has reached: all that is written (virtual time), or what wall time reached."""
        self._play_until(self._played_wall_target() if self.realtime else self._queued)

    def _played_wall_target(self) -> int:
        assert self._timing is not None
        elapsed = (time.monotonic() - self._start_wall) * self.speed
        return min(self._queued, int(elapsed * self._timing.sample_rate_hz))

    def _wait(self, timeout_s: float) -> None:
        timing = self._timing
        assert timing is not None
        deadline = time.monotonic() + timeout_s
        total = timing.samples_per_channel
        while True:
            self._raise_pending()
            if self._abort_event.is_set():
                raise GenerationAborted("generation aborted", code="daq.aborted")
            if self._played >= total:
                break
            if not self.realtime and self._queued < total and not timing.streamed:
                raise DaqError(
                    f"finite generation started with {self._queued} of {total} samples written",
                    code="daq.underflow",
                    daqmx_code=-200290,
                )
            self._advance_clock()
            self._raise_pending()
            if self._played >= total:
                break
            # Only a sample clock that has not reached the end in time is a timeout: listeners
            # (the physics) catching up on samples already due are computing, not late.
            clock_short = not self.realtime or self._played_wall_target() < min(self._queued, total)
            if (time.monotonic() > deadline and clock_short) or (not self.realtime and self._queued < total):
                raise DaqTimeout(
                    f"generation not done after {timeout_s:.3f} s ({self._played}/{total} samples played)",
                    code="daq.timeout",
                    daqmx_code=-200560,
                )
            if self._abort_event.wait(0.002):
                raise GenerationAborted("generation aborted", code="daq.aborted")
        self._running = False
        if not self.realtime:
            self._virtual_s = self._t0 + total / timing.sample_rate_hz

    def _abort(self) -> None:
        self._abort_event.set()
        self._running = False
        if self._timing is not None and not self.realtime:
            self._virtual_s = max(self._virtual_s, self._t0 + self._played / self._timing.sample_rate_hz)
        hold, self._abort_hold = self._abort_hold, None
        if hold is not None:
            self.abort_entered.set()
            hold.wait(self._abort_hold_s)

    def _write_zeros(self) -> None:
        if self._zeros_fail or self._lost:
            self.zero_failures += 1
        # A device that is gone cannot be written, 0 V included: its outputs hold what they had
        # (and nobody can tell) until restore_device(); a zero never brings it back.
        self._check_lost()
        if self._zeros_fail:
            raise DaqError("simulated fault: the card did not take 0 V (outputs hold their values)", code="daq.zero")
        self._levels = np.zeros(len(self._caps.channels))
        self.zero_writes += 1

    # ---- playing -----------------------------------------------------------------------

    def _check_lost(self) -> None:
        if self._lost:
            raise DeviceLost("simulated device lost: the card no longer answers", code="daq.device_lost")

    def _raise_pending(self) -> None:
        if self._pending_error is not None:
            err, self._pending_error = self._pending_error, None
            raise err

    def _play_until(self, target: int) -> None:
        """Play queued samples up to sample index ``target`` (exclusive), firing armed faults."""
        timing = self._timing
        assert timing is not None
        fault = self._fault
        if fault is not None and fault.kind is not Fault.WRITE_ERROR and fault.at_sample < target:
            target = max(self._played, fault.at_sample)
            fire = True
        else:
            fire = False
        while self._played < target and self._queue:
            head = self._queue[0]
            head_start = self._queued - sum(b.shape[1] for b in self._queue)
            offset = self._played - head_start
            take = min(head.shape[1] - offset, target - self._played)
            part = head[:, offset : offset + take]
            self._emit(part)
            self._played += take
            if offset + take >= head.shape[1]:
                self._queue.pop(0)
        if fire and fault is not None:
            self._fault = None
            self._fire(fault)

    def _emit(self, part: Volts) -> None:
        timing = self._timing
        assert timing is not None
        t_start = self._t0 + self._played / timing.sample_rate_hz
        rows = [self._caps.channels.index(c) for c in timing.channels]
        self._levels[rows] = part[:, -1]
        if self.record:
            # part views this card's own copy of the written block: nothing else can change it
            self.recording.append(PlayedBlock(t_start, timing.sample_rate_hz, timing.channels, part))
            self._recorded += part.shape[1]
            while self._recorded > self.max_record_samples and len(self.recording) > 1:
                self._recorded -= self.recording.pop(0).volts.shape[1]
        for listener in self._listeners:
            listener(t_start, timing.sample_rate_hz, timing.channels, part)

    def _fire(self, fault: _ArmedFault) -> None:
        self._running = False
        at = self._played
        if fault.kind is Fault.TIMEOUT:
            self._pending_error = DaqTimeout(
                f"simulated timeout: the sample clock stalled at sample {at}", code="daq.timeout", daqmx_code=-200560
            )
        elif fault.kind is Fault.DEVICE_LOST:
            self._lost = fault.persist
            self._pending_error = DeviceLost(
                f"simulated device lost at sample {at}", code="daq.device_lost", daqmx_code=-201003
            )
        else:
            ch = fault.channel or (self._timing.channels[0] if self._timing else "ao0")
            self._pending_error = ConverterFault(
                f"converter on {ch} reported a fault at sample {at}", code="daq.converter_fault", channel=ch
            )

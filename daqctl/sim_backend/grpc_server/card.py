"""The simulated PCI-6733 behind the simulated device server: its outputs, its clock, what it played.

A card of its own rather than a driver: behind NI's server nobody writes 0 V after a failure, so this card only
changes its outputs when a generation plays or a client writes, and never zeros on its own.
How: docs/internals/drivers.md."""

from __future__ import annotations

import collections
import math
import threading
import time
from collections.abc import Callable, Sequence

import numpy as np

from daqctl.drivers.base import Capabilities, Volts
from daqctl.sim_backend.simdaq import PlayedBlock

Listener = Callable[[float, float, tuple[str, ...], Volts], None]


class SimClock:
    """Device time, shared by every card of one server: virtual (advanced by what plays) or scaled wall time.

    One clock for every device, so that "the same sample index" means one instant for every card: a
    card started by software before the master plays first and ends later on it, as it would on the
    rig (one card's samples do not happen in a time of their own).

    Args:
        speed: ``math.inf`` for virtual time; any positive value plays that many device seconds per wall second.
    """

    def __init__(self, speed: float = math.inf) -> None:
        if not speed > 0:
            raise ValueError("speed must be positive")
        self.speed = speed
        self._virtual_s = 0.0
        self._wall_origin = time.monotonic()
        self._lock = threading.Lock()

    @property
    def realtime(self) -> bool:
        """Whether generations play at wall-clock pace (scaled by ``speed``)."""
        return math.isfinite(self.speed)

    def now_s(self) -> float:
        """The clock: virtual time, or scaled wall time in real-time mode."""
        with self._lock:
            if self.realtime:
                return self._virtual_s + (time.monotonic() - self._wall_origin) * self.speed
            return self._virtual_s

    def advance_to(self, t_s: float) -> None:
        """Virtual time: a card played until ``t_s`` (the clock never goes back)."""
        with self._lock:
            if not self.realtime:
                self._virtual_s = max(self._virtual_s, t_s)


class SimCard:
    """Eight analog outputs that hold their last value, on a sample clock.

    Args:
        capabilities: The card to imitate (channels, range, rate).
        speed: ``math.inf`` for virtual time; 1.0 for real time; any other positive value plays
            that many device seconds per wall second.
        record: Keep every played block (tests). Bounded by ``max_record_samples``.
        max_record_samples: Beyond this many recorded samples per channel the oldest blocks go.
        clock: The device time this card shares with the server's other cards (default its own, at ``speed``).
        name: The card's DAQmx device name (what the probe reports it as).
    """

    def __init__(
        self,
        capabilities: Capabilities,
        *,
        speed: float = math.inf,
        record: bool = True,
        max_record_samples: int = 2_000_000,
        clock: SimClock | None = None,
        name: str = "Dev1",
    ) -> None:
        self.clock = clock if clock is not None else SimClock(speed)
        self.capabilities = capabilities
        self.channels = capabilities.channels
        self.speed = self.clock.speed
        self.name = name
        self.record = record
        self.max_record_samples = max_record_samples
        self.recording: list[PlayedBlock] = []
        #: On-demand writes of 0 V on every channel they named (what the drivers' zero tasks do).
        self.zero_writes = 0
        self._recorded = 0
        self._listeners: list[Listener] = []
        self._levels = np.zeros(len(self.channels))
        #: ``(wall time, all at 0 V)`` each time the outputs reached 0 V on every channel or left it
        #: (``time.time()``, when the card's outputs changed): what "from a kill to 0 V" is measured
        #: from, the card's own record rather than a client's polling. The last 4096 are kept.
        self.zero_changes: collections.deque[tuple[float, bool]] = collections.deque(maxlen=4096)
        self._at_zero = True
        self._generation_start_s: float | None = None
        self._start_sample: int | None = None
        self._lock = threading.Lock()

    @property
    def realtime(self) -> bool:
        """Whether generations play at wall-clock pace (scaled by ``speed``)."""
        return self.clock.realtime

    def clock_s(self) -> float:
        """The card's clock (the server's, shared by its cards): virtual time, or scaled wall time."""
        return self.clock.now_s()

    def add_listener(self, listener: Listener) -> None:
        """Call ``listener`` with every block the card plays (the physics hooks in here)."""
        self._listeners.append(listener)

    @property
    def generation_start_s(self) -> float | None:
        """Clock time of the first sample of the last generation started (``None`` before any)."""
        return self._generation_start_s

    @property
    def start_sample(self) -> int | None:
        """The sample index, on the sample clock it played at, of the first sample of the last generation.

        Counted from the server's time 0 (``round(t0 × rate)``): cards started on one start edge of
        one clock have the same index; a card started on its own, another (``None`` before any).
        """
        return self._start_sample

    def arm_generation(self) -> None:
        """A generation was started and waits for its first sample: no start sample until it plays one."""
        self._start_sample = None

    def begin_generation(self, t0_s: float | None = None, rate_hz: float | None = None) -> float:
        """A generation starts at ``t0_s`` (default now): remember when (the plant service reports it).

        ``rate_hz``: its sample clock, for :attr:`start_sample`. Returns the start time.
        """
        t0 = self.clock_s() if t0_s is None else t0_s
        self._generation_start_s = t0
        self._start_sample = round(t0 * rate_hz) if rate_hz else None
        return t0

    def play(self, t_start_s: float, sample_rate_hz: float, channels: tuple[str, ...], block: Volts) -> None:
        """The card generated ``block`` from ``t_start_s`` on: its outputs now hold the last sample."""
        n = block.shape[1]
        if n == 0:
            return
        rows = [self.channels.index(c) for c in channels]
        with self._lock:
            self._levels[rows] = block[:, -1]
            self._note_zero()
            self.clock.advance_to(t_start_s + n / sample_rate_hz)
            if self.record:
                self.recording.append(PlayedBlock(t_start_s, sample_rate_hz, channels, block))
                self._recorded += n
                while self._recorded > self.max_record_samples and len(self.recording) > 1:
                    self._recorded -= self.recording.pop(0).volts.shape[1]
        for listener in self._listeners:
            listener(t_start_s, sample_rate_hz, channels, block)

    def write_on_demand(self, channels: Sequence[str], values: Volts) -> None:
        """An on-demand (untimed) write: the named channels take ``values`` now and hold them."""
        rows = [self.channels.index(c) for c in channels]
        with self._lock:
            self._levels[rows] = values
            self._note_zero()
            if not np.any(values):
                self.zero_writes += 1

    def zero_change_log(self) -> list[tuple[float, bool]]:
        """:attr:`zero_changes`, oldest first (a copy taken under the card's lock)."""
        with self._lock:
            return list(self.zero_changes)

    def _note_zero(self) -> None:
        """Record a change between "every channel at 0 V" and not (under the lock)."""
        at_zero = not bool(np.any(self._levels))
        if at_zero != self._at_zero:
            self._at_zero = at_zero
            self.zero_changes.append((time.time(), at_zero))

    def clear_recording(self) -> None:
        """Forget what was played (a test starting afresh); the outputs keep their levels."""
        with self._lock:
            self.recording.clear()
            self._recorded = 0

    def output_levels(self) -> dict[str, float]:
        """The voltage each channel is generating right now."""
        with self._lock:
            return {ch: float(v) for ch, v in zip(self.channels, self._levels, strict=True)}

    def all_zero(self) -> bool:
        """Whether every channel is at exactly 0 V."""
        with self._lock:
            return bool(np.all(self._levels == 0.0))

    def recorded(self, channels: Sequence[str] | None = None) -> tuple[np.ndarray, Volts]:
        """Concatenate the recording: (times_s, volts of shape (channels, n)), optionally one channel set."""
        chans = tuple(channels) if channels is not None else None
        with self._lock:
            blocks = [b for b in self.recording if chans is None or b.channels == chans]
        if not blocks:
            return np.zeros(0), np.zeros((len(chans or ()), 0))
        times = [b.t_start_s + np.arange(b.volts.shape[1]) / b.sample_rate_hz for b in blocks]
        return np.concatenate(times), np.concatenate([b.volts for b in blocks], axis=1)

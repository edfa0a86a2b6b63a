"""Simulated PCI-6733 cards of one rig, joined by a simulated RTSI cable.

Each :class:`SimCard` is a :class:`~daqctl.sim_backend.simdaq.SimDaq` playing one
:class:`~daqctl.drivers.cards.CardRole`. The :class:`RtsiBus` between them is what makes a set of
cards play as one, and only as far as the routes allow, as on the real cable:

* the master's sample clock and start trigger are on the bus only while the master's task is
  configured (its own terminals ``/Dev1/ao/SampleClock``, ``/Dev1/ao/StartTrigger``, and the RTSI
  lines its role exports them to);
* a slave started before the master's start (armed) begins on the master's start edge, at the
  master's sample index of that edge, and is clocked by the master from then on: it plays no
  sample the master's clock has not reached, and stops when the master's clock stops;
* a slave armed after the edge misses it, and a slave whose clock or trigger terminal is not on the
  bus is never started: both generate nothing, and their wait times out as DAQmx's does
  (``-200560``);
* every card holds its last value after a stop, an abort or an error (as :class:`SimDaq`).

The physics sees every card's channels sample-aligned: each time the master's clock advances, the
bus hands its listeners (the :class:`~daqctl.sim_backend.physics.ArrayPlant`) one block with every
card's rows for the same samples, a card that is not playing at its held level. See
docs/simulator.md, "Several cards".
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np

from daqctl.drivers.base import Capabilities, Timing, Volts
from daqctl.drivers.cards import CardRole
from daqctl.errors import DaqTimeout
from daqctl.sim_backend.simdaq import STREAM_BUFFER_SAMPLES, Listener, SimDaq, pci6733_capabilities

__all__ = ["WAIT_TIMEOUT_CODE", "RtsiBus", "SimCard"]

#: DAQmx's error for a wait that times out (``DAQmxErrors.WAIT_UNTIL_DONE_DOES_NOT_INDICATE_DONE``).
WAIT_TIMEOUT_CODE = -200560
_WAIT_TIMEOUT_TEXT = "Wait Until Done did not indicate that the task was done within the specified timeout."

#: DAQmx's error for a write that found no space in the buffer within its timeout (``SAMPLES_CAN_NOT_YET_BE_WRITTEN``).
WRITE_TIMEOUT_CODE = -200292
_WRITE_TIMEOUT_TEXT = "Some or all of the samples to write could not be written to the buffer yet."
#: How long a write waits for space in real time, s (nidaqmx's default write timeout).
WRITE_TIMEOUT_S = 10.0

SAMPLE_CLOCK = "sample_clock"
START_TRIGGER = "start_trigger"


class RtsiBus:
    """The RTSI cable of one rig: which signals are on it, the master's start edge, its clock's ticks.

    Every card of the rig joins it (:meth:`join`, in the rig's card order). Listeners added with
    :meth:`add_listener` get every block the cards play, all cards' rows together, with the rig's
    channel names (the :class:`~daqctl.sim_backend.simdaq.SimDaq` listener signature).
    """

    def __init__(self) -> None:
        self._cards: list[SimCard] = []
        #: Terminal (``/Dev1/ao/SampleClock``) or line (``RTSI0``) -> the signal on it.
        self._signals: dict[str, str] = {}
        self._listeners: list[Listener] = []
        self._lock = threading.RLock()
        self._master: SimCard | None = None

    @property
    def cards(self) -> tuple[SimCard, ...]:
        """Every card on the cable, in the order they joined."""
        return tuple(self._cards)

    def join(self, card: SimCard) -> None:
        """Connect ``card`` to the cable."""
        self._cards.append(card)

    def add_listener(self, listener: Listener) -> None:
        """Call ``listener`` with every sample-aligned block of all cards (the physics hooks in here)."""
        self._listeners.append(listener)

    # ---- what is on the cable ------------------------------------------------------------

    def publish(self, master: SimCard) -> None:
        """The master's task is configured: its sample clock and start trigger are on the cable."""
        with self._lock:
            self.withdraw(master)
            dev = master.role.device
            self._signals[f"/{dev}/ao/SampleClock"] = SAMPLE_CLOCK
            self._signals[f"/{dev}/ao/StartTrigger"] = START_TRIGGER
            for terminal, signal in (
                (master.role.export_sample_clock_to, SAMPLE_CLOCK),
                (master.role.export_start_trigger_to, START_TRIGGER),
            ):
                if terminal is not None:
                    self._signals[_line(terminal)] = signal
            self._master = master

    def withdraw(self, master: SimCard) -> None:
        """The master's task is gone (closed, configured again): its signals leave the cable."""
        with self._lock:
            dev = master.role.device
            for key in (f"/{dev}/ao/SampleClock", f"/{dev}/ao/StartTrigger"):
                self._signals.pop(key, None)
            for terminal in (master.role.export_sample_clock_to, master.role.export_start_trigger_to):
                if terminal is not None:
                    self._signals.pop(_line(terminal), None)
            if self._master is master:
                self._master = None

    def signal_at(self, terminal: str) -> str | None:
        """The signal a card reading ``terminal`` gets (``sample_clock``, ``start_trigger``), or ``None``.

        An RTSI line (``/Dev2/RTSI0``) carries whatever is exported to it, seen from any card on
        the cable; a card's own terminal (``/Dev1/ao/SampleClock``) only while its task is configured.
        """
        with self._lock:
            if terminal in self._signals:
                return self._signals[terminal]
            dev, _, name = terminal.lstrip("/").partition("/")
            if name.startswith("RTSI") and any(c.role.device == dev for c in self._cards):
                return self._signals.get(name)
            return None

    # ---- the master's start edge and clock -----------------------------------------------

    def start_edge(self, master: SimCard) -> None:
        """The master starts: every slave armed now, with both routes on the cable, starts on this edge."""
        with self._lock:
            if self._master is not master:
                return
            for card in self._cards:
                if card is master or not card.armed:
                    continue
                role = card.role
                clocked = (
                    role.sample_clock_source is not None and self.signal_at(role.sample_clock_source) == SAMPLE_CLOCK
                )
                triggered = (
                    role.start_trigger_source is not None and self.signal_at(role.start_trigger_source) == START_TRIGGER
                )
                if clocked and triggered:
                    card.triggered(master)

    def advance(self) -> None:
        """Advance the master's clock as far as it goes now; every card it clocks plays the same samples.

        Virtual time: as far as every clocked card has samples written (they are written one card
        after the other). Real time: as far as wall time has reached. The listeners then get one
        block of every card's rows for the samples the master's clock just played.
        """
        with self._lock:
            master = self._master
            if master is None or master.timing is None:
                return
            clocked = [c for c in self._cards if c is not master and c.clocked_by is master and c.running]
            start = master.played
            # a master whose clock stopped (done, aborted, a fault) ticks no slave any more
            if master.running:
                target = master.wall_target() if master.realtime else master.queued
                if not master.realtime:
                    for c in clocked:
                        target = min(target, c.start_index_or_zero + c.queued)
                before = {id(c): c.levels.copy() for c in self._cards}
                for c in self._cards:
                    c.capture = []
                try:
                    master.play_until(max(start, target))
                    tick = master.played
                    for c in clocked:
                        c.play_until(max(c.played, tick - c.start_index_or_zero))
                    captured = {id(c): c.capture or [] for c in self._cards}
                finally:
                    for c in self._cards:
                        c.capture = None
                self._hand_over(master, start, master.played, before, captured)

    def _hand_over(
        self,
        master: SimCard,
        start: int,
        end: int,
        before: dict[int, Volts],
        captured: dict[int, list[Volts]],
    ) -> None:
        n = end - start
        if n <= 0 or not self._listeners:
            return
        timing = master.timing
        assert timing is not None
        channels: list[str] = []
        rows: list[Volts] = []
        for c in self._cards:
            block = np.repeat(before[id(c)][:, None], n, axis=1)
            parts = captured[id(c)]
            if parts and c.timing is not None:
                played = np.concatenate(parts, axis=1)
                # this card's samples [played - len, played) are the master's [that + its start index)
                offset = c.played - played.shape[1] + c.start_index_or_zero - start
                lo, hi = max(0, offset), min(n, offset + played.shape[1])
                if hi > lo:
                    own = [c.capabilities.channels.index(ch) for ch in c.timing.channels]
                    block[own, lo:hi] = played[:, lo - offset : hi - offset]
                    block[:, hi:] = c.levels[:, None]
            used = c.used_rows()
            channels.extend(name for _, name in used)
            rows.append(block[[i for i, _ in used]])
        volts = np.ascontiguousarray(np.concatenate(rows, axis=0))
        t_start = master.generation_t0 + start / timing.sample_rate_hz
        names = tuple(channels)
        for listener in self._listeners:
            listener(t_start, timing.sample_rate_hz, names, volts)


class SimCard(SimDaq):
    """One simulated PCI-6733 of a rig of several, playing its :class:`CardRole` on an :class:`RtsiBus`.

    Args:
        role: The card's part (its channels, where its clock and start come from).
        bus: The cable every card of the rig is on.
        capabilities: The card (default: a PCI-6733, ``ao0``…``ao7``).
        speed, record, max_record_samples: As :class:`SimDaq`.
    """

    def __init__(
        self,
        role: CardRole,
        bus: RtsiBus,
        capabilities: Capabilities | None = None,
        *,
        speed: float = math.inf,
        record: bool = True,
        max_record_samples: int = 2_000_000,
    ) -> None:
        super().__init__(
            capabilities or pci6733_capabilities(), speed=speed, record=record, max_record_samples=max_record_samples
        )
        self.role = role
        self._bus = bus
        self._rig_name = dict(zip(role.channels, role.rig_channels, strict=True))
        #: Armed: started, waiting for the master's start edge (a slave).
        self.armed = False
        #: The master whose clock plays this card (a triggered slave), else ``None``.
        self.clocked_by: SimCard | None = None
        self._start_index: int | None = None
        self._first_driven: int | None = None
        #: Parts played during one :meth:`RtsiBus.advance` (the bus collects them for the physics).
        self.capture: list[Volts] | None = None
        bus.join(self)

    # ---- what the bus reads --------------------------------------------------------------

    @property
    def device(self) -> str:
        """The card's DAQmx device name."""
        return self.role.device

    @property
    def running(self) -> bool:
        """Whether the card's sample clock runs (a slave: it was started on the master's edge)."""
        return self._running

    @property
    def played(self) -> int:
        """Samples per channel this card played in this generation."""
        return self._played

    @property
    def queued(self) -> int:
        """Samples per channel written in this generation."""
        return self._queued

    @property
    def levels(self) -> Volts:
        """What each channel holds now, in the card's channel order."""
        return self._levels

    @property
    def generation_t0(self) -> float:
        """Clock time of this generation's first sample."""
        return self._t0

    @property
    def start_index_or_zero(self) -> int:
        """The master's sample index of this card's first sample (0 before it started)."""
        return self._start_index or 0

    def used_rows(self) -> list[tuple[int, str]]:
        """Each channel of the card the rig uses: its row in :attr:`levels` and the rig's name of it."""
        return [(i, self._rig_name[ch]) for i, ch in enumerate(self._caps.channels) if ch in self._rig_name]

    def start_sample(self) -> int | None:
        """Sample index on the master's clock of this card's first sample in this generation (``None``: not started)."""
        return self._start_index

    def first_driven_sample(self) -> int | None:
        """Sample index on the master's clock of the first sample this card played off 0 V (``None``: none yet).

        What the card itself played, not what was planned: two cards commanded at one instant show
        the same index here only if they really started together.
        """
        return self._first_driven

    def wall_target(self) -> int:
        """Real time: the sample index the card's sample clock has reached."""
        return self._played_wall_target()

    def play_until(self, target: int) -> None:
        """Play up to sample ``target`` (the bus's clock tick)."""
        self._play_until(target)

    def triggered(self, master: SimCard) -> None:
        """The master's start edge reached this armed slave: it starts on the master's clock, at its sample index."""
        self.armed = False
        self.clocked_by = master
        self._start_index = master.played
        rate = master.timing.sample_rate_hz if master.timing is not None else 1.0
        self._begin(master.generation_t0 + master.played / rate, master._start_wall)

    # ---- hooks ---------------------------------------------------------------------------

    def _configure(self, timing: Timing) -> float:
        rate = super()._configure(timing)
        self._reset_start()
        if self.role.is_master:
            self._bus.publish(self)  # on the cable while this task is configured
        return rate

    def _abort(self) -> None:
        self.armed = False  # an aborted task waits for no trigger
        super()._abort()

    def _close(self) -> None:
        super()._close()
        self._reset_start()
        if self.role.is_master:
            self._bus.withdraw(self)

    def _reset_start(self) -> None:
        self.armed = False
        self.clocked_by = None
        self._start_index = None
        self._first_driven = None

    def _start(self) -> None:
        self._held_start()
        self._check_lost()
        if not self.role.is_master:
            self.armed = True  # waits for the master's start trigger; its clock does not run yet
            return
        self._start_index = 0
        self._begin(self.clock_s(), time.monotonic())
        self._bus.start_edge(self)
        if not self.realtime:
            self._advance_clock()
            self._raise_pending()

    def _write(self, block: Volts) -> None:
        timing = self._timing
        assert timing is not None
        if timing.streamed and self.armed and self._queued + block.shape[1] > STREAM_BUFFER_SAMPLES:
            self._wait_for_space(block.shape[1])
        super()._write(block)

    def _wait_for_space(self, n: int) -> None:
        """A slave armed for a trigger that has not come plays nothing: its buffer fills, and a write then
        waits for space as DAQmx's does (its write timeout, then ``-200292``); in virtual time it fails at once.
        """
        deadline = time.monotonic() + WRITE_TIMEOUT_S
        while self.realtime and self.armed and time.monotonic() < deadline:
            if self._abort_event.wait(0.005):
                return  # the writer learns of the abort from the write itself
        if self.armed:
            raise DaqTimeout(
                f"{self.device}: {_WRITE_TIMEOUT_TEXT} Its buffer of {STREAM_BUFFER_SAMPLES} samples per channel is "
                f"full and nothing was generated: it is still waiting for the master's start trigger "
                f"({n} more samples)",
                code="daq.timeout",
                daqmx_code=WRITE_TIMEOUT_CODE,
            )

    def _advance_clock(self) -> None:
        self._bus.advance()

    def _played_wall_target(self) -> int:
        master = self.clocked_by
        if self.role.is_master:
            return super()._played_wall_target()
        if master is None:
            return 0  # never started: its clock never ticked
        return min(self._queued, master.played - self.start_index_or_zero)

    def _wait(self, timeout_s: float) -> None:
        timing = self._timing
        assert timing is not None
        if not self.realtime:
            self._raise_pending()
            self._advance_clock()
            self._raise_pending()
            if self._played < timing.samples_per_channel and self._queued >= timing.samples_per_channel:
                # Virtual time: nothing more can clock this card; its wait runs out on the device clock.
                self._virtual_s = max(self._virtual_s, self.clock_s()) + timeout_s
                raise self._timeout(timeout_s)
        try:
            super()._wait(timeout_s)
        except DaqTimeout as e:
            if not e.message.startswith("generation not done"):
                raise  # an injected stall says so itself
            raise self._timeout(timeout_s) from e

    def _timeout(self, timeout_s: float) -> DaqTimeout:
        timing = self._timing
        assert timing is not None
        why = ""
        if not self.role.is_master and self._start_index is None:
            why = " (never started: the master's start trigger did not reach it" + self._route_problem() + ")"
        return DaqTimeout(
            f"{self.device}: {_WAIT_TIMEOUT_TEXT} {self._played}/{timing.samples_per_channel} samples generated "
            f"after {timeout_s:.3f} s{why}",
            code="daq.timeout",
            daqmx_code=WAIT_TIMEOUT_CODE,
        )

    def _route_problem(self) -> str:
        role = self.role
        missing = [
            f"no {signal.replace('_', ' ')} on {terminal}"
            for terminal, signal in (
                (role.sample_clock_source, SAMPLE_CLOCK),
                (role.start_trigger_source, START_TRIGGER),
            )
            if terminal is not None and self._bus.signal_at(terminal) != signal
        ]
        return ": " + ", ".join(missing) if missing else ", armed after the master started"

    def _incomplete_reason(self) -> str:
        if not self.role.is_master and self._start_index is None:
            return "it never started (the master's start trigger did not reach it)"
        return super()._incomplete_reason()

    def _emit(self, part: Volts) -> None:
        if self._first_driven is None and part.size:
            driven = np.flatnonzero(np.any(part != 0.0, axis=0))
            if driven.size:
                # (_played: this part's first sample in the generation, before the base counts it)
                self._first_driven = self.start_index_or_zero + self._played + int(driven[0])
        super()._emit(part)
        if self.capture is not None:
            self.capture.append(part)


def _line(terminal: str) -> str:
    """``/Dev1/RTSI0`` -> ``RTSI0``: an RTSI line is one wire of the cable, whichever card names it."""
    return terminal.rstrip("/").rsplit("/", 1)[-1]

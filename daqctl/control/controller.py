"""The rig controller: the one owner of a driver, its interlocks and the MPM corner state.

The CLI plays through it, and the service's scheduler calls it from its single
hardware thread. It compiles with the tracked corners, checks the interlocks
against the current thermal state right before playing, plays, commits the
thermal state, and keeps the corners. Cancel and e-stop may come from any
thread.

The e-stop is fail-safe: it latches first (memory, no hardware call), then aborts and
zeros on a thread of its own, so the caller never waits for the DAQ thread, a lock it
holds or a hardware call that hangs; :attr:`RigController.outputs` says what the
outputs are known to be (``zero``, ``unknown``, ``driven``). A device lost, a converter
fault or a zero that fails latches the e-stop too, and a reset is refused until a zero
has succeeded.

On a real card the controller carries the card's own state (:class:`CardState`: the coils'
heat, the e-stop latch, the MPMs' corners, beside the card's lock) from one owner to the
next: :meth:`RigController.attach_card` reads it after the open, and every sequence marks
the corners unknown before its first sample and known again when it ends.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import re
import sqlite3
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any, Protocol

from daqctl.control.player import Outputs, OutputState, PlayResult, StartGate, play, zero_outputs
from daqctl.drivers.base import AnalogOutput
from daqctl.drivers.card_state import CardState
from daqctl.errors import (
    ConverterFault,
    DaqctlError,
    DaqError,
    DeviceLost,
    InterlockTripped,
    OutputsUnknown,
    Problem,
    SequenceError,
)
from daqctl.models import PlateMotion, SequenceSummary
from daqctl.rig.config import TRACKED_CORNER_RE, UNKNOWN_SIDE, Rig, known_corner
from daqctl.safety.heat import CardHeatStore, HeatStore, at_budget, decode, device_shift, encode, stored_rig
from daqctl.safety.interlocks import CheckedSequence, HeatState, Interlocks
from daqctl.sequences.compiler import CompiledSequence, compile_sequence
from daqctl.sequences.document import AnyItem, Sequence, WaitItem

log = logging.getLogger(__name__)

#: Added to a sequence's duration for the heat bound saved before it plays: the longest the
#: writes before its first sample may take (the bound is tightened once it starts), s.
START_SLACK_S = 60.0
#: How long a write of the card's state file may wait for another writer off the play path, s.
CARD_WRITE_TIMEOUT_S = 0.5

#: The machine's monotonic clock, one for every process of this boot (the heat's cooling basis).
_monotonic = time.monotonic

#: How long the save before a play (and the close) waits for the heat writer's earlier saves, s.
HEAT_DRAIN_S = 15.0


class DeadMan(Protocol):
    """The dead-man watchdog of a real card (:class:`daqctl.watchdog.Watchdog`)."""

    #: Called (with why) when the watchdog is found gone; the controller aborts what plays then.
    on_down: Callable[[str], None] | None

    def arm(self, driver: Any) -> None:
        """Guard the open ``driver``'s card: zero it if this process dies."""
        ...

    def disarm(self) -> None:
        """The outputs are confirmed at 0 V and the card given back."""
        ...

    def require_live(self) -> None:
        """Raise (``watchdog.down``) unless a live, armed watchdog answers now."""
        ...

    def status(self) -> dict[str, Any]:
        """``state``, ``pid``, ``detail``, without blocking."""
        ...

    def close(self) -> None:
        """Close our end (an armed watchdog then zeros the card)."""
        ...


class HeatWriter:
    """Stores the coils' heat on a thread of its own: the DAQ thread never waits on the disk.

    Why: the save right after ``start()`` (the crash bound of the sequence now playing) used to
    run on the DAQ thread with only the prefilled chunks (about 1.3 s of samples) on the card;
    the journal's fsync or its busy timeout (another writer holding it for seconds) then
    starved the stream and the card underflowed, holding a pulse's current. Saves submitted
    here are applied one by one in the order given (a couple per sequence: the queue stays short,
    as the save before each play drains it); :meth:`drain` waits, bounded, until every submitted
    save is done, so a later synchronous save cannot be overwritten by an older one.
    """

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._pending: collections.deque[Callable[[], None]] = collections.deque()
        self._busy = False
        self._thread: threading.Thread | None = None

    def submit(self, save: Callable[[], None]) -> None:
        """Run ``save`` on the writer's thread, after those submitted before it; returns at once."""
        with self._cond:
            self._pending.append(save)
            if self._thread is None:
                self._thread = threading.Thread(target=self._loop, name="daqctl-heat-writer", daemon=True)
                self._thread.start()
            self._cond.notify_all()

    def _loop(self) -> None:
        while True:
            with self._cond:
                while not self._pending:
                    self._cond.wait()
                save = self._pending.popleft()
                self._busy = True
            try:
                save()
            except Exception:
                log.exception("could not store the coils' heat", extra={"event": "heat.store_failed"})
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()

    def drain(self, timeout_s: float) -> bool:
        """Wait until every submitted save is done; ``False`` if one is still running after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._pending or self._busy:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
        return True


class Plant(Protocol):
    """What the controller reads from a simulated plant (the physics of array and plate)."""

    def plate_pose(self) -> tuple[float, float, float]:
        """True plate pose: x, y (µm) and turn about z (mrad) since it started, in one read."""
        ...

    def corners(self) -> dict[str, str]:
        """Each simulated MPM's corner."""
        ...


PlateReporter = Callable[[CompiledSequence, float], dict[str, Any]]


@dataclass(frozen=True)
class EStopOutcome:
    """What an e-stop achieved within the time it may take.

    Attributes:
        outputs: ``zero`` when the abort and the 0 V write succeeded in time; ``unknown`` when
            the zero failed, is still running (a hung hardware call) or a start was in flight.
        zeroed_s: Seconds from the call to the confirmed 0 V (``None`` unless ``zero``).
        zero_error: Why the outputs are not known to be zero, if they are not.
    """

    outputs: Outputs
    zeroed_s: float | None
    zero_error: str | None = None


class RigController:
    """Compile, check, play; one sequence at a time; e-stop and cancel from anywhere.

    Args:
        rig: The setup.
        driver: The backend (already chosen by a factory in :mod:`daqctl.backends`).
        plant: The simulated plant, when the backend is the simulator.
        plate_reporter: Computes a run's plate motion from the plant (simulator only).
        speed: Device seconds per wall second of the backend (wait timeouts).
        card: The card's state file, on a real card (``None``: the simulator, whose card
            lives and dies with the process). Read by :meth:`attach_card`.
    """

    def __init__(
        self,
        rig: Rig,
        driver: AnalogOutput,
        *,
        plant: Plant | None = None,
        plate_reporter: PlateReporter | None = None,
        speed: float = 1.0,
        card: CardState | None = None,
    ) -> None:
        self.rig = rig
        self.card = card
        self.driver = driver
        self.plant = plant
        self.plate_reporter = plate_reporter
        self.speed = speed
        self.interlocks = Interlocks(rig)
        self.corners: dict[str, str] = rig.initial_corners()
        self._play_lock = threading.Lock()
        self._gate: StartGate | None = None
        self._running: CompiledSequence | None = None
        self._outputs = OutputState()
        self._zero_lock = threading.Lock()
        self._zeroing: Future[bool] | None = None
        self.pulses_played = 0
        self.last_estop_to_zero_s: float | None = None
        self._heat_store: HeatStore | None = None
        self._heat_writer = HeatWriter()
        #: The dead-man watchdog of a real card (``None``: the simulator, which dies with this process).
        self.watchdog: DeadMan | None = None
        self._watchdog_lost: str | None = None
        #: The card whose state this controller keeps up to date (set by :meth:`attach_card`).
        self._card: CardState | None = None

    @property
    def outputs(self) -> Outputs:
        """What the outputs are known to be: ``zero``, ``unknown`` or ``driven``."""
        return self._outputs.state

    def on_outputs_change(self, listener: Callable[[Outputs], None] | None) -> None:
        """Call ``listener`` with the new state after each change (on the thread that made it)."""
        self._outputs.on_change = listener

    # ---- corners ----------------------------------------------------------------------------

    def mark_corners_unknown(self) -> None:
        """Forget where the MPMs rest (after a crash: they may have moved since the corners were stored).

        Only the sides a wired coil can change become unknown; along an axis without one an MPM
        never leaves the side the rig declares. A step is refused until a ``home`` item (or the
        sequence's ``initial_corners``) makes them known again.
        """
        wired = {c.name for c in self.rig.coils if c.channel is not None}
        out = {}
        for a, corner in self.corners.items():
            x = UNKNOWN_SIDE if f"{a}.x" in wired else corner[1]
            y = UNKNOWN_SIDE if f"{a}.y" in wired else corner[3]
            out[a] = f"x{x}y{y}"
        self.corners = out
        self._write_card_corners(None, required=False)

    def restore_corners(self, corners: dict[str, str]) -> bool:
        """Take stored corners (unknown sides included) if they are this rig's; returns whether they were."""
        if set(corners) != set(self.corners) or not all(
            isinstance(c, str) and TRACKED_CORNER_RE.match(c) for c in corners.values()
        ):
            return False
        self.corners = dict(corners)
        return True

    # ---- heat that outlives the process ---------------------------------------------------

    def attach_heat_store(self, store: HeatStore, *, outputs_held: bool = False) -> None:
        """Restore the coils' heat from ``store``, cooled by the time since it was saved, and keep it there.

        From now on the state is saved before every sequence plays (with the bounds a crash
        during it leaves, see :class:`~daqctl.safety.interlocks.PlayingHeat`) and again when it ends.
        A stored document that cannot be read is taken as every coil at its full budget.

        ``outputs_held``: the card outlives this process and held its last sample after a
        crash, until the 0 V that :attr:`card` recorded last (a watchdog's) or until now
        (see :meth:`~daqctl.safety.interlocks.Interlocks.restore`).
        """
        document = store.load()
        now_s = self.driver.clock_s()
        wall_s = time.time()
        mono_s = _monotonic()
        if document is not None:
            held_until: float | None = None
            try:
                heat = decode(document, self.rig)
                shift = device_shift(document, now_s, wall_s=wall_s, mono_s=mono_s)
                heat = heat.shifted(shift)
                rig = stored_rig(document)
                if rig != self.rig.name:
                    log.warning(
                        "stored heat is rig %s's, not %s's: every coil taken at the hottest coil it names",
                        rig,
                        self.rig.name,
                        extra={"event": "heat.other_rig", "stored_rig": rig},
                    )
                if outputs_held and heat.playing is not None:
                    held_until = self._zeroed_at(heat.playing.start_s, now_s, now_s - wall_s, shift)
            except ValueError as e:
                log.error(
                    "stored heat unreadable (%s): every coil taken at its full I²t budget",
                    e,
                    extra={"event": "heat.unreadable"},
                )
                heat = at_budget(self.rig, now_s)
            self.interlocks.restore(heat, now_s, held_until_s=held_until)
            log.info(
                "coils' heat restored",
                extra={"event": "heat.restored", "i2t_headroom": self.interlocks.headroom(now_s)},
            )
        self._heat_store = store

    def _zeroed_at(self, start_s: float, now_s: float, wall_to_device: float, saved_to_device: float) -> float:
        """When (device time) the outputs were last recorded at 0 V after ``start_s``; ``now_s`` if not since.

        The record is on the wall clock: it is put on the device clock both as the clock runs
        now and as it ran at the save, and the later of the two is taken (the longer hold).
        """
        zero = self.card.last_zeroed() if self.card is not None else None
        if zero is None:
            return now_s
        at = max(zero[0] + wall_to_device, zero[0] + saved_to_device)
        return min(at, now_s) if at >= start_s else now_s

    def attach_card(self) -> None:
        """Start from the card's own state: its coils' heat, its e-stop latch, its MPMs' corners.

        Called by :meth:`open` once the card is open (this process owns it, and the open wrote
        0 V). A latch another owner left (the service's e-stop, a fault) latches here too:
        every sequence is refused until it is reset. Corners never recorded are the rig's
        declared ones; recorded unknown (a sequence was playing when its owner died, or ended
        in an error), or another rig's, they are unknown here too, and a step waits for a
        ``home``.

        Raises:
            DaqctlError: the card's state file cannot be read (``card.state``); nothing was played.
        """
        card = self.card
        if card is None:
            raise DaqctlError("this controller drives no card with a state of its own", code="card.state")
        try:
            reason = card.estop_reason()
            recorded = card.corners_recorded()
            corners = card.corners()
            store = CardHeatStore(card)
            self.attach_heat_store(store, outputs_held=True)
        except sqlite3.Error as e:
            raise DaqctlError(
                f"cannot read the card's state file {card.path} ({e}); nothing was played", code="card.state"
            ) from e
        self._card = card
        if reason is not None:
            self.interlocks.latch_estop(reason)
            log.warning("the card's e-stop is latched: %s", reason, extra={"event": "card.estop_latched"})
        if recorded and (corners is None or not self.restore_corners(corners)):
            log.warning(
                "the MPMs' corners on card %s are not known: a step waits for a home",
                card.key,
                extra={"event": "card.corners_unknown"},
            )
            self.mark_corners_unknown()

    def attach_state(self, fallback: HeatStore) -> None:
        """The card's own state on a real card (:meth:`open` read it already); else the heat in ``fallback``."""
        if self.card is None:
            self.attach_heat_store(fallback)
        elif self._card is None:
            self.attach_card()

    def _write_card_corners(self, corners: dict[str, str] | None, *, required: bool) -> None:
        """Record the corners (``None``: unknown) in the card's state file, once :meth:`attach_card` ran."""
        card = self._card
        if card is None:
            return
        try:
            card.set_corners(corners, timeout_s=2.0 if required else CARD_WRITE_TIMEOUT_S)
        except sqlite3.Error as e:
            if required:
                raise DaqctlError(
                    f"cannot mark the MPMs' corners unknown on the card before playing ({e}); nothing was played",
                    code="card.state",
                ) from e
            log.exception("could not record the MPMs' corners on the card", extra={"event": "card.store_failed"})

    def _save_heat(self, heat: HeatState, *, required: bool) -> None:
        """Store ``heat`` (device time) on the wall clock.

        ``required`` (before a play): here and now, after the writer's earlier saves, and a
        failure refuses the play. Otherwise the document is made now and stored by the
        :class:`HeatWriter`: whoever calls this (the DAQ thread, mid-stream) never waits on the disk.
        """
        store = self._heat_store
        if store is None:
            return
        wall_s = time.time()
        document = encode(heat.shifted(wall_s - self.driver.clock_s()), self.rig, wall_s, monotonic_s=_monotonic())
        if not required:
            self._heat_writer.submit(lambda: store.save(document))
            return
        try:
            if not self._heat_writer.drain(HEAT_DRAIN_S):
                raise TimeoutError(f"an earlier save still waits on the disk after {HEAT_DRAIN_S:g} s")
            store.save(document)
        except Exception as e:
            raise DaqctlError(
                f"cannot store the coils' heat before playing ({e}); nothing was played", code="heat.store"
            ) from e

    # ---- lifecycle --------------------------------------------------------------------

    def attach_watchdog(self, watchdog: DeadMan) -> None:
        """Guard the card with ``watchdog``: armed on open, disarmed on a clean close, asked before every play.

        If it dies while a sequence plays, that sequence is aborted (0 V) and fails with
        ``watchdog.down``: nothing plays that a death of this process would leave on.
        """
        self.watchdog = watchdog
        watchdog.on_down = self._on_watchdog_down

    def _on_watchdog_down(self, why: str) -> None:
        """The watchdog is gone (its reader thread): abort the sequence playing, if any."""
        gate = self._gate
        if gate is None:
            return
        self._watchdog_lost = why
        log.error("the dead-man watchdog is gone (%s): aborting the running sequence, 0 V", why)
        gate.abort(self.driver)

    def watchdog_status(self) -> dict[str, Any] | None:
        """The watchdog's state (``None`` without one), without blocking."""
        return self.watchdog.status() if self.watchdog is not None else None

    def open(self) -> None:
        """Open the driver (it writes 0 V to every channel first); on a real card, start from its state,
        then arm the watchdog.

        Every owner of a real card (the service, each CLI run, a scan) starts from the card's
        own heat, e-stop latch and corners (:meth:`attach_card`), with no flag to forget. A
        watchdog that cannot be armed does not fail the open (the e-stop must work either way);
        every play is refused until one is (:meth:`run`).
        """
        try:
            self.driver.open()
        except BaseException:
            self._outputs.zeroed(False)
            if self.watchdog is not None:
                self.watchdog.close()  # never armed: it exits
            raise
        self._outputs.zeroed(True)
        if self.card is not None and self._card is None:
            try:
                self.attach_card()
            except BaseException:
                self.close()
                raise
        if self.watchdog is not None:
            try:
                self.watchdog.arm(self.driver)
            except DaqctlError as e:
                log.error("the dead-man watchdog is not armed (%s): every play is refused", e)

    def close(self) -> None:
        """Abort anything running and close the driver (0 V on every channel), then release the watchdog.

        It is disarmed only after a close that succeeded; after one that failed, closing its
        pipe leaves it armed, and it tries the zero itself.
        """
        gate = self._gate
        if gate is not None:
            gate.abort(self.driver)
        try:
            self.driver.close()
        except BaseException:
            self._outputs.zeroed(False)
            if self.watchdog is not None:
                self.watchdog.close()
            raise
        finally:
            self._heat_writer.drain(HEAT_DRAIN_S)
        self._outputs.zeroed(True)
        if self.watchdog is not None:
            try:
                self.watchdog.disarm()
            except DaqctlError as e:
                log.warning("could not disarm the watchdog (%s); the card is at 0 V and given back", e)
            self.watchdog.close()

    def __enter__(self) -> RigController:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- compile / check ---------------------------------------------------------------

    def compile(self, sequence: Sequence) -> CompiledSequence:
        """Compile against the tracked corners (raises SequenceError)."""
        return compile_sequence(self.rig, sequence, self.corners)

    def check(self, sequence: Sequence, *, validation_only: bool = False) -> CheckedSequence:
        """Compile and check every interlock from the present thermal state; nothing is played.

        ``validation_only``: check even while the e-stop is latched; the result cannot be played.
        """
        try:
            compiled = self.compile(sequence)
        except SequenceError as e:
            # the items that compile are judged too, so the answer lists every problem at once
            bad = _items_of(e.problems)
            if not bad or len(bad) == len(sequence.items):
                raise
            items: list[AnyItem | None] = [None if i in bad else it for i, it in enumerate(sequence.items)]
            raise self.every_problem(e, sequence, items) from None
        return self.interlocks.check(compiled, self.driver.clock_s(), validation_only=validation_only)

    def every_problem(self, error: DaqctlError, top: Sequence, items: list[AnyItem | None]) -> DaqctlError:
        """``error`` with every problem the rig's checks find in the items that read and compile.

        Why: a refusal that names one stage's problems at a time (the schema's, then the
        compiler's, then the interlocks') makes a lab user fix, resubmit and learn the next one.
        Each item that is ``None`` (it does not read, or does not compile) is left out *in its
        place* (a one-sample wait, so every other item keeps its index), and the rest is compiled
        and checked (validation only: nothing is played, the refusal stands). Of what that finds,
        only what the left-out items cannot change is kept: what an item asks for alone (a
        current over a limit, a coil unknown, a pulse too long when no left-out item touches it),
        and the heat (I²t, duty) and corners before the first left-out item; the message says
        from which item the heat is judged once every item reads.

        Args:
            error: The refusal so far (schema or compile problems), kept first.
            top: The document's own fields (``pulse_ms``, ``settle_ms``, ``initial_corners``).
            items: Each item, ``None`` where it is left out.
        """
        left_out = {i for i, it in enumerate(items) if it is None}
        if not left_out or not error.problems or any(_item_of(p) is None for p in error.problems):
            return error  # a problem outside the items (the body, the document's own fields): it stands alone
        problems = list(error.problems)
        seen = {(p.loc, p.message) for p in problems}
        first = min(left_out)
        # A one-sample gap: a left-out item adds no current, so it can hide a problem, never make one.
        gap = WaitItem(type="wait", ms=1000.0 / self.rig.daq.sample_rate_hz)
        found: list[Problem] = []
        for _attempt in range(2):  # once more if some items do not compile either
            doc = top.model_copy(update={"items": [gap if i in left_out else it for i, it in enumerate(items)]})
            try:
                compiled = compile_sequence(self.rig, doc, self.corners)
            except SequenceError as e:
                found += e.problems
                more = _items_of(e.problems) - left_out
                if not more or any(_item_of(p) is None for p in e.problems):
                    break
                left_out |= more
                continue
            try:
                self.interlocks.check(compiled, self.driver.clock_s(), validation_only=True)
            except InterlockTripped as e:
                found += e.problems
            break
        near = {j for i in left_out for j in (i - 1, i + 1)}
        for p in found:
            i = _item_of(p)
            if i is None or (p.loc, p.message) in seen:
                continue
            if p.kind in ("i2t", "duty", "corners") and i >= first:
                continue  # heat and corners after a left-out item depend on what it would have done
            if p.kind in ("width", "duty") and i in near:
                continue  # a pulse beside a left-out item may join (or be cut by) what it played
            seen.add((p.loc, p.message))
            if i > first:  # its time is shifted by the left-out items' own: the item alone is said
                p = dataclasses.replace(p, message=_SINCE_START.sub(r"\1", p.message))
            problems.append(p)
        n = len(problems)
        message = (
            f"{error.message.split(' (')[0]} ({n} problem(s)); the coils' heat (I²t, duty) from item {first + 1} on "
            "is judged once every item reads"
        )
        return type(error)(message, problems, code=error.code)

    def summarize(
        self,
        checked: CheckedSequence,
        *,
        outcome: str | None = None,
        plate: dict[str, Any] | None = None,
        estop_latched: bool | None = None,
    ) -> SequenceSummary:
        """The summary of a checked (or played) sequence."""
        s = checked.compiled.summary
        return SequenceSummary(
            duration_s=s.duration_s,
            samples_per_channel=s.samples_per_channel,
            sample_rate_hz=s.sample_rate_hz,
            pulse_count=s.pulse_count,
            ramp_count=s.ramp_count,
            step_count=s.step_count,
            channels=list(s.channels),
            peak_current_a=s.peak_current_a,
            i2t_headroom={k: round(v, 6) for k, v in checked.i2t_headroom.items()},
            duty_peak={k: round(v, 6) for k, v in checked.duty_peak.items()},
            initial_corners=_public(s.initial_corners),
            final_corners=_public(s.final_corners if outcome in (None, "completed") else self.corners),
            outcome=outcome,
            plate=PlateMotion.model_validate(plate) if plate is not None else None,
            simulated_corners=self.plant.corners() if self.plant is not None else None,
            estop_latched=estop_latched,
        )

    def validate(self, sequence: Sequence) -> SequenceSummary:
        """Compile + interlocks, nothing played: the summary, or raise with every problem located.

        Works while the e-stop is latched (a pre-check during a stop); a job of it would be held
        until the e-stop is reset, and :meth:`run` checks again with the latch.
        """
        checked = self.check(sequence, validation_only=True)
        return self.summarize(checked, estop_latched=self.interlocks.estop_latched)

    # ---- play ---------------------------------------------------------------------------

    def run(self, sequence: Sequence, *, on_start: Callable[[float], None] | None = None) -> SequenceSummary:
        """Check and play one sequence; block until done or aborted.

        Raises:
            SequenceError, InterlockTripped, EStopLatched: refused; nothing was played.
            DaqError: the backend failed; every channel is at 0 V.
        """
        with self._play_lock:
            # The gate exists before the compile: a cancel or e-stop that arrives while the
            # sequence is still being compiled and checked stops it before it starts.
            gate = StartGate(self._outputs)
            self._gate = gate
            try:
                if self.watchdog is not None:
                    self.watchdog.require_live()  # nothing plays that a death of this process would leave on
                self._watchdog_lost = None
                checked = self.check(sequence)
            except BaseException:
                self._gate = None
                raise
            self._running = checked.compiled
            try:
                # Before any sample: a crash while it plays must not forget what it may have added.
                soon = self.interlocks.heat_while_playing(checked, self.driver.clock_s(), slack_s=START_SLACK_S)
                # The MPMs move as it plays: a crash during it leaves their corners unknown.
                self._write_card_corners(None, required=True)
                self._save_heat(soon, required=True)
            except BaseException:
                self._gate = None
                self._running = None
                raise

            def started(t0_s: float) -> None:
                self._save_heat(self.interlocks.heat_while_playing(checked, t0_s), required=False)
                if on_start is not None:
                    on_start(t0_s)

            result: PlayResult | None = None
            t_fail = self.driver.clock_s()
            try:
                if self.interlocks.estop_latched:
                    self.interlocks.require_clear()
                result = play(self.driver, checked, on_start=started, speed=self.speed, gate=gate)
            except BaseException as e:
                self._latch_on_fault(e)
                raise
            finally:
                self._gate = None
                self._running = None
                if result is None:  # an error: heating counted as if it all played
                    # (the card's file keeps the corners unknown: after an error, no count is trusted there)
                    self.interlocks.commit(checked, t_fail, self.driver.clock_s(), completed=False)
                    self._save_heat(self.interlocks.heat(), required=False)
                    self._follow_played(checked.compiled, None)
            completed = result.outcome == "completed"
            self.interlocks.commit(checked, result.start_s, result.end_s, completed=completed)
            self._save_heat(self.interlocks.heat(), required=False)
            self._follow_played(checked.compiled, checked.compiled.samples_per_channel if completed else None)
            self._write_card_corners(self.corners, required=False)
            if not completed and self._watchdog_lost is not None:
                raise DaqError(
                    f"aborted: the dead-man watchdog died while this sequence played ({self._watchdog_lost}); "
                    "outputs zeroed. Nothing is played until one guards the card again",
                    code="watchdog.down",
                )
            plate = None
            if self.plate_reporter is not None:
                plate = self.plate_reporter(checked.compiled, result.start_s)
            return self.summarize(checked, outcome=result.outcome, plate=plate)

    def _follow_played(self, compiled: CompiledSequence, played: int | None) -> None:
        """Corners and pulses played from what the card generated (its own count unless ``played`` is known).

        After an abort or a failure the driver's count is read, not assumed: a step cut short
        leaves the sides it would change unknown, and a count the card cannot give leaves every
        side the sequence could change unknown (and adds no pulses: none is known to have played).
        """
        if played is None:
            played = self.driver.generated_count()
            if played is None:
                log.warning("the card could not say what played: the corners the sequence moves are unknown")
        self.corners = compiled.corners_after(played)
        if played is not None:
            self.pulses_played += compiled.pulses_in(played)

    def cancel(self) -> bool:
        """Abort the running sequence, if any (0 V on every channel). Returns whether one ran."""
        gate = self._gate
        if gate is None:
            return False
        gate.abort(self.driver)
        return True

    # ---- e-stop -------------------------------------------------------------------------

    def latch_estop(self, reason: str) -> None:
        """Latch the e-stop and forbid the running sequence to start; no hardware call, never waits.

        From here on no sequence can start (the interlocks refuse it and the start gate of the
        one being prepared is closed); the outputs still need :meth:`request_zero`.
        """
        self.interlocks.latch_estop(reason)
        gate = self._gate
        if gate is not None:
            gate.stop()

    def request_zero(self) -> Future[bool]:
        """Abort and write 0 V on a thread of its own; the future says whether the 0 V write succeeded.

        A zero already under way is shared rather than queued behind: a hung hardware call
        holds one thread, not every e-stop after it. The thread is a daemon, so a call that
        never returns cannot keep the process from exiting.
        """
        with self._zero_lock:
            fut = self._zeroing
            if fut is not None and not fut.done():
                return fut
            fut = Future()
            fut.set_running_or_notify_cancel()
            self._zeroing = fut
            self._outputs.failed()  # "unknown" from the request until the zero says otherwise
        threading.Thread(target=self._zero_into, args=(fut,), name="daqctl-estop-zero", daemon=True).start()
        return fut

    def _zero_into(self, fut: Future[bool]) -> None:
        try:
            gate = self._gate
            ok = gate.abort(self.driver) if gate is not None else zero_outputs(self.driver, self._outputs)
        except BaseException as e:  # zero_outputs does not raise for the hardware; anything else is reported
            self._outputs.failed()
            fut.set_exception(e)
            return
        fut.set_result(ok)

    def estop(self, reason: str = "e-stop", *, wait_s: float = 0.5) -> EStopOutcome:
        """Latch the emergency stop, then abort and zero, waiting at most ``wait_s`` for the hardware.

        Returns:
            What the outputs are known to be when this returns; ``unknown`` while the zero is
            still running (it goes on, and :attr:`outputs` follows it) or after it failed.
        """
        t0 = time.perf_counter()
        self.latch_estop(reason)
        return self.await_zero(self.request_zero(), t0, wait_s=wait_s)

    def await_zero(self, fut: Future[bool], t0: float, *, wait_s: float) -> EStopOutcome:
        """Wait at most ``wait_s`` for a zero started at ``t0`` (perf_counter) and say what it achieved."""
        try:
            fut.result(timeout=wait_s)
        except TimeoutError:
            pass
        except Exception:  # reported by zero_outcome
            log.debug("zero raised", exc_info=True)
        return self.zero_outcome(fut, t0, wait_s=wait_s)

    def zero_outcome(self, fut: Future[bool], t0: float, *, wait_s: float) -> EStopOutcome:
        """What a zero started at ``t0`` (perf_counter) achieved, done or not after ``wait_s``."""
        if not fut.done():
            log.error("e-stop: the zero did not return within %.3f s: outputs unknown", wait_s)
            return EStopOutcome("unknown", None, f"the abort/zero did not return within {wait_s:g} s")
        err = fut.exception()
        if err is not None:
            return EStopOutcome("unknown", None, f"{type(err).__name__}: {err}")
        wrote = fut.result()
        state = self.outputs
        if wrote and state == "zero":
            dt = time.perf_counter() - t0
            self.last_estop_to_zero_s = dt
            log.warning("e-stop latched (%s): outputs zeroed in %.6f s", self.interlocks.estop_reason, dt)
            return EStopOutcome("zero", dt)
        why = (
            "0 V was written, but a start was still in flight (it is aborted when it returns)"
            if wrote
            else "the 0 V write failed"
        )
        log.error("e-stop latched (%s): outputs %s (%s)", self.interlocks.estop_reason, state, why)
        return EStopOutcome("unknown", None, why)

    def reset_estop(self) -> None:
        """Clear the latched emergency stop, only once the outputs are confirmed at 0 V.

        On a real card the card's own latch is cleared too (every owner after this one reads it).

        Raises:
            OutputsUnknown: the last zero failed or never came; the e-stop stays latched.
            DaqctlError: the card's state file cannot be written (``card.state``); it stays latched.
        """
        if self.outputs != "zero":
            raise OutputsUnknown(
                "the outputs are not confirmed at 0 V (the last zero failed or is still running); "
                "the e-stop stays latched until a zero succeeds",
                code="estop.outputs_unknown",
            )
        card = self._card
        if card is not None:  # the card's latch first: a reset that cannot reach it leaves both latched
            try:
                card.set_estop(None)
            except sqlite3.Error as e:
                raise DaqctlError(
                    f"cannot clear the e-stop in the card's state file {card.path} ({e}); it stays latched",
                    code="card.state",
                ) from e
        self.interlocks.reset_estop()

    def _latch_on_fault(self, error: BaseException) -> None:
        """A device lost, a converter fault or outputs left unknown latch the e-stop (in memory)."""
        if isinstance(error, DeviceLost):
            reason = f"device lost: {error.message}"
        elif isinstance(error, ConverterFault):
            reason = f"converter fault: {error.message}"
        elif self.outputs != "zero":
            reason = f"outputs not confirmed at 0 V after: {error}"
        else:
            return
        log.error("e-stop latched by a fault: %s", reason)
        self.interlocks.latch_estop(reason)
        card = self._card
        if card is not None:  # the next owner of the card (a CLI run, the service) starts latched too
            try:
                card.set_estop(self.interlocks.estop_reason or reason, timeout_s=CARD_WRITE_TIMEOUT_S)
            except sqlite3.Error:
                log.exception("could not latch the card's e-stop in its file", extra={"event": "card.store_failed"})

    @property
    def running(self) -> CompiledSequence | None:
        """The sequence being played, if any."""
        return self._running

    # ---- state --------------------------------------------------------------------------

    def status(self) -> dict[str, Any]:
        """State for ``GET /status`` and the live view."""
        now = self.driver.clock_s()
        out: dict[str, Any] = {
            "rig": self.rig.name,
            "estop_latched": self.interlocks.estop_latched,
            "estop_reason": self.interlocks.estop_reason,
            "outputs": self.outputs,
            "running": self._running is not None,
            "i2t_headroom": {k: round(v, 6) for k, v in self.interlocks.headroom(now).items()},
            "corners": _public(self.corners),
            "pulses_played": self.pulses_played,
        }
        if self.plant is not None:
            x, y, turn = self.plant.plate_pose()
            out["plate_position_um"] = [x, y]
            out["plate_rotation_mrad"] = turn
            out["simulated_corners"] = self.plant.corners()
        return out


def _public(corners: dict[str, str]) -> dict[str, str | None]:
    """Corners as reported: ``None`` where a side is not known."""
    return {a: known_corner(c) for a, c in corners.items()}


#: The time of a problem in the sequence, as the interlocks say it ("… 0.25 s into the sequence, in item 4").
_SINCE_START = re.compile(r"\S+ s into the sequence, (in item \d+)")


def _item_of(p: Problem) -> int | None:
    """The item index a problem names (``items[3].current_a`` → 3), if any."""
    loc = p.loc.removeprefix("sequence.")
    if not loc.startswith("items["):
        return None
    end = loc.find("]")
    return int(loc[6:end]) if loc[6:end].isdigit() else None


def _items_of(problems: list[Problem]) -> set[int]:
    return {i for p in problems if (i := _item_of(p)) is not None}

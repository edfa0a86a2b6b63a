"""The rig controller: the one owner of a driver, its interlocks and the MPM corner state.

The CLI plays through it, and the service's scheduler calls it from its single hardware
thread; cancel and e-stop may come from any thread. It is a facade over collaborators with one
job each: the corners, the card's state file, the coils' heat, the e-stop, the watchdog, the
card's ownership, one sequence's run, the report of every problem (the private modules beside
it). The design: docs/internals/control.md.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

from daqctl.control._card_keeper import CARD_WRITE_TIMEOUT_S, CardKeeper
from daqctl.control._corners import CornerBook
from daqctl.control._dead_man import DeadMan, DeadManGuard
from daqctl.control._estop import EStop, EStopOutcome
from daqctl.control._heat_book import HEAT_DRAIN_S, Clocks, HeatWriter, restore_heat
from daqctl.control._ownership import CardOwnership
from daqctl.control._problems import check_sequence, every_problem
from daqctl.control._report import Plant, cards_of, cards_status, status_of, summary_of
from daqctl.control._sequence_run import START_SLACK_S, SequenceRun, Stage
from daqctl.control.player import Outputs, OutputState
from daqctl.drivers.base import AnalogOutput
from daqctl.drivers.card_state import CardState
from daqctl.errors import DaqctlError
from daqctl.models import SequenceSummary
from daqctl.rig import Rig
from daqctl.safety import CheckedSequence, HeatStore, Interlocks
from daqctl.sequences import AnyItem, CompiledSequence, Sequence, compile_sequence

__all__ = [
    "CARD_WRITE_TIMEOUT_S",
    "HEAT_DRAIN_S",
    "START_SLACK_S",
    "DeadMan",
    "EStopOutcome",
    "Plant",
    "PlateReporter",
    "RigController",
]

log = logging.getLogger(__name__)

#: The machine's monotonic clock, one for every process of this boot (the heat's cooling basis).
_monotonic = time.monotonic

PlateReporter = Callable[[CompiledSequence, float], dict[str, Any]]


class RigController:
    """Compile, check, play; one sequence at a time; e-stop and cancel from anywhere.

    What it tracks is data (the interlocks, the corners, the card's file: what the service's
    check workers copy); what touches the card (the zero, the heat's writer, the watchdog, the
    stage of what plays) is handed that data per call, never keeps it.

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
        self._corners = CornerBook(rig)
        self._card_keeper = CardKeeper()
        self._play_lock = threading.Lock()
        self._stage = Stage()
        self._outputs = OutputState()
        self._estop = EStop(driver, self._outputs, lambda: self._stage.gate)
        self._heat_writer = HeatWriter(rig)
        self._dead_man = DeadManGuard(driver, lambda: self._stage.gate)
        self._ownership = CardOwnership(driver, self._outputs, self._dead_man, self._heat_writer, self._stage)

    @property
    def outputs(self) -> Outputs:
        """What the outputs are known to be: ``zero``, ``unknown`` or ``driven``."""
        return self._outputs.state

    def on_outputs_change(self, listener: Callable[[Outputs], None] | None) -> None:
        """Call ``listener`` with the new state after each change (on the thread that made it)."""
        self._outputs.on_change = listener

    @property
    def running(self) -> CompiledSequence | None:
        """The sequence being played, if any."""
        return self._stage.running

    # ---- corners ----------------------------------------------------------------------------

    @property
    def corners(self) -> dict[str, str]:
        """Each actuator's tracked corner (a side the controller does not know is ``?``)."""
        return self._corners.corners

    @corners.setter
    def corners(self, corners: dict[str, str]) -> None:
        self._corners.corners = corners

    @property
    def pulses_played(self) -> int:
        """Pulses the card played through this controller."""
        return self._corners.pulses_played

    def mark_corners_unknown(self) -> None:
        """Forget where the MPMs rest (:meth:`CornerBook.mark_unknown`), in the card's file too."""
        self._corners.mark_unknown()
        self._card_keeper.write_corners(None, required=False)

    def restore_corners(self, corners: dict[str, str]) -> bool:
        """Take stored corners (unknown sides included) if they are this rig's; returns whether they were."""
        return self._corners.restore(corners)

    # ---- heat that outlives the process, the card's own state ------------------------------

    def attach_heat_store(self, store: HeatStore, *, outputs_held: bool = False) -> None:
        """Restore the coils' heat from ``store``, cooled by the time since it was saved, and keep it there.

        From now on the state is saved before every sequence plays (with the bounds a crash
        during it leaves, see :class:`~daqctl.safety.interlocks.PlayingHeat`) and again when it ends.
        ``outputs_held``: the card held its last sample after a crash (see :func:`restore_heat`).
        """
        document = store.load()
        now = self._clocks()
        if document is not None:
            restore_heat(self.interlocks, document, now, card=self.card, outputs_held=outputs_held)
        self._heat_writer.attach(store)

    def _clocks(self) -> Clocks:
        return Clocks(self.driver.clock_s(), time.time(), _monotonic())

    def attach_card(self) -> None:
        """Start from the card's own state (:meth:`CardKeeper.attach`): its coils' heat, its e-stop latch, its
        MPMs' corners. Called by :meth:`open` once the card is open (owned, and at 0 V).

        Raises:
            DaqctlError: the card's state file cannot be read (``card.state``); nothing was played.
        """
        if self.card is None:
            raise DaqctlError("this controller drives no card with a state of its own", code="card.state")
        self._card_keeper.attach(
            self.card,
            lambda store: self.attach_heat_store(store, outputs_held=True),
            interlocks=self.interlocks,
            corners=self._corners,
        )

    def attach_state(self, fallback: HeatStore) -> None:
        """The card's own state on a real card (:meth:`open` read it already); else the heat in ``fallback``."""
        if self.card is None:
            self.attach_heat_store(fallback)
        elif self._card_keeper.card is None:
            self.attach_card()

    # ---- lifecycle --------------------------------------------------------------------

    @property
    def watchdog(self) -> DeadMan | None:
        """The dead-man watchdog of a real card (``None``: the simulator, which dies with this process)."""
        return self._dead_man.watchdog

    def attach_watchdog(self, watchdog: DeadMan) -> None:
        """Guard the card with ``watchdog``: armed on open, disarmed on a clean close, asked before every play;
        if it dies while a sequence plays, that sequence is aborted (0 V) and fails (``watchdog.down``).
        """
        self._dead_man.attach(watchdog)

    def watchdog_status(self) -> dict[str, Any] | None:
        """The watchdog's state (``None`` without one), without blocking."""
        return self._dead_man.status()

    def open(self) -> None:
        """Open the driver (0 V on every channel first); on a real card, start from its state; arm the watchdog.

        Every owner of a real card (the service, each CLI run, a scan) starts from the card's own
        heat, e-stop latch and corners (:meth:`attach_card`), with no flag to forget. A watchdog
        that cannot be armed does not fail the open; every play is refused until one is.
        """
        attach = self.attach_card if self.card is not None and self._card_keeper.card is None else None
        self._ownership.open(attach)

    def close(self) -> None:
        """Abort anything running and close the driver (0 V on every channel), then release the watchdog.

        It is disarmed only after a close that succeeded; after one that failed, closing its
        pipe leaves it armed, and it tries the zero itself.
        """
        self._ownership.close()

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
        return check_sequence(
            sequence,
            interlocks=self.interlocks,
            corners=self.corners,
            clock_s=self.driver.clock_s,
            validation_only=validation_only,
        )

    def every_problem(self, error: DaqctlError, top: Sequence, items: list[AnyItem | None]) -> DaqctlError:
        """``error`` with every problem the rig's checks find in the items that read and compile.

        Args:
            error: The refusal so far (schema or compile problems), kept first.
            top: The document's own fields (``pulse_ms``, ``settle_ms``, ``initial_corners``).
            items: Each item, ``None`` where it is left out (see :func:`~._problems.every_problem`).
        """
        return every_problem(
            error, top, items, interlocks=self.interlocks, corners=self.corners, clock_s=self.driver.clock_s
        )

    def summarize(
        self,
        checked: CheckedSequence,
        *,
        outcome: str | None = None,
        plate: dict[str, Any] | None = None,
        estop_latched: bool | None = None,
    ) -> SequenceSummary:
        """The summary of a checked (or played) sequence."""
        return summary_of(
            checked,
            corners=self.corners,
            plant=self.plant,
            outcome=outcome,
            plate=plate,
            estop_latched=estop_latched,
            # after a run, each card as the set left it; validate: each card's part alone
            cards=cards_of(self.rig, self.driver if outcome is not None else None),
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
            run = SequenceRun(
                self.driver,
                self._outputs,
                self.interlocks,
                self._corners,
                self._card_keeper,
                self._dead_man,
                self._stage,
                self._heat_writer,
                self._clocks,
                self.speed,
            )
            checked = run.ready(sequence, self.check)
            result = run.play(
                checked, on_start, lambda e: self._estop.latch_on_fault(e, self.interlocks, self._card_keeper)
            )
            run.account(checked, result)
            plate = None
            if self.plate_reporter is not None:
                plate = self.plate_reporter(checked.compiled, result.start_s)
            return self.summarize(checked, outcome=result.outcome, plate=plate)

    def cancel(self) -> bool:
        """Abort the running sequence, if any (0 V on every channel). Returns whether one ran."""
        return self._estop.cancel()

    # ---- e-stop -------------------------------------------------------------------------

    def latch_estop(self, reason: str) -> None:
        """Latch the e-stop: no sequence can start from here on (the interlocks refuse it, the start gate of
        the one being prepared is closed); no hardware call, never waits. The outputs need :meth:`request_zero`.
        """
        self._estop.latch(reason, self.interlocks)

    def request_zero(self) -> Future[bool]:
        """Abort and write 0 V on a thread of its own (:meth:`EStop.request`); whether the 0 V write succeeded."""
        return self._estop.request()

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
        return self._estop.wait(fut, t0, wait_s=wait_s, interlocks=self.interlocks)

    def zero_outcome(self, fut: Future[bool], t0: float, *, wait_s: float) -> EStopOutcome:
        """What a zero started at ``t0`` (perf_counter) achieved, done or not after ``wait_s``."""
        return self._estop.outcome(fut, t0, wait_s=wait_s, interlocks=self.interlocks)

    @property
    def last_estop_to_zero_s(self) -> float | None:
        """Seconds from the last e-stop confirmed at 0 V to that 0 V (``None`` before one)."""
        return self._estop.last_estop_to_zero_s

    def reset_estop(self) -> None:
        """Clear the latched emergency stop, only once the outputs are confirmed at 0 V.

        On a real card the card's own latch is cleared too (every owner after this one reads it).

        Raises:
            OutputsUnknown: the last zero failed or never came; the e-stop stays latched.
            DaqctlError: the card's state file cannot be written (``card.state``); it stays latched.
        """
        self._estop.reset(self.interlocks, self._card_keeper)

    # ---- state --------------------------------------------------------------------------

    def status(self) -> dict[str, Any]:
        """State for ``GET /status`` and the live view."""
        return status_of(
            self.rig.name,
            self.interlocks,
            self.driver.clock_s(),
            outputs=self.outputs,
            running=self._stage.running is not None,
            corners=self.corners,
            pulses_played=self.pulses_played,
            plant=self.plant,
            cards=cards_status(self.driver),
        )

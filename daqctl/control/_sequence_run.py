"""One sequence's run through the controller: made ready, played, accounted for.

Ready: the start gate published before the compile (a stop while it compiles stops it before it
starts), the check, then what a crash while it plays must not forget, on disk. Played: through
:func:`~daqctl.control.player.play`. Accounted for: its heat, the corners, the pulses, even when
it failed. See docs/internals/control.md.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from daqctl.control._card_keeper import CardKeeper
from daqctl.control._corners import CornerBook
from daqctl.control._dead_man import DeadManGuard
from daqctl.control._heat_book import Clocks, HeatWriter
from daqctl.control.player import OutputState, PlayResult, StartGate, play
from daqctl.drivers.base import AnalogOutput
from daqctl.safety import CheckedSequence, HeatState, Interlocks
from daqctl.sequences import CompiledSequence, Sequence

#: Added to a sequence's duration for the heat bound saved before it plays: the longest the
#: writes before its first sample may take (the bound is tightened once it starts), s.
START_SLACK_S = 60.0


class Stage:
    """The sequence being prepared or played, and its start gate.

    Set by the thread that plays; read by every stop (cancel, e-stop, the watchdog's death, a
    close) as one attribute read: no lock, never a wait.
    """

    def __init__(self) -> None:
        self.gate: StartGate | None = None
        self.running: CompiledSequence | None = None

    def clear(self) -> None:
        """Nothing is prepared or played any more."""
        self.gate = None
        self.running = None


@dataclass(frozen=True)
class SequenceRun:
    """One run of a sequence, from its check to its accounting (built for each run, never kept).

    Attributes:
        driver: The open card.
        outputs: What the outputs are known to be (the gate records its starts there).
        interlocks: The rig's interlocks (checked against, committed to).
        corners: The tracked corners and the pulses played.
        card: The card's state file (the corners unknown while it plays).
        dead_man: The watchdog's side (asked before, told after).
        stage: Where the gate and the sequence are published for every stop.
        heat_writer: Stores the coils' heat (``required``: here and now, a failure refuses the play).
        clocks: The device, wall and monotonic clocks now (where the stored heat is placed).
        speed: Device seconds per wall second of the backend.
    """

    driver: AnalogOutput
    outputs: OutputState
    interlocks: Interlocks
    corners: CornerBook
    card: CardKeeper
    dead_man: DeadManGuard
    stage: Stage
    heat_writer: HeatWriter
    clocks: Callable[[], Clocks]
    speed: float

    def save_heat(self, heat: HeatState, required: bool) -> None:
        """Store ``heat`` now (:meth:`HeatWriter.save`)."""
        self.heat_writer.save(heat, self.clocks(), required=required)

    def ready(self, sequence: Sequence, check: Callable[[Sequence], CheckedSequence]) -> CheckedSequence:
        """Publish the gate, check, and store what a crash while it plays must not forget.

        Raises:
            Whatever refused it (the watchdog, the check, a required save); nothing was played.
        """
        gate = StartGate(self.outputs)
        self.stage.gate = gate
        try:
            self.dead_man.require_live()
            checked = check(sequence)
        except BaseException:
            self.stage.gate = None
            raise
        self.stage.running = checked.compiled
        try:
            # Before any sample: a crash while it plays must not forget what it may have added.
            soon = self.interlocks.heat_while_playing(checked, self.driver.clock_s(), slack_s=START_SLACK_S)
            # The MPMs move as it plays: a crash during it leaves their corners unknown.
            self.card.write_corners(None, required=True)
            self.save_heat(soon, True)
        except BaseException:
            self.stage.clear()
            raise
        return checked

    def play(
        self,
        checked: CheckedSequence,
        on_start: Callable[[float], None] | None,
        latch_on_fault: Callable[[BaseException], None],
    ) -> PlayResult:
        """Play ``checked`` (made :meth:`ready`); on an error its heat is counted as if it all played.

        Raises:
            EStopLatched: latched since the check; nothing was played.
            DaqError: the backend failed, handed to ``latch_on_fault`` first; every channel is at 0 V.
        """
        gate = self.stage.gate
        assert gate is not None, "a sequence plays once made ready"

        def started(t0_s: float) -> None:
            self.save_heat(self.interlocks.heat_while_playing(checked, t0_s), False)
            if on_start is not None:
                on_start(t0_s)

        result: PlayResult | None = None
        t_fail = self.driver.clock_s()
        try:
            if self.interlocks.estop_latched:
                self.interlocks.require_clear()
            result = play(self.driver, checked, on_start=started, speed=self.speed, gate=gate)
        except BaseException as e:
            latch_on_fault(e)
            raise
        finally:
            self.stage.clear()
            if result is None:  # an error: heating counted as if it all played
                # (the card's file keeps the corners unknown: after an error, no count is trusted there)
                self.interlocks.commit(checked, t_fail, self.driver.clock_s(), completed=False)
                self.save_heat(self.interlocks.heat(), False)
                self.corners.follow_played(checked.compiled, None, self.driver)
        return result

    def account(self, checked: CheckedSequence, result: PlayResult) -> None:
        """What a play that returned leaves: its heat, the corners and pulses, on the card's file too.

        Raises:
            DaqError: it was aborted because the watchdog died (``watchdog.down``).
        """
        completed = result.outcome == "completed"
        self.interlocks.commit(checked, result.start_s, result.end_s, completed=completed)
        self.save_heat(self.interlocks.heat(), False)
        played = checked.compiled.samples_per_channel if completed else None
        self.corners.follow_played(checked.compiled, played, self.driver)
        self.card.write_corners(self.corners.corners, required=False)
        if not completed:
            self.dead_man.fail_if_lost()

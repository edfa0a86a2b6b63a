"""Taking the card and giving it back: 0 V first on open, then its state and the watchdog; 0 V last on close.

The outputs' state follows each 0 V write's outcome (an open or a close that failed leaves them
unknown), and the watchdog is disarmed only after a close that succeeded. See
docs/internals/control.md.
"""

from __future__ import annotations

from collections.abc import Callable

from daqctl.control._dead_man import DeadManGuard
from daqctl.control._heat_book import HEAT_DRAIN_S, HeatWriter
from daqctl.control._sequence_run import Stage
from daqctl.control.player import OutputState
from daqctl.drivers.base import AnalogOutput


class CardOwnership:
    """Opens and closes the card for the controller.

    Args:
        driver: The card.
        outputs: What the outputs are known to be.
        dead_man: The watchdog's side (armed after the open, released after the close).
        heat_writer: Drained on close (the last heat stored is the final one).
        stage: What plays (aborted by the close).
    """

    def __init__(
        self, driver: AnalogOutput, outputs: OutputState, dead_man: DeadManGuard, heat_writer: HeatWriter, stage: Stage
    ) -> None:
        self._driver = driver
        self._outputs = outputs
        self._dead_man = dead_man
        self._heat_writer = heat_writer
        self._stage = stage

    def open(self, attach_card: Callable[[], None] | None) -> None:
        """Open the driver (0 V on every channel first), then ``attach_card`` (if given), then arm the watchdog.

        A card whose state cannot be read is closed again before the error goes on. A watchdog
        that cannot be armed does not fail the open (the e-stop must work either way).
        """
        try:
            self._driver.open()
        except BaseException:
            self._outputs.zeroed(False)
            self._dead_man.release(zeroed=False)  # never armed: it exits
            raise
        self._outputs.zeroed(True)
        if attach_card is not None:
            try:
                attach_card()
            except BaseException:
                self.close()
                raise
        self._dead_man.arm()

    def close(self) -> None:
        """Abort anything running and close the driver (0 V on every channel), then release the watchdog."""
        gate = self._stage.gate
        if gate is not None:
            gate.abort(self._driver)
        try:
            self._driver.close()
        except BaseException:
            self._outputs.zeroed(False)
            self._dead_man.release(zeroed=False)
            raise
        finally:
            self._heat_writer.drain(HEAT_DRAIN_S)
        self._outputs.zeroed(True)
        self._dead_man.release(zeroed=True)

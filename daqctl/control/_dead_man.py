"""The dead-man watchdog's side of the controller: armed on open, asked before every play, released on close.

If the watchdog dies while a sequence plays, that sequence is aborted (0 V) and fails with
``watchdog.down``: nothing plays that a death of this process would leave on. See
docs/internals/control.md.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any, Protocol

from daqctl.control.player import StartGate
from daqctl.drivers.base import AnalogOutput
from daqctl.errors import DaqctlError, DaqError

log = logging.getLogger(__name__)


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


class DeadManGuard:
    """The controller's use of its watchdog (none on the simulator, which dies with this process).

    Args:
        driver: The card the watchdog guards.
        current_gate: The start gate of the sequence being prepared or played, if any.
    """

    def __init__(self, driver: AnalogOutput, current_gate: Callable[[], StartGate | None]) -> None:
        self._driver = driver
        self._current_gate = current_gate
        self.watchdog: DeadMan | None = None
        #: Why the watchdog was found gone while a sequence played (``None``: it was not).
        self.lost: str | None = None

    def attach(self, watchdog: DeadMan) -> None:
        """Guard the card with ``watchdog`` from now on."""
        self.watchdog = watchdog
        watchdog.on_down = self._on_down

    def _on_down(self, why: str) -> None:
        """The watchdog is gone (its reader thread): abort the sequence playing, if any."""
        gate = self._current_gate()
        if gate is None:
            return
        self.lost = why
        log.error("the dead-man watchdog is gone (%s): aborting the running sequence, 0 V", why)
        gate.abort(self._driver)

    def require_live(self) -> None:
        """Before a play: raise (``watchdog.down``) unless a live, armed watchdog answers; forget an earlier loss."""
        if self.watchdog is not None:
            self.watchdog.require_live()  # nothing plays that a death of this process would leave on
        self.lost = None

    def fail_if_lost(self) -> None:
        """After a play that did not complete: raise (``watchdog.down``) if the watchdog's death aborted it."""
        if self.lost is not None:
            raise DaqError(
                f"aborted: the dead-man watchdog died while this sequence played ({self.lost}); "
                "outputs zeroed. Nothing is played until one guards the card again",
                code="watchdog.down",
            )

    def arm(self) -> None:
        """After the open: arm the watchdog; one that cannot be armed is logged, and every play is refused."""
        if self.watchdog is not None:
            try:
                self.watchdog.arm(self._driver)
            except DaqctlError as e:
                log.error("the dead-man watchdog is not armed (%s): every play is refused", e)

    def release(self, *, zeroed: bool) -> None:
        """Let the watchdog go: disarmed first if the card was ``zeroed`` and given back, else left armed to zero it."""
        if self.watchdog is None:
            return
        if zeroed:
            try:
                self.watchdog.disarm()
            except DaqctlError as e:
                log.warning("could not disarm the watchdog (%s); the card is at 0 V and given back", e)
        self.watchdog.close()

    def status(self) -> dict[str, Any] | None:
        """The watchdog's state (``None`` without one), without blocking."""
        return self.watchdog.status() if self.watchdog is not None else None

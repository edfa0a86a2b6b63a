"""The card's own state file (a real card only), kept up to date by the card's present owner.

What the next owner of the card (a CLI run, the service) starts from: the e-stop latch and the
MPMs' corners; the coils' heat is stored there too, through a
:class:`~daqctl.safety.heat.CardHeatStore`. See docs/internals/control.md.
"""

from __future__ import annotations

import logging
import sqlite3
from collections.abc import Callable
from dataclasses import dataclass

from daqctl.control._corners import CornerBook
from daqctl.drivers.card_state import CardState
from daqctl.errors import DaqctlError
from daqctl.safety import CardHeatStore, HeatStore, Interlocks

log = logging.getLogger(__name__)

#: How long a write of the card's state file may wait for another writer off the play path, s.
CARD_WRITE_TIMEOUT_S = 0.5
#: How long the corners written before a play may wait for another writer (the play waits), s.
CARD_WRITE_BEFORE_PLAY_S = 2.0


@dataclass(frozen=True)
class CardStart:
    """What the card's previous owner left: its e-stop latch and the MPMs' corners.

    Attributes:
        estop_reason: The latch's reason (``None``: not latched).
        corners_recorded: Whether corners were ever recorded for this card.
        corners: The corners recorded (``None``: recorded unknown).
    """

    estop_reason: str | None
    corners_recorded: bool
    corners: dict[str, str] | None


class CardKeeper:
    """Writes the e-stop latch and the corners to the card's state file, once attached to it."""

    def __init__(self) -> None:
        #: The card whose state is kept (``None`` until :meth:`attach`; always on the simulator).
        self.card: CardState | None = None

    def attach(
        self,
        card: CardState,
        restore_heat: Callable[[HeatStore], None],
        *,
        interlocks: Interlocks,
        corners: CornerBook,
    ) -> None:
        """Start from ``card``'s own state, and keep it up to date from now on.

        Its heat store goes to ``restore_heat``; a latch another owner left (the service's
        e-stop, a fault) latches ``interlocks`` too. Corners never recorded stay the rig's
        declared ones; recorded unknown (a sequence was playing when its owner died, or ended in
        an error), or another rig's, they are unknown here too, and a step waits for a ``home``.

        Raises:
            DaqctlError: the card's state file cannot be read (``card.state``); nothing was played.
        """
        try:
            start = CardStart(card.estop_reason(), card.corners_recorded(), card.corners())
            restore_heat(CardHeatStore(card))
        except sqlite3.Error as e:
            raise DaqctlError(
                f"cannot read the card's state file {card.path} ({e}); nothing was played", code="card.state"
            ) from e
        self.card = card
        if start.estop_reason is not None:
            interlocks.latch_estop(start.estop_reason)
            log.warning("the card's e-stop is latched: %s", start.estop_reason, extra={"event": "card.estop_latched"})
        if start.corners_recorded and (start.corners is None or not corners.restore(start.corners)):
            log.warning(
                "the MPMs' corners on card %s are not known: a step waits for a home",
                card.key,
                extra={"event": "card.corners_unknown"},
            )
            corners.mark_unknown()
            self.write_corners(None, required=False)

    def write_corners(self, corners: dict[str, str] | None, *, required: bool) -> None:
        """Record the corners (``None``: unknown) in the card's state file, once attached.

        Raises:
            DaqctlError: ``required`` (before a play) and the file cannot be written (``card.state``).
        """
        card = self.card
        if card is None:
            return
        try:
            card.set_corners(corners, timeout_s=CARD_WRITE_BEFORE_PLAY_S if required else CARD_WRITE_TIMEOUT_S)
        except sqlite3.Error as e:
            if required:
                raise DaqctlError(
                    f"cannot mark the MPMs' corners unknown on the card before playing ({e}); nothing was played",
                    code="card.state",
                ) from e
            log.exception("could not record the MPMs' corners on the card", extra={"event": "card.store_failed"})

    def latch(self, reason: str) -> None:
        """Latch the card's e-stop (bounded wait): the next owner of the card starts latched too; never raises."""
        card = self.card
        if card is None:
            return
        try:
            card.set_estop(reason, timeout_s=CARD_WRITE_TIMEOUT_S)
        except sqlite3.Error:
            log.exception("could not latch the card's e-stop in its file", extra={"event": "card.store_failed"})

    def clear_latch(self) -> None:
        """Clear the card's e-stop latch.

        Raises:
            DaqctlError: the card's state file cannot be written (``card.state``); it stays latched.
        """
        card = self.card
        if card is None:
            return
        try:
            card.set_estop(None)
        except sqlite3.Error as e:
            raise DaqctlError(
                f"cannot clear the e-stop in the card's state file {card.path} ({e}); it stays latched",
                code="card.state",
            ) from e

"""Where the MPMs rest, as the controller tracks them, and the pulses that moved them.

Data only (no hardware, no thread): the service's check workers read a copy of it. See
docs/internals/control.md.
"""

from __future__ import annotations

import logging

from daqctl.drivers.base import AnalogOutput
from daqctl.rig import TRACKED_CORNER_RE, UNKNOWN_SIDE, Rig, known_corner
from daqctl.sequences import CompiledSequence

log = logging.getLogger(__name__)


def public(corners: dict[str, str]) -> dict[str, str | None]:
    """Corners as reported: ``None`` where a side is not known."""
    return {a: known_corner(c) for a, c in corners.items()}


class CornerBook:
    """Each actuator's corner (a side may be unknown) and the pulses played since the start.

    Args:
        rig: The setup (its declared corners are where the book starts).
    """

    def __init__(self, rig: Rig) -> None:
        self._rig = rig
        self.corners: dict[str, str] = rig.initial_corners()
        self.pulses_played = 0

    def mark_unknown(self) -> None:
        """Forget where the MPMs rest (after a crash: they may have moved since the corners were stored).

        Only the sides a wired coil can change become unknown; along an axis without one an MPM
        never leaves the side the rig declares. A step is refused until a ``home`` item (or the
        sequence's ``initial_corners``) makes them known again.
        """
        wired = {c.name for c in self._rig.coils if c.channel is not None}
        out = {}
        for a, corner in self.corners.items():
            x = UNKNOWN_SIDE if f"{a}.x" in wired else corner[1]
            y = UNKNOWN_SIDE if f"{a}.y" in wired else corner[3]
            out[a] = f"x{x}y{y}"
        self.corners = out

    def restore(self, corners: dict[str, str]) -> bool:
        """Take stored corners (unknown sides included) if they are this rig's; returns whether they were."""
        if set(corners) != set(self.corners) or not all(
            isinstance(c, str) and TRACKED_CORNER_RE.match(c) for c in corners.values()
        ):
            return False
        self.corners = dict(corners)
        return True

    def follow_played(self, compiled: CompiledSequence, played: int | None, driver: AnalogOutput) -> None:
        """Corners and pulses played from what the card generated (its own count unless ``played`` is known).

        After an abort or a failure the driver's count is read, not assumed: a step cut short
        leaves the sides it would change unknown, and a count the card cannot give leaves every
        side the sequence could change unknown (and adds no pulses: none is known to have played).
        """
        if played is None:
            played = driver.generated_count()
            if played is None:
                log.warning("the card could not say what played: the corners the sequence moves are unknown")
        self.corners = compiled.corners_after(played)
        if played is not None:
            self.pulses_played += compiled.pulses_in(played)

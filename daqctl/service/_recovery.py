"""The journal's recovery applied to the controller as the service starts: corners, the e-stop latch.

After an unclean shutdown the MPMs may have moved since their corners were stored: the corners
become unknown (a step waits for a home) and the e-stop is latched until an operator resets it.
"""

from __future__ import annotations

import logging

from daqctl.control import RigController
from daqctl.service.journal import Journal, Recovery

log = logging.getLogger("daqctl.service")

RECOVERY_REASON = "recovered after unclean shutdown"


def restore(controller: RigController, journal: Journal, rec: Recovery, *, fault_reason: str | None) -> None:
    """Restore what ``rec`` holds (the corners, the latch); latch and log an unclean shutdown.

    Args:
        controller: The opened controller.
        journal: The journal ``rec`` came from (what changes here is committed to it).
        rec: What the journal recovered.
        fault_reason: The latch a fault set before the recovery (the warm-up, the card's own latch).
    """
    _restore_corners(controller, rec)
    interlocks = controller.interlocks
    if rec.estop_reason is not None:
        interlocks.latch_estop(rec.estop_reason)
    if fault_reason is not None and rec.estop_reason is None:  # (or the card's own latch, read by open)
        journal.set_estop(interlocks.estop_reason)
    if rec.unclean:
        controller.mark_corners_unknown()
        journal.set_corners(controller.corners)
        interlocks.latch_estop(RECOVERY_REASON)
        journal.set_estop(interlocks.estop_reason)
        log.warning(
            "unclean shutdown: e-stop latched, %d job(s) interrupted, %d queued kept",
            len(rec.interrupted),
            len(rec.queued),
            extra={"event": "recovery.unclean", "interrupted": rec.interrupted},
        )
    for job_id in rec.interrupted:
        log.warning("job interrupted by the previous shutdown", extra={"event": "job.interrupted", "job_id": job_id})


def _restore_corners(controller: RigController, rec: Recovery) -> None:
    """The journal's corners, unless a real card's own state file holds them (``attach_state`` read it)."""
    if controller.card is not None or rec.corners is None:
        return
    if not controller.restore_corners(rec.corners):
        log.warning(
            "journal corners %s do not match rig %s; using the rig's",
            sorted(rec.corners),
            controller.rig.name,
            extra={"event": "recovery.corners_ignored"},
        )

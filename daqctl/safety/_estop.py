"""The emergency stop's latch: an in-memory flag, set without a lock.

Latching is on the e-stop path, which never waits: the flag is one attribute store
(atomic), read lock-free too. Only a reset, an operator's explicit act, takes a lock.
"""

from __future__ import annotations

import threading

from daqctl.errors import EStopLatched, Problem


class EStopLatch:
    """Latched by the first e-stop (its reason kept) until an operator resets it."""

    def __init__(self, reset_lock: threading.Lock) -> None:
        #: Taken by :meth:`reset` only (the thermal state's: a reset never lands inside a check's bookkeeping).
        self._reset_lock = reset_lock
        self._reason: str | None = None

    @property
    def latched(self) -> bool:
        """Whether the emergency stop is latched."""
        return self._reason is not None

    @property
    def reason(self) -> str | None:
        """Why the e-stop was latched, if it is."""
        return self._reason

    def latch(self, reason: str) -> None:
        """Latch (idempotent; the first reason is kept).

        Takes no lock: the reset lock may be held by a check's bookkeeping; one attribute store
        is atomic. Two e-stops at the same instant may keep either reason, never neither.
        """
        if self._reason is None:
            self._reason = reason

    def reset(self) -> None:
        """Clear the latch (an operator's explicit act)."""
        with self._reset_lock:
            self._reason = None

    def require_clear(self) -> None:
        """Raise :class:`EStopLatched` if the latch is set (read lock-free)."""
        reason = self._reason
        if reason is not None:
            raise EStopLatched(
                f"emergency stop latched ({reason}): reset it before playing",
                [Problem(loc="estop", message=f"emergency stop latched: {reason}")],
                code="interlock.estop",
            )

"""The service's status: one snapshot of the controller, the journal's queue and the e-stop, and its sharing.

Why shared: each page open on the rig asks for a snapshot up to 4×/s (``GET /events?status_ms``),
and taking one reads the controller, the journal and (simulator) the plant; ten pages should cost
what one does. Never shared across an event: a snapshot is good only while no event followed it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from daqctl.control import RigController
from daqctl.service.estop import EStopLatch
from daqctl.service.events import EventBus
from daqctl.service.journal import Journal
from daqctl.service.models import ServiceStatus


class StatusView:
    """Builds :class:`ServiceStatus` and keeps the last snapshot for callers within its age.

    Args:
        controller: The rig's controller (its state, the card's outputs, the playing sequence).
        journal: How many jobs are queued.
        bus: The last event's id (a snapshot is never shared across an event).
        latch: How many e-stops latched.
        backend: ``sim`` or ``nidaqmx``.
    """

    def __init__(
        self, controller: RigController, journal: Journal, bus: EventBus, latch: EStopLatch, *, backend: str
    ) -> None:
        self._controller = controller
        self._journal = journal
        self._bus = bus
        self._latch = latch
        self._backend = backend
        self._shared: tuple[int, float, dict[str, Any]] | None = None  # (last event id, t, JSON)

    def status(self, *, ready: bool, running_job: str | None) -> ServiceStatus:
        """Backend, rig, e-stop, running job, queue, I²t headroom, corners and (simulator) plate and outputs."""
        c = self._controller
        st = c.status()
        levels = getattr(c.driver, "output_levels", None)
        outputs = {k: float(v) for k, v in levels().items()} if callable(levels) else None
        playing = c.running
        progress: dict[str, float] = {}
        if playing is not None and playing.samples_per_channel:
            progress["running_progress"] = min(1.0, c.driver.samples_generated() / playing.samples_per_channel)
            progress["running_duration_s"] = playing.summary.duration_s
        return ServiceStatus.model_validate(
            {
                **st,
                "backend": self._backend,
                "ready": ready,
                "running_job": running_job,
                # From the journal: the job the worker holds while the e-stop is latched counts too.
                "queue_length": self._journal.count_by_state().get("queued", 0),
                "interlock_trips": c.interlocks.trips,
                "estops": self._latch.count,
                "last_estop_to_zero_s": c.last_estop_to_zero_s,
                "outputs_v": outputs,
                **progress,
            }
        )

    def shared(self, max_age_s: float, take: Callable[[], ServiceStatus]) -> dict[str, Any]:
        """``take()`` as JSON, one snapshot for every caller within ``max_age_s`` of it and no event since."""
        now = time.monotonic()
        shared = self._shared
        if shared is not None and shared[0] == self._bus.last_id and now - shared[1] < max_age_s:
            return shared[2]
        data = take().model_dump(mode="json", exclude_none=True)
        self._shared = (self._bus.last_id, now, data)
        return data

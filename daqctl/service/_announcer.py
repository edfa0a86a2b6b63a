"""What the scheduler tells the event bus (job states, the outputs), and the hand-over to the main loop.

The bus is called on the main event loop only; the DAQ thread, the e-stop's threads and the
controller's outputs listener hand what they announce over with :meth:`Announcer.on_loop`.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from typing import Any

from daqctl.control import Outputs, RigController
from daqctl.service.events import EventBus
from daqctl.service.models import ErrorInfo, Job

log = logging.getLogger("daqctl.service")


class Announcer:
    """Announces jobs' states and the outputs on the bus; runs a callable on the main loop from any thread.

    Args:
        bus: Where state changes are announced.
    """

    def __init__(self, bus: EventBus) -> None:
        self.bus = bus
        self._loop: asyncio.AbstractEventLoop | None = None
        self._announced_outputs: Outputs | None = None

    def bind(self, loop: asyncio.AbstractEventLoop) -> None:
        """The main loop, where the bus is called (set as the service starts)."""
        self._loop = loop

    def on_loop(self, fn: Callable[..., object], *args: Any) -> None:
        """Run ``fn`` on the main loop (from any thread); dropped once the loop is gone (shutdown)."""
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        try:
            loop.call_soon_threadsafe(fn, *args)
        except RuntimeError:  # closed between the check and the call
            log.debug("main loop closed; announcement dropped")

    def follow_outputs(self, controller: RigController) -> None:
        """Announce the controller's outputs each time they change (the change is handed to the main loop)."""
        controller.on_outputs_change(lambda _state: self.on_loop(self._announce_outputs, controller))

    def _announce_outputs(self, controller: RigController) -> None:
        """What the outputs are known to be changed (a job started or ended, a late zero returned).

        Reads the state now rather than trusting the order the changes were handed over in.
        """
        state = controller.outputs
        if state != self._announced_outputs:
            self._announced_outputs = state
            self.bus.publish("outputs", {"outputs": state})

    def job(self, job: Job, *, by: str | None = None) -> None:
        """Log a job's new state and announce it (main loop; after the journal committed it)."""
        data: dict[str, Any] = {"id": job.id, "state": job.state}
        if job.error is not None:
            data["error"] = job.error.model_dump(mode="json")
        if job.summary is not None:
            data["outcome"] = job.summary.outcome
            data["pulses"] = job.summary.pulse_count
        log.info(
            "job %s",
            job.state,
            extra={
                "event": f"job.{job.state}",
                "job_id": job.id,
                **({"by": by} if by else {}),
                **({"code": job.error.code} if job.error else {}),
            },
        )
        self.bus.publish("job", data)

    def interlock(self, source: str, job_id: str | None, info: ErrorInfo) -> None:
        """Announce that an interlock refused a sequence (``source``: validate, submit or run)."""
        self.bus.publish("interlock", {"source": source, "job_id": job_id, **info.model_dump(mode="json")})

"""What a job's end means: the state and the error the journal records once it has played (or not).

One function of what is known when the job returns (its summary or its error, and whether a
cancel, a shutdown or an e-stop came meanwhile), so every way a job can end is read in one place.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from daqctl.errors import DaqctlError, DaqError, EStopLatched, InterlockTripped, SequenceError
from daqctl.models import SequenceSummary
from daqctl.service.errors import ServiceError
from daqctl.service.models import ErrorInfo, JobState
from daqctl.service.trajectories import multi_off_target_message, off_target_message

log = logging.getLogger("daqctl.service")


class NotStarted(ServiceError):
    """The job was stopped (cancel or shutdown) before the hardware was touched."""


@dataclass(frozen=True)
class Circumstances:
    """What happened around a job while it played.

    Attributes:
        cancelled: A cancel of it was asked for.
        stopping: The service is shutting down.
        estop_changed: An e-stop latched while it played (counted when latched).
        estop_reason: The latched e-stop's reason, if any.
    """

    cancelled: bool
    stopping: bool
    estop_changed: bool
    estop_reason: str | None


def _cancelled_running() -> ErrorInfo:
    return ErrorInfo(code="job.cancelled", message="cancelled while running; outputs zeroed")


def _interrupted() -> ErrorInfo:
    return ErrorInfo(code="service.interrupted", message="the service was stopped while this job played")


def verdict(
    job_id: str, summary: SequenceSummary | None, error: BaseException | None, around: Circumstances
) -> tuple[JobState, ErrorInfo | None]:
    """The final state of a job that returned ``summary`` (played) or raised ``error``."""
    if error is None:
        assert summary is not None
        return _of_summary(summary, around)
    return _of_error(job_id, error, around)


def _estop_info(around: Circumstances) -> ErrorInfo:
    return ErrorInfo(code="interlock.estop", message=f"aborted by the emergency stop ({around.estop_reason})")


def _of_summary(summary: SequenceSummary, around: Circumstances) -> tuple[JobState, ErrorInfo | None]:
    """A job that played to its end or was aborted while it played."""
    if summary.outcome == "completed":
        return "succeeded", None
    if summary.outcome == "off_target" and summary.trajectory is not None:
        return "failed", ErrorInfo(code="trajectory.off_target", message=off_target_message(summary.trajectory))
    if summary.outcome == "off_target" and summary.multi_trajectory is not None:
        message = multi_off_target_message(summary.multi_trajectory)
        return "failed", ErrorInfo(code="trajectory.off_target", message=message)
    if around.estop_changed:
        return "failed", _estop_info(around)
    if around.cancelled:
        return "cancelled", _cancelled_running()
    if around.stopping:
        return "interrupted", _interrupted()
    return "failed", ErrorInfo(code="job.aborted", message="the generation was aborted")


def _of_error(job_id: str, error: BaseException, around: Circumstances) -> tuple[JobState, ErrorInfo | None]:
    """A job that raised: refused, stopped before it played, or failed on the card."""
    if isinstance(error, NotStarted):
        return "cancelled", ErrorInfo(code="job.cancelled", message="cancelled before it played")
    if around.estop_changed and isinstance(error, (EStopLatched, DaqError)):
        return "failed", _estop_info(around)
    if around.cancelled and isinstance(error, DaqError):
        # An abort that lands between the card's start and the wait surfaces as a DaqError
        # from the driver's state check; the outputs are zero either way.
        return "cancelled", _cancelled_running()
    if around.stopping and isinstance(error, DaqError):
        return "interrupted", _interrupted()
    if isinstance(error, DaqctlError):
        if not isinstance(error, (SequenceError, InterlockTripped)):
            log.error("job failed: %s", error, extra={"event": "job.daq_error", "job_id": job_id, "code": error.code})
        return "failed", ErrorInfo.from_error(error)
    log.error(
        "job failed with an internal error", exc_info=error, extra={"event": "job.internal_error", "job_id": job_id}
    )
    return "failed", ErrorInfo(code="service.internal", message=f"internal error: {type(error).__name__}")

"""Cancelling one job: a queued one is dropped before it plays; a running one is aborted (0 V) and awaited."""

from __future__ import annotations

from daqctl.service._announcer import Announcer
from daqctl.service._runner import JobRunner
from daqctl.service.errors import JobNotCancellable, JobNotFound
from daqctl.service.journal import Journal
from daqctl.service.models import ErrorInfo, Job


class JobCancel:
    """Cancels jobs through the journal (queued) or the runner (running).

    Args:
        journal: Where the job's state is read and a queued job is cancelled.
        runner: Aborts the running job.
        announcer: Where a cancelled queued job is announced.
        wait_s: How long a cancel of a running job waits for it to end before it answers.
    """

    def __init__(self, journal: Journal, runner: JobRunner, announcer: Announcer, *, wait_s: float) -> None:
        self._journal = journal
        self._runner = runner
        self._announcer = announcer
        self._wait_s = wait_s

    async def cancel(self, job_id: str, *, by: str) -> Job:
        """Drop a queued job, or abort the running one (outputs to 0 V) and wait for it to end.

        Raises:
            JobNotFound: no such job.
            JobNotCancellable: it has already finished.
        """
        job = self._journal.get(job_id)
        if job is None:
            raise JobNotFound(f"no job {job_id!r}", code="job.not_found")
        if job.state == "queued":
            done = self._journal.finish(
                job_id,
                "cancelled",
                from_states=("queued",),
                error=ErrorInfo(code="job.cancelled", message=f"cancelled by {by} before it ran"),
            )
            if done is not None:
                self._announcer.job(done, by=by)
                return done
            job = self._journal.get(job_id)  # it started meanwhile
            assert job is not None
        if job.state == "running":
            self._runner.request_cancel(job_id, by=by)
            await self._runner.wait_ended(job_id, self._wait_s)
            final = self._journal.get(job_id)
            assert final is not None
            return final
        raise JobNotCancellable(f"job {job_id} has already finished ({job.state})", code="job.finished")

"""``/jobs``: submit, list, read and cancel jobs."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Header, Path, Query, Response

from api.dependencies import JsonBodyDep, OperatorDep, SchedulerDep, ViewerDep, json_body
from api.errors import ERROR_RESPONSES, JSON_BODY_RESPONSES
from daqctl.service.models import ErrorBody, Job, JobAccepted, JobList, JobState, SubmitRequest

router = APIRouter(prefix="/jobs", tags=["jobs"], responses=ERROR_RESPONSES)

JobId = Annotated[str, Path(description="job id (32 hex digits)", pattern=r"^[0-9a-f]{32}$")]
IdempotencyKey = Annotated[
    str | None,
    Header(
        alias="Idempotency-Key",
        min_length=1,
        max_length=200,
        pattern=r"^[\x21-\x7e]+$",
        description="same key + same body → the same job",
    ),
]


@router.post(
    "",
    status_code=202,
    summary="Queue a sequence or a trajectory (committed to the journal before the 202)",
    responses={
        409: {"model": ErrorBody, "description": "Idempotency-Key reused with another body"},
        **JSON_BODY_RESPONSES,
        429: {"model": ErrorBody, "description": "queue full, or too many submissions in flight for this token"},
    },
    openapi_extra=json_body(SubmitRequest),
)
async def submit_job(
    principal: OperatorDep,
    body: JsonBodyDep,
    response: Response,
    scheduler: SchedulerDep,
    idempotency_key: IdempotencyKey = None,
) -> JobAccepted:
    """Check the sequence now, in the submission lane's worker (again right before it plays), and queue it; a
    trajectory is planned now (an unreachable target is a 422) and again when it runs, from where the object is
    then."""
    job, created = await scheduler.submit(body, principal=principal, idempotency_key=idempotency_key)
    response.headers["Location"] = f"/api/v1/jobs/{job.id}"
    if not created:
        response.headers["Idempotent-Replayed"] = "true"
    return JobAccepted(id=job.id, state=job.state)


@router.get("", summary="Jobs, newest first")
async def list_jobs(
    scheduler: SchedulerDep,
    _: ViewerDep,
    state: Annotated[JobState | None, Query(description="only jobs in this state")] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: Annotated[int, Query(ge=0, le=10_000_000)] = 0,
) -> JobList:
    """A page of the journal."""
    jobs, total = scheduler.list_jobs(state=state, limit=limit, offset=offset)
    return JobList(jobs=jobs, total=total)


@router.get(
    "/{job_id}",
    summary="One job: state, timestamps, summary (incl. plate motion in simulation), error",
    responses={404: {"model": ErrorBody, "description": "no such job"}},
)
async def get_job(job_id: JobId, scheduler: SchedulerDep, _: ViewerDep) -> Job:
    """The journal's record of the job, with its sequence document."""
    return scheduler.get(job_id)


@router.post(
    "/{job_id}/cancel",
    summary="Drop a queued job, or abort the running one (outputs to 0 V)",
    responses={
        404: {"model": ErrorBody, "description": "no such job"},
        409: {"model": ErrorBody, "description": "the job has already finished"},
    },
)
async def cancel_job(job_id: JobId, scheduler: SchedulerDep, principal: OperatorDep) -> Job:
    """Answers once the job has ended (or after ``cancel_wait_s`` with its state then)."""
    return await scheduler.cancel(job_id, principal=principal)

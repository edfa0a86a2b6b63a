"""``/sequences/validate``: compile and check interlocks, nothing played."""

from __future__ import annotations

from fastapi import APIRouter

from api.dependencies import JsonBodyDep, PrincipalDep, SchedulerDep, json_body
from api.errors import ERROR_RESPONSES, JSON_BODY_RESPONSES
from daqctl.models import SequenceSummary
from daqctl.service.models import ErrorBody, JobRequest

router = APIRouter(prefix="/sequences", tags=["sequences"], responses=ERROR_RESPONSES)


@router.post(
    "/validate",
    summary="Compile + interlocks; the summary, or 422 with every problem located",
    responses={
        409: {"model": ErrorBody, "description": "the e-stop is latched"},
        **JSON_BODY_RESPONSES,
        429: {"model": ErrorBody, "description": "too many validations or submissions in flight for this token"},
    },
    openapi_extra=json_body(JobRequest),
)
async def validate_sequence(principal: PrincipalDep, body: JsonBodyDep, scheduler: SchedulerDep) -> SequenceSummary:
    """A viewer may validate: nothing reaches the hardware. Read and checked in the validation lane's worker."""
    return await scheduler.validate(body, principal=principal)

"""``/sequences/validate``: compile and check interlocks, nothing played."""

from __future__ import annotations

from fastapi import APIRouter

from api.dependencies import JobRequestDep, SchedulerDep, ViewerDep
from api.errors import ERROR_RESPONSES
from daqctl.models import SequenceSummary
from daqctl.service.models import ErrorBody

router = APIRouter(prefix="/sequences", tags=["sequences"], responses=ERROR_RESPONSES)


@router.post(
    "/validate",
    summary="Compile + interlocks; the summary, or 422 with every problem located",
    responses={409: {"model": ErrorBody, "description": "the e-stop is latched"}},
)
async def validate_sequence(_: ViewerDep, body: JobRequestDep, scheduler: SchedulerDep) -> SequenceSummary:
    """A viewer may validate: nothing reaches the hardware. (The token is checked before the body.)"""
    return await scheduler.validate(body.sequence)

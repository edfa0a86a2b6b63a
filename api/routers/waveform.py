"""``/sequences/waveform``: every coil's commanded current over time (the web page's plot), nothing played."""

from __future__ import annotations

from fastapi import APIRouter

from api.dependencies import JsonBodyDep, PrincipalDep, SchedulerDep, json_body
from api.errors import ERROR_RESPONSES, JSON_BODY_RESPONSES
from daqctl.sequences import Waveform
from daqctl.service.models import ErrorBody, JobRequest

router = APIRouter(prefix="/sequences", tags=["sequences"], responses=ERROR_RESPONSES)


@router.post(
    "/waveform",
    summary="Each coil's current over time (compiled, not checked against the interlocks)",
    responses={
        **JSON_BODY_RESPONSES,
        429: {"model": ErrorBody, "description": "too many validations or submissions in flight for this token"},
    },
    openapi_extra=json_body(JobRequest),
)
async def sequence_waveform(principal: PrincipalDep, body: JsonBodyDep, scheduler: SchedulerDep) -> Waveform:
    """The compiled sequence as points per coil (an envelope for long ones); 422 if it does not compile.

    It is not an interlock check (``/sequences/validate`` is): a sequence over a limit still
    has a waveform, which shows where it goes over. Read and compiled in the validation lane's worker.
    """
    return await scheduler.waveform(body, principal=principal)

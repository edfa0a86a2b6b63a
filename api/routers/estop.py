"""``/estop``: latch and reset the emergency stop."""

from __future__ import annotations

from fastapi import APIRouter

from api.dependencies import OperatorDep, PrincipalDep, SchedulerDep
from api.errors import ERROR_RESPONSES
from daqctl.service.models import ErrorBody, EStopRequest, EStopResult, ServiceStatus

#: ``POST /estop`` alone: the main port and the e-stop listener both serve it.
router = APIRouter(prefix="/estop", tags=["estop"], responses=ERROR_RESPONSES)
#: ``POST /estop/reset``: the main port only (a reset is no emergency).
reset_router = APIRouter(prefix="/estop", tags=["estop"], responses=ERROR_RESPONSES)


@router.post("", summary="Latch the e-stop: abort the running job, zero outputs, fail the queue")
async def estop(scheduler: SchedulerDep, principal: PrincipalDep, body: EStopRequest | None = None) -> EStopResult:
    """Any valid token. Answers once latched (memory and journal) and zeroed, or with ``outputs: unknown``."""
    return await scheduler.estop(body.reason if body is not None else None, principal=principal)


@reset_router.post(
    "/reset",
    summary="Clear the e-stop (operator); refused (409) until a zero succeeds",
    responses={409: {"model": ErrorBody, "description": "the outputs are not confirmed at 0 V"}},
)
async def reset_estop(scheduler: SchedulerDep, principal: OperatorDep) -> ServiceStatus:
    """Tries a zero first; held jobs run again after this."""
    return await scheduler.reset_estop(principal=principal)

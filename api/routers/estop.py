"""``/estop``: latch and reset the emergency stop."""

from __future__ import annotations

from fastapi import APIRouter

from api.dependencies import OperatorDep, PrincipalDep, SchedulerDep
from api.errors import ERROR_RESPONSES
from daqctl.service.models import EStopRequest, EStopResult, ServiceStatus

router = APIRouter(prefix="/estop", tags=["estop"], responses=ERROR_RESPONSES)


@router.post("", summary="Latch the e-stop: abort the running job, zero outputs, fail the queue")
async def estop(scheduler: SchedulerDep, principal: PrincipalDep, body: EStopRequest | None = None) -> EStopResult:
    """Any valid token; runs on the event loop so it never waits behind the thread pool or the queue."""
    return scheduler.estop(body.reason if body is not None else None, principal=principal)


@router.post("/reset", summary="Clear the e-stop (operator)")
async def reset_estop(scheduler: SchedulerDep, principal: OperatorDep) -> ServiceStatus:
    """Held jobs run again after this."""
    return scheduler.reset_estop(principal=principal)

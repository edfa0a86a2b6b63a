"""``/estop``: latch and reset the emergency stop."""

from __future__ import annotations

from fastapi import APIRouter, Request
from pydantic import ValidationError

from api.dependencies import OperatorDep, PrincipalDep, SchedulerDep, json_body
from api.errors import ERROR_RESPONSES
from daqctl.errors import JsonInputError
from daqctl.jsonio import loads_strict
from daqctl.service.checks import request_problems
from daqctl.service.models import ErrorBody, EStopRequest, EStopResult, ServiceStatus

#: ``POST /estop`` alone: the main port and the e-stop listener both serve it.
router = APIRouter(prefix="/estop", tags=["estop"], responses=ERROR_RESPONSES)
#: ``POST /estop/reset``: the main port only (a reset is no emergency).
reset_router = APIRouter(prefix="/estop", tags=["estop"], responses=ERROR_RESPONSES)


#: Longest e-stop body read, bytes (its one field, ``reason``, is at most 200 characters).
MAX_ESTOP_BODY_BYTES = 4096


def read_reason(request: Request, body: bytes) -> tuple[str | None, str | None]:
    """The body's ``reason``, or why the body was ignored: an e-stop is never refused for its body.

    The body goes through the same strict reader as every other (duplicate keys, NaN refused),
    but a body that cannot be read one way only is ignored, and named in the latched reason,
    instead of refusing the e-stop: what must not be ambiguous is what plays, and a stop plays
    nothing.
    """
    ignored = getattr(request.state, "body_ignored", None)
    if ignored is not None:
        return None, ignored
    if not body.strip():
        return None, None
    media = request.headers.get("content-type", "").partition(";")[0].strip().lower()
    if media != "application/json":
        return None, f"not application/json ({media or 'no Content-Type'})"
    if len(body) > MAX_ESTOP_BODY_BYTES:
        return None, f"larger than {MAX_ESTOP_BODY_BYTES} bytes"
    try:
        return EStopRequest.model_validate(loads_strict(body, "e-stop body"), strict=True).reason, None
    except JsonInputError as e:
        return None, "; ".join(e.lines())
    except ValidationError as e:
        return None, "; ".join(str(p) for p in request_problems(e.errors()))


@router.post(
    "",
    summary="Latch the e-stop: abort the running job, zero outputs, fail the queue (never refused)",
    openapi_extra=json_body(EStopRequest, required=False),
)
async def estop(request: Request, scheduler: SchedulerDep, principal: PrincipalDep) -> EStopResult:
    """Any valid token. Answers once latched (memory and journal) and zeroed, or with ``outputs: unknown``."""
    reason, ignored = read_reason(request, await request.body())
    if ignored is not None:
        reason = f"e-stop by {principal.name} (its body was ignored: {ignored})"
    return await scheduler.estop(reason, principal=principal)


@reset_router.post(
    "/reset",
    summary="Clear the e-stop (operator); refused (409) until a zero succeeds",
    responses={409: {"model": ErrorBody, "description": "the outputs are not confirmed at 0 V"}},
)
async def reset_estop(scheduler: SchedulerDep, principal: OperatorDep) -> ServiceStatus:
    """Tries a zero first; held jobs run again after this."""
    return await scheduler.reset_estop(principal=principal)

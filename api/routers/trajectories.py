"""``/trajectories``: plan a trajectory (steps, currents, predicted positions); nothing is played."""

from __future__ import annotations

from fastapi import APIRouter

from api.dependencies import PlanRequestDep, SchedulerDep, ViewerDep, json_body
from api.errors import ERROR_RESPONSES, JSON_BODY_RESPONSES
from daqctl.planner.models import Plan, PlanGeometry
from daqctl.planner.multi_models import MultiPlan
from daqctl.service.models import ErrorBody, PlanRequest

router = APIRouter(prefix="/trajectories", tags=["trajectories"], responses=ERROR_RESPONSES)


@router.post(
    "/plan",
    summary="Plan a trajectory: grid A* over the step table, correction steps, the sequence it compiles to",
    openapi_extra=json_body(PlanRequest),
    responses={
        **JSON_BODY_RESPONSES,
        422: {
            "model": ErrorBody,
            "description": "invalid trajectory, an unreachable target (the problem names it and what blocks it), "
            "no step table, or the interlocks refuse the planned sequence",
        },
    },
)
async def plan_trajectory(principal: ViewerDep, body: PlanRequestDep, scheduler: SchedulerDep) -> Plan | MultiPlan:
    """A viewer may plan: nothing reaches the hardware. The planned sequence is checked by the interlocks
    from the present thermal state, as ``/sequences/validate`` would. A document of several objects
    (``objects``) answers a plan of several (``"kind": "multi"``: each object's steps, the windows)."""
    plan = await scheduler.plan(body.trajectory)
    if plan.sequence is not None:
        await scheduler.validate_document(plan.sequence, principal=principal)
    return plan


@router.post(
    "/geometry",
    summary="The reachable area and the inflated obstacles a plan of this trajectory keeps to (no plan is made)",
    openapi_extra=json_body(PlanRequest),
    responses={
        **JSON_BODY_RESPONSES,
        422: {"model": ErrorBody, "description": "invalid trajectory, or no conveyed object on the rig"},
    },
)
async def trajectory_geometry(principal: ViewerDep, body: PlanRequestDep, scheduler: SchedulerDep) -> PlanGeometry:
    """What the planner would keep to, as it computes it: the page draws it before a plan and after a
    failed one (a plan answers the same in ``boundary_um`` and ``inflated_obstacles``)."""
    return scheduler.geometry(body.trajectory)

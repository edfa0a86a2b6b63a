"""``/status``: what the rig is doing now."""

from __future__ import annotations

from fastapi import APIRouter

from api.dependencies import SchedulerDep, ViewerDep
from api.errors import ERROR_RESPONSES
from daqctl.service.models import ServiceStatus

router = APIRouter(tags=["status"], responses=ERROR_RESPONSES)


@router.get("/status", summary="Backend, rig, e-stop, running job, queue, I²t headroom, corners, plate")
async def get_status(scheduler: SchedulerDep, _: ViewerDep) -> ServiceStatus:
    """Read on the event loop (no hardware call), so it answers while a sequence plays."""
    return scheduler.status()

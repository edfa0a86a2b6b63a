"""``/positions``: where the object is, posted by a camera process; closed-loop trajectories wait for it."""

from __future__ import annotations

import time

from fastapi import APIRouter

from api.dependencies import CameraDep, PositionRequestDep, TrajectoriesDep, ViewerDep, json_body
from api.errors import ERROR_RESPONSES, JSON_BODY_RESPONSES
from daqctl.execution.positions import PositionReading
from daqctl.service.models import PositionReport, PositionRequest
from daqctl.service.trajectories import TrajectoryService

router = APIRouter(prefix="/positions", tags=["trajectories"], responses=ERROR_RESPONSES)


def _report(trajectories: TrajectoryService, r: PositionReading | None) -> PositionReport:
    return PositionReport(
        position_um=list(r.position_um) if r is not None else None,
        by=r.by if r is not None else None,
        age_s=max(0.0, time.monotonic() - r.t_s) if r is not None else None,
        source="posted" if trajectories.source is trajectories.board else "simulated camera",
    )


@router.post(
    "",
    summary="Post the object's measured position (a camera process: camera or operator role)",
    responses=JSON_BODY_RESPONSES,
    openapi_extra=json_body(PositionRequest),
)
async def post_position(
    principal: CameraDep, body: PositionRequestDep, trajectories: TrajectoriesDep
) -> PositionReport:
    """Recorded with the time it came in; a closed loop waiting for a fresh position takes it at once."""
    r = trajectories.board.post((body.position_um[0], body.position_um[1]), by=principal.name)
    return _report(trajectories, r)


@router.get("", summary="The last known position (the simulated camera, or the last one posted)")
async def get_position(_: ViewerDep, trajectories: TrajectoriesDep) -> PositionReport:
    """On the simulator (unless positions are posted) a camera reading now."""
    return _report(trajectories, trajectories.source.latest())

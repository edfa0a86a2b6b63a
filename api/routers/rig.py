"""``/rig``: the array's layout (actuators, coils, channels, plate), for live views such as the web page."""

from __future__ import annotations

from fastapi import APIRouter

from api.dependencies import SchedulerDep, ViewerDep
from api.errors import ERROR_RESPONSES
from daqctl.planner.geometry import rig_object_um, workspace_for
from daqctl.rig import Rig
from daqctl.service.models import RigActuator, RigCoil, RigInfo

router = APIRouter(tags=["rig"], responses=ERROR_RESPONSES)


def rig_info(rig: Rig) -> RigInfo:
    """What a view needs to draw the array: positions, coils and their limits, the plate if simulated."""
    coils_of: dict[str, list[str]] = {a.id: [] for a in rig.array.actuators}
    for coil in rig.coils:
        coils_of.setdefault(coil.actuator, []).append(coil.name)
    coils = []
    for coil in rig.coils:
        limit = rig.coil_limits(coil.name).max_current_a
        conv = rig.converter_by_channel[coil.channel] if coil.channel is not None else None
        if conv is not None:
            limit = min(limit, conv.max_current_a)
        coils.append(
            RigCoil(
                name=coil.name,
                channel=coil.channel,
                sign=coil.sign,
                max_current_a=limit,
                gain_a_per_v=conv.gain_a_per_v if conv is not None else None,
                offset_a=conv.offset_a if conv is not None else None,
            )
        )
    physics = rig.physics
    return RigInfo(
        name=rig.name,
        description=rig.description,
        channels=list(rig.daq.channels),
        pitch_mm=rig.array.pitch_mm,
        stroke_mm=physics.geometry.stroke_mm if physics is not None else None,
        actuators=[
            RigActuator(id=a.id, position_mm=list(a.position_mm), coils=coils_of[a.id]) for a in rig.array.actuators
        ],
        coils=coils,
        max_duty=rig.limits.max_duty,
        plate_size_mm=list(physics.plate.size_mm) if physics is not None else None,
        plate_start_mm=_plate_start(rig) if physics is not None else None,
        reachable_um=_reachable(rig),
    )


def _reachable(rig: Rig) -> list[float] | None:
    """The planner's reachable area of the rig's conveyed object (what the rig view draws dashed)."""
    obj = rig_object_um(rig)
    return list(workspace_for(rig, obj).boundary_um) if obj is not None else None


def _plate_start(rig: Rig) -> list[float]:
    """The plate's centre at the start: the rig's, else the centre of the actuators (as the simulator does)."""
    assert rig.physics is not None
    if rig.physics.plate.start_center_mm is not None:
        return list(rig.physics.plate.start_center_mm)
    xs = [a.position_mm[0] for a in rig.array.actuators]
    ys = [a.position_mm[1] for a in rig.array.actuators]
    return [sum(xs) / len(xs), sum(ys) / len(ys)]


@router.get("/rig", summary="The array's layout: actuators, coils, channels, limits, plate (simulator)")
async def rig(scheduler: SchedulerDep, _: ViewerDep) -> RigInfo:
    """From the rig file the service was started with."""
    return rig_info(scheduler.controller.rig)

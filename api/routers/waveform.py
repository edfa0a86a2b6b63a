"""``/sequences/waveform``: every coil's commanded current over time (the web page's plot), nothing played."""

from __future__ import annotations

import asyncio

from fastapi import APIRouter

from api.dependencies import JobRequestDep, SchedulerDep, ViewerDep
from api.errors import ERROR_RESPONSES
from daqctl.service.budget import check_budget
from daqctl.waveform import Waveform, waveform

router = APIRouter(prefix="/sequences", tags=["sequences"], responses=ERROR_RESPONSES)


@router.post("/waveform", summary="Each coil's current over time (compiled, not checked against the interlocks)")
async def sequence_waveform(_: ViewerDep, body: JobRequestDep, scheduler: SchedulerDep) -> Waveform:
    """The compiled sequence as points per coil (an envelope for long ones); 422 if it does not compile.

    It is not an interlock check (``/sequences/validate`` is): a sequence over a limit still
    has a waveform, which shows where it goes over.
    """
    controller = scheduler.controller
    limits = scheduler.limits
    check_budget(body.sequence, controller.rig, max_duration_s=limits.max_sequence_s, max_segments=limits.max_segments)

    def build() -> Waveform:
        return waveform(controller.compile(body.sequence))

    return await asyncio.to_thread(build)

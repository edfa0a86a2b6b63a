"""``/events``: Server-Sent Events of job state changes, e-stops and interlock trips."""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import APIRouter, Header
from fastapi.responses import StreamingResponse

from api.dependencies import BusDep, SettingsDep, ViewerDep
from api.errors import ERROR_RESPONSES
from daqctl.service.events import Subscription

router = APIRouter(tags=["events"], responses=ERROR_RESPONSES)

#: A stream ends after this long; the client reconnects with Last-Event-ID and misses nothing.
MAX_STREAM_S = 3600.0


async def _frames(sub: Subscription, keepalive_s: float) -> AsyncIterator[str]:
    try:
        yield "retry: 2000\n: connected\n\n"
        end = time.monotonic() + MAX_STREAM_S
        while time.monotonic() < end:
            try:
                ev = await asyncio.wait_for(sub.queue.get(), timeout=keepalive_s)
            except TimeoutError:
                yield ": keepalive\n\n"
                continue
            if ev is None:
                return
            yield ev.sse()
    finally:
        sub.close()


@router.get(
    "/events",
    summary="Live events (text/event-stream): job, estop, estop_reset, interlock",
    response_class=StreamingResponse,
    responses={
        200: {
            "content": {"text/event-stream": {"schema": {"type": "string"}}},
            "description": "an endless stream of events",
        }
    },
)
async def events(
    bus: BusDep,
    settings: SettingsDep,
    _: ViewerDep,
    last_event_id: Annotated[str | None, Header(alias="Last-Event-ID", max_length=20)] = None,
) -> StreamingResponse:
    """Each event is ``id``, ``event`` (kind) and ``data`` (JSON); comments keep idle links open."""
    after = int(last_event_id) if last_event_id is not None and last_event_id.isdigit() else None
    sub = bus.subscribe(after)
    return StreamingResponse(
        _frames(sub, settings.sse_keepalive_s),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )

"""``/events``: Server-Sent Events of job state changes, e-stops, interlock trips and (on request) status.

The framing is FastAPI's own; the documented schema is built from the same pydantic models as the payloads, so a
client can check every event it reads. The optional ``status`` event gives the web page a live view without
polling. How: docs/internals/client.md."""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator
from typing import Annotated, Any

from fastapi import APIRouter, Query
from fastapi.sse import EventSourceResponse, ServerSentEvent
from pydantic import BaseModel
from pydantic.json_schema import models_json_schema

from api.dependencies import BusDep, LastEventIdDep, SchedulerDep, SettingsDep, ViewerDep
from api.errors import ERROR_RESPONSES
from daqctl.service.events import Subscription
from daqctl.service.models import (
    EStopEvent,
    EStopResetEvent,
    InterlockEvent,
    JobEvent,
    OutputsEvent,
    ServiceStatus,
    TrajectoryEvent,
    TrajectoryWindowsEvent,
)
from daqctl.service.scheduler import Scheduler

router = APIRouter(tags=["events"], responses=ERROR_RESPONSES)

#: Milliseconds the browser waits before it reconnects (the ``retry:`` of the first event).
RETRY_MS = 2000

#: Kind of event → the model of its ``data``, and whether it carries an ``id`` (replayable).
EVENT_KINDS: dict[str, tuple[type[BaseModel], bool]] = {
    "job": (JobEvent, True),
    "estop": (EStopEvent, True),
    "estop_reset": (EStopResetEvent, True),
    "outputs": (OutputsEvent, True),
    "interlock": (InterlockEvent, True),
    "trajectory": (TrajectoryEvent, True),
    "trajectory_windows": (TrajectoryWindowsEvent, True),
    "status": (ServiceStatus, False),
}


def event_item_schema(ref_template: str = "#/components/schemas/{model}") -> tuple[dict[str, Any], dict[str, Any]]:
    """The ``itemSchema`` of the stream and the component schemas it refers to.

    Returns:
        ``(item_schema, components)``: one ``oneOf`` branch per kind, each fixing ``event`` and
        giving ``data`` as JSON with the payload's schema; the components to merge into the
        document's ``components.schemas``.
    """
    _, top = models_json_schema(
        [(model, "serialization") for model, _ in EVENT_KINDS.values()], ref_template=ref_template
    )
    components: dict[str, Any] = dict(top.get("$defs", {}))
    branches = []
    for kind, (model, replayable) in EVENT_KINDS.items():
        branch: dict[str, Any] = {
            "type": "object",
            "properties": {
                "event": {"const": kind},
                "data": {
                    "type": "string",
                    "contentMediaType": "application/json",
                    "contentSchema": {"$ref": ref_template.format(model=model.__name__)},
                },
                "id": {"type": "string", "pattern": "^[0-9]+$"},
                "retry": {"type": "integer", "minimum": 0},
            },
            "required": ["event", "data", *(["id"] if replayable else [])],
        }
        branches.append(branch)
    return {"oneOf": branches}, components


def document_event_stream(openapi: dict[str, Any], path: str) -> None:
    """Put the event schema into an OpenAPI document built by FastAPI (in place)."""
    item_schema, components = event_item_schema()
    content = openapi["paths"][path]["get"]["responses"]["200"]["content"]["text/event-stream"]
    content.clear()
    content["itemSchema"] = item_schema
    schemas = openapi.setdefault("components", {}).setdefault("schemas", {})
    for name, schema in components.items():
        schemas.setdefault(name, schema)


#: How long one status snapshot serves every stream that asks for one (s): see :meth:`Scheduler.shared_status`.
STATUS_SHARE_S = 0.05


def _status_event(scheduler: Scheduler) -> ServerSentEvent:
    return ServerSentEvent(event="status", data=scheduler.shared_status(STATUS_SHARE_S))


async def _stream(
    sub: Subscription,
    scheduler: Scheduler,
    *,
    keepalive_s: float,
    max_stream_s: float,
    status_s: float | None,
) -> AsyncIterator[ServerSentEvent]:
    """The frames of one stream: the replay first, then live events, status snapshots and keepalives.

    Why the replay is sent in full even past ``max_stream_s``: a client that reconnects with
    ``Last-Event-ID`` must get what it missed; a window that ended halfway through the replay
    would hand it the same gap again on its next reconnect (on a loaded PC, where each status
    snapshot can take tens of ms, a short window did end that way). Why one status snapshot
    after the replay rather than one after each replayed event: they would all show the same
    present state.
    """
    try:
        yield ServerSentEvent(comment="connected", retry=RETRY_MS)
        backlog = sub.queue.qsize()  # what subscribe() primed: the replay
        end = time.monotonic() + max_stream_s
        last_status: dict[str, Any] | None = None
        next_status = time.monotonic()
        next_keepalive = time.monotonic() + keepalive_s
        while True:
            now = time.monotonic()
            if status_s is not None and now >= next_status and backlog == 0:
                next_status = now + status_s
                ev = _status_event(scheduler)
                if ev.data != last_status:
                    last_status = ev.data
                    next_keepalive = now + keepalive_s
                    yield ev
            if now >= end and backlog == 0:
                return
            if backlog > 0:
                backlog -= 1
                item = sub.queue.get_nowait()  # already queued: never waits
            else:
                wake = min(end, next_keepalive, next_status if status_s is not None else end)
                try:
                    item = await asyncio.wait_for(sub.queue.get(), timeout=max(0.0, wake - time.monotonic()))
                except TimeoutError:
                    if time.monotonic() >= next_keepalive:
                        next_keepalive = time.monotonic() + keepalive_s
                        yield ServerSentEvent(comment="keepalive")
                    continue
            if item is None:
                return
            next_keepalive = time.monotonic() + keepalive_s
            yield ServerSentEvent(id=str(item.id), event=item.kind, data=item.data)
            if status_s is not None:
                next_status = time.monotonic()  # a state change: show its effect on the rig at once
    finally:
        sub.close()


@router.get(
    "/events",
    summary="Live events (text/event-stream): job, estop, estop_reset, interlock; status on request",
    response_class=EventSourceResponse,
    responses={200: {"description": "a stream of events, ended by the server after sse_max_stream_s"}},
)
async def events(
    bus: BusDep,
    scheduler: SchedulerDep,
    settings: SettingsDep,
    _: ViewerDep,
    last_event_id: LastEventIdDep,
    status_ms: Annotated[
        int | None,
        Query(
            ge=100,
            le=60_000,
            description="also send a `status` event (the body of GET /status) at most this often, when it changed",
        ),
    ] = None,
) -> AsyncIterator[ServerSentEvent]:
    """Each event is ``id``, ``event`` (kind) and ``data`` (JSON); comments keep idle links open.

    ``Last-Event-ID`` replays the events after it that are still in the history (the last 1000).
    """
    sub = bus.subscribe(last_event_id)
    async for ev in _stream(
        sub,
        scheduler,
        keepalive_s=settings.sse_keepalive_s,
        max_stream_s=settings.sse_max_stream_s,
        status_s=status_ms / 1000.0 if status_ms is not None else None,
    ):
        yield ev

"""The app factory and the uvicorn runner behind ``daqctl serve``.

Shutdown: on SIGTERM/SIGINT the running job is aborted at once (outputs to 0 V)
and the event streams end, then uvicorn drains the open requests and the
lifespan closes the controller (0 V again) and marks the journal clean. A crash
or ``kill -9`` skips all that; the next start then zeros the outputs first and
comes up with the e-stop latched (see :meth:`Scheduler.start`).
"""

from __future__ import annotations

import asyncio
import gc
import logging
import sys
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from types import FrameType
from typing import Any

import uvicorn
from fastapi import FastAPI
from pydantic.json_schema import models_json_schema

from api.container import Container, open_container
from api.dependencies import BODY_MODELS
from api.errors import install_error_handlers
from api.estop_listener import SWITCH_INTERVAL_S, start_listener
from api.metrics import Metrics
from api.middleware import RequestMiddleware
from api.routers import (
    estop,
    events,
    health,
    jobs,
    metrics,
    openapi,
    positions,
    rig,
    sequences,
    session,
    status,
    trajectories,
    ui,
    waveform,
)
from api.settings import ServiceSettings
from daqctl.errors import DaqctlError
from daqctl.rig import load_rig
from daqctl.service.logs import configure_logging

log = logging.getLogger("daqctl.api")

API_PREFIX = "/api/v1"


def create_app(settings: ServiceSettings) -> FastAPI:
    """The FastAPI app; the service itself is built when the app starts (lifespan).

    Args:
        settings: What to serve: rig, backend, state directory, tokens, limits.
    """

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        container = await open_container(settings)
        try:
            listener = await start_listener(settings, container, app.state.metrics, API_PREFIX)
        except BaseException:
            await container.close()
            raise
        app.state.container = container
        app.state.estop_listener = listener
        app.state.metrics.attach(container.scheduler)
        # What start-up built (the app, the schemas, numba, the rig) lives as long as the process:
        # out of the collector's sight, a full collection no longer stops every thread, the e-stop
        # listener's too, for the 0.1 s it takes to walk ~140 000 objects.
        gc.collect()
        gc.freeze()
        try:
            yield
        finally:
            app.state.container = None
            listener.stop()
            app.state.estop_listener = None
            await container.close()
            app.state.metrics.attach(None)

    app = FastAPI(
        title="daqctl",
        summary="Control service for stick-slip micro-conveyors on an NI PCI-6733",
        version="1",
        lifespan=lifespan,
        # Every route but health needs a token, the schema too (served by the openapi router);
        # the browsable docs would fetch it without one, so they are off.
        openapi_url=None,
        docs_url=None,
        redoc_url=None,
    )
    app.state.settings = settings
    app.state.container = None
    app.state.estop_listener = None
    app.state.metrics = Metrics()
    install_error_handlers(app)
    for r in (
        health.router,
        session.router,
        status.router,
        rig.router,
        sequences.router,
        waveform.router,
        jobs.router,
        trajectories.router,
        positions.router,
        estop.router,
        estop.reset_router,
        events.router,
    ):
        app.include_router(r, prefix=API_PREFIX)
    app.include_router(metrics.router)
    app.include_router(openapi.router)
    app.include_router(ui.router)
    _document_event_stream(app)
    app.add_middleware(
        RequestMiddleware, max_body_bytes=settings.max_body_bytes, metrics=app.state.metrics, api_prefix=API_PREFIX
    )
    return app


def _document_event_stream(app: FastAPI) -> None:
    """Build the schema once with the event stream's ``itemSchema`` (one branch per kind of event)."""
    build = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = build()
            events.document_event_stream(schema, f"{API_PREFIX}/events")
            _document_bodies(schema)
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]  # FastAPI's documented way to customise the schema


def _document_bodies(schema: dict[str, Any]) -> None:
    """The schemas of the bodies the routes read themselves (``json_body``), as components."""
    _, top = models_json_schema(
        [(model, "validation") for model in BODY_MODELS], ref_template="#/components/schemas/{model}"
    )
    components = schema.setdefault("components", {}).setdefault("schemas", {})
    for name, definition in top.get("$defs", {}).items():
        components.setdefault(name, definition)


class _Server(uvicorn.Server):
    """uvicorn, plus: abort the running job the moment the signal arrives, not after the drain."""

    def __init__(self, config: uvicorn.Config, app: FastAPI) -> None:
        super().__init__(config)
        self._app = app
        self._loop: asyncio.AbstractEventLoop | None = None

    async def serve(self, sockets: list[object] | None = None) -> None:  # type: ignore[override]  # keep the loop
        self._loop = asyncio.get_running_loop()
        await super().serve(sockets)  # type: ignore[arg-type]  # uvicorn types sockets as list[socket]

    def handle_exit(self, sig: int, frame: FrameType | None) -> None:
        container: Container | None = getattr(self._app.state, "container", None)
        if container is not None and self._loop is not None:
            self._loop.call_soon_threadsafe(container.begin_shutdown)
        super().handle_exit(sig, frame)
        # uvicorn re-raises the signal after a graceful shutdown (exit status 143); the shutdown
        # here *is* the handling of it, so run() returns 0 to its caller instead.
        self._captured_signals.clear()


def run(settings: ServiceSettings) -> int:
    """Serve until SIGTERM/SIGINT; returns the process exit code (0 clean, 2 bad config, 1 failed start)."""
    configure_logging(settings.log_level, settings.log_format)
    # A thread waiting for the interpreter lock (the e-stop listener's) gets it within this.
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    try:
        load_rig(settings.rig_path)  # fail fast with the rig's own message, before binding a port
    except DaqctlError as e:
        log.error("cannot start: %s", e, extra={"event": "service.config_error", "code": e.code})
        return 2
    app = create_app(settings)
    config = uvicorn.Config(
        app,
        host=settings.host,
        port=settings.port,
        log_config=None,
        access_log=False,
        lifespan="on",
        timeout_graceful_shutdown=5,
        server_header=False,
    )
    server = _Server(config, app)
    log.info(
        "starting on http://%s:%d",
        settings.host,
        settings.port,
        extra={"event": "service.starting", "host": settings.host, "port": settings.port},
    )
    server.run()
    return 0 if server.started else 1

"""The e-stop's own listener: a second uvicorn server on its own port, thread and event loop.

Why: on one event loop an e-stop waits its turn behind whatever the loop has in hand. With
50 connections reading ``/status`` it took ≈ 35 ms end to end against ≈ 3 ms idle, and a large
body being read or a burst of submissions makes it worse. Admission control on the main loop
(refusing ordinary requests beyond a limit) only shortens that queue and costs readers their
answers; a separate listener removes the queue. Its socket is accepted, read and answered by a
loop that serves nothing else, so an e-stop competes with ordinary traffic only for the
interpreter lock, never for a place in a queue; the service shortens the interpreter's switch
interval (:data:`SWITCH_INTERVAL_S`) so that a thread waiting for that lock gets it within a
fraction of a millisecond instead of 5 ms.

The listener serves ``POST /api/v1/estop`` and nothing else, with the same bearer tokens, error
bodies, body limit and access log as the main port. The main port keeps its own ``POST
/api/v1/estop`` (same handler) as the fallback; ``GET /api/v1/health`` advertises this one as
``estop_url``. The web page is served from the main port, another origin: the listener answers
its CORS preflight (``Access-Control-Max-Age`` 600 s, so the browser need not ask again before
each press) for the origins of the main port, and the page's Content-Security-Policy lists it
in ``connect-src``.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time

import uvicorn
from fastapi import FastAPI
from starlette.middleware.cors import CORSMiddleware

from api.container import Container
from api.errors import install_error_handlers
from api.metrics import Metrics
from api.middleware import RequestMiddleware
from api.routers import estop
from api.settings import ServiceSettings

log = logging.getLogger("daqctl.api")

#: The interpreter's switch interval while the service runs, s (CPython's default is 5 ms): how
#: long a thread that wants the interpreter lock waits before the holder is asked to let go.
#: Each hop of an e-stop through the listener's loop (wake-up, read, journal commit, answer) may
#: wait that long once; at 0.2 ms the whole path stays within a few milliseconds under load.
SWITCH_INTERVAL_S = 0.0002
#: How long starting the listener may take before the service refuses to start, s.
START_TIMEOUT_S = 20.0
#: Browsers may cache the answer to a preflight this long, s (Chromium caps it at 2 h).
PREFLIGHT_MAX_AGE_S = 600


def main_origins(settings: ServiceSettings) -> list[str]:
    """The origins the web page can be served from on the main port (CORS allow-list of the listener)."""
    if settings.estop_allow_origins is not None:
        return list(settings.estop_allow_origins)
    hosts = {"127.0.0.1", "localhost"}
    if settings.host not in ("0.0.0.0", "::", ""):
        hosts.add(settings.host)
    return sorted(f"http://{h}:{settings.port}" for h in hosts)


def create_estop_app(settings: ServiceSettings, container: Container, metrics: Metrics, api_prefix: str) -> FastAPI:
    """The listener's app: ``POST {api_prefix}/estop`` on the service's own container."""
    app = FastAPI(title="daqctl e-stop", openapi_url=None, docs_url=None, redoc_url=None)
    app.state.settings = settings
    app.state.container = container
    app.state.metrics = metrics
    install_error_handlers(app)
    app.include_router(estop.router, prefix=api_prefix)
    app.add_middleware(
        RequestMiddleware, max_body_bytes=settings.max_body_bytes, metrics=metrics, api_prefix=api_prefix
    )
    # Outermost: a preflight is answered before authentication, and every answer (a 401 too)
    # carries the headers the page needs to read it.
    app.add_middleware(
        CORSMiddleware,
        allow_origins=main_origins(settings),
        allow_methods=["POST"],
        allow_headers=["Authorization", "Content-Type"],
        max_age=PREFLIGHT_MAX_AGE_S,
    )
    return app


class EStopListener:
    """The e-stop listener's uvicorn server on a daemon thread with its own event loop.

    Args:
        settings: The service's settings (host, ``estop_port``, tokens' limits).
        container: The running service (the same scheduler and tokens as the main port).
        metrics: The app's metrics (e-stop latency shows under its route).
        api_prefix: ``/api/v1``.
    """

    def __init__(self, settings: ServiceSettings, container: Container, metrics: Metrics, api_prefix: str) -> None:
        self.settings = settings
        self.app = create_estop_app(settings, container, metrics, api_prefix)
        self.api_prefix = api_prefix
        config = uvicorn.Config(
            self.app,
            host=settings.host,
            port=settings.resolved_estop_port(),
            log_config=None,
            access_log=False,
            lifespan="off",
            server_header=False,
            # the e-stop is one small request: a flood of them must not grow without bound
            limit_concurrency=64,
            timeout_graceful_shutdown=2,
        )
        self._server = uvicorn.Server(config)
        self._thread: threading.Thread | None = None
        self.port: int | None = None

    def start(self) -> None:
        """Bind and serve; returns once the socket listens.

        Raises:
            RuntimeError: the port could not be bound (it is in use) or the server did not start.
        """
        self._thread = threading.Thread(target=self._run, name="daqctl-estop-listener", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + START_TIMEOUT_S
        while not self._server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError(
                    f"the e-stop listener could not serve on {self.settings.host}:"
                    f"{self.settings.resolved_estop_port()} (see the log; set estop_port)"
                )
            time.sleep(0.01)
        self.port = int(self._server.servers[0].sockets[0].getsockname()[1])
        log.info(
            "e-stop listener on http://%s:%d%s/estop",
            self.settings.host,
            self.port,
            self.api_prefix,
            extra={"event": "estop.listener", "port": self.port},
        )

    def _run(self) -> None:
        try:
            self._server.run()
        except BaseException:  # reported by start() (or, later, in the log)
            log.exception("the e-stop listener stopped", extra={"event": "estop.listener_failed"})

    def origin(self, host: str) -> str:
        """The listener's origin for a client that reached the main port as ``host``."""
        return f"http://{host}:{self.port}"

    def url(self, host: str) -> str:
        """The e-stop URL for a client that reached the main port as ``host``."""
        return f"{self.origin(host)}{self.api_prefix}/estop"

    def stop(self) -> None:
        """Stop serving (bounded)."""
        self._server.should_exit = True
        if self._thread is not None:
            self._thread.join(timeout=5.0)


async def start_listener(
    settings: ServiceSettings, container: Container, metrics: Metrics, api_prefix: str
) -> EStopListener:
    """Start the listener from the main loop without blocking it."""
    listener = EStopListener(settings, container, metrics, api_prefix)
    await asyncio.to_thread(listener.start)
    return listener

"""``/health``: liveness, the one route without a token (for systemd, load balancers, the web page)."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

from fastapi import APIRouter

from daqctl.service.models import Health

router = APIRouter(tags=["health"])


def _version() -> str:
    try:
        return version("daqctl")
    except PackageNotFoundError:
        return "0+unknown"


@router.get("/health", summary="Liveness (no token needed)")
async def health() -> Health:
    """Answer as long as the event loop runs."""
    return Health(version=_version())

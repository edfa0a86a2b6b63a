"""``/metrics``: Prometheus text format (a viewer token; Prometheus sends it as ``bearer_token``)."""

from __future__ import annotations

from fastapi import APIRouter, Response

from api.dependencies import MetricsDep, ViewerDep
from api.errors import ERROR_RESPONSES
from api.metrics import CONTENT_TYPE

router = APIRouter(tags=["metrics"], responses=ERROR_RESPONSES)


@router.get(
    "/metrics",
    summary="Prometheus metrics",
    response_class=Response,
    responses={200: {"content": {"text/plain": {"schema": {"type": "string"}}}}},
)
async def metrics(m: MetricsDep, _: ViewerDep) -> Response:
    """Jobs by state, pulses played, e-stops, interlock trips, request latency."""
    return Response(m.render(), media_type=CONTENT_TYPE)

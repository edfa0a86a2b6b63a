"""``/openapi.json``: the API's schema, behind a viewer token like every route but health."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request

from api.dependencies import ViewerDep
from api.errors import ERROR_RESPONSES

router = APIRouter(tags=["meta"], responses=ERROR_RESPONSES)


@router.get("/openapi.json", summary="OpenAPI 3 schema of this API", include_in_schema=False)
async def openapi(request: Request, _: ViewerDep) -> dict[str, Any]:
    """FastAPI builds (and caches) the schema from the routers."""
    schema: dict[str, Any] = request.app.openapi()
    return schema

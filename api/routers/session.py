"""``/whoami``: who a token belongs to and its role (the web page's sign-in asks this)."""

from __future__ import annotations

from fastapi import APIRouter

from api.dependencies import PrincipalDep
from api.errors import ERROR_RESPONSES
from daqctl.service.models import WhoAmI

router = APIRouter(tags=["session"], responses=ERROR_RESPONSES)


@router.get("/whoami", summary="The token's name and role (401 for a wrong token)")
async def whoami(principal: PrincipalDep) -> WhoAmI:
    """Any valid token; the page shows the controls its role may use."""
    return WhoAmI(name=principal.name, role=principal.role)

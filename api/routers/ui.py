"""``/`` and ``/ui/*``: the control page, served from files inside the installed package.

No build step, no CDN: the page is plain HTML, CSS and JavaScript modules shipped as package data
(``api/ui``), read once at start-up. The Content-Security-Policy keeps every request the page makes
on this host (``'self'``), plus the e-stop listener when the service advertises one.
"""

from __future__ import annotations

from importlib import resources

from fastapi import APIRouter, Path, Request, Response
from starlette.exceptions import HTTPException as StarletteHTTPException

router = APIRouter(include_in_schema=False)

_MEDIA_TYPES = {
    ".html": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".svg": "image/svg+xml",
}


def _load_assets() -> dict[str, bytes]:
    folder = resources.files("api.ui")
    out: dict[str, bytes] = {}
    for entry in folder.iterdir():
        name = entry.name
        if entry.is_file() and any(name.endswith(ext) for ext in _MEDIA_TYPES):
            out[name] = entry.read_bytes()
    return out


#: name → bytes, read once: the page is part of the installed package, not of the state directory.
ASSETS = _load_assets()


def page_headers(extra_connect_src: str = "") -> dict[str, str]:
    """Security headers of the page: nothing from another origin, never framed, no referrer."""
    connect = f"'self' {extra_connect_src}".strip()
    return {
        "Content-Security-Policy": (
            "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
            f"connect-src {connect}; base-uri 'none'; form-action 'none'; frame-ancestors 'none'"
        ),
        "X-Content-Type-Options": "nosniff",
        "Referrer-Policy": "no-referrer",
        "X-Frame-Options": "DENY",
        "Cache-Control": "no-cache",
    }


def _asset(name: str, extra_connect_src: str = "") -> Response:
    body = ASSETS.get(name)
    suffix = name[name.rfind(".") :] if "." in name else ""
    if body is None or suffix not in _MEDIA_TYPES:
        # The same answer as an unknown route (api.errors translates it).
        raise StarletteHTTPException(404, f"no file {name!r} in the web page")
    return Response(body, media_type=_MEDIA_TYPES[suffix], headers=page_headers(extra_connect_src))


@router.get("/")
async def index(request: Request) -> Response:
    """The control page (it signs in with a token, then talks to ``/api/v1`` and the e-stop listener)."""
    listener = getattr(request.app.state, "estop_listener", None)
    estop_origin = listener.origin(request.url.hostname or "127.0.0.1") if listener is not None else ""
    return _asset("index.html", estop_origin)


@router.get("/ui/{name}")
async def asset(name: str = Path(pattern=r"^[a-z0-9_-]+\.(js|css|svg)$")) -> Response:
    """One of the page's scripts, style sheets or images."""
    return _asset(name)

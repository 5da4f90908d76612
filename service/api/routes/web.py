"""The web page at / and its two assets, shipped as package data in :mod:`service.web`.

The page holds no data: its script calls the public API with the key the user types in, as any
client does, so the page and its assets are public (``service.domain.auth.PUBLIC_PATHS``).
"""

from functools import cache
from importlib import resources

from fastapi import APIRouter, Response

router = APIRouter(include_in_schema=False)

#: Same-origin only: no inline script or style, no other host, not framed.
CONTENT_SECURITY_POLICY = (
    "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
    "connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'"
)
_HEADERS = {
    "Content-Security-Policy": CONTENT_SECURITY_POLICY,
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Cache-Control": "no-cache",
}


@cache
def _asset(name: str) -> bytes:
    """A file of :mod:`service.web`, read once."""
    return resources.files("service.web").joinpath(name).read_bytes()


def _serve(name: str, media_type: str) -> Response:
    """The file with the page's security headers."""
    return Response(_asset(name), media_type=media_type, headers=_HEADERS)


@router.get("/")
def index() -> Response:
    """The page: list maps, watch one grow, plan on it by clicking."""
    return _serve("index.html", "text/html; charset=utf-8")


@router.get("/web/app.js")
def app_js() -> Response:
    """The page's script."""
    return _serve("app.js", "text/javascript; charset=utf-8")


@router.get("/web/style.css")
def style_css() -> Response:
    """The page's style sheet."""
    return _serve("style.css", "text/css; charset=utf-8")

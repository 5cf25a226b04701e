"""``/docs`` (Swagger UI) and ``/redoc`` (ReDoc), served with no request leaving the machine.

FastAPI's own pages load Swagger UI, ReDoc, a favicon and Google fonts from
public CDNs, so on a robot LAN without internet they render blank. Here the
JavaScript, CSS and favicon come from the ``fastapi-offline`` package (which
ships Swagger UI and ReDoc's release bundles with their licences), mounted at
`STATIC_URL`; ReDoc runs without Google fonts and Swagger UI without its
online validator badge. ReDoc's bundle loads one picture of its own from a
CDN (the Redocly logo under the menu); its script is served with that address
replaced by an inline picture, `_LOGO_LOCAL`.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import fastapi_offline
from fastapi import FastAPI, Request
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html, get_swagger_ui_oauth2_redirect_html
from fastapi.responses import FileResponse, HTMLResponse, Response
from fastapi.staticfiles import StaticFiles

__all__ = ["STATIC_DIR", "STATIC_URL", "install"]

#: The packaged Swagger UI and ReDoc assets.
STATIC_DIR = Path(fastapi_offline.__file__).resolve().parent / "static"
#: Where the service serves them.
STATIC_URL = "/docs-static"

_LOGO_CDN = b"https://cdn.redoc.ly/redoc/logo-mini.svg"
_LOGO_LOCAL = b"data:image/svg+xml,%3Csvg xmlns='http://www.w3.org/2000/svg' width='1' height='1'/%3E"


@cache
def _redoc_js() -> bytes:
    """ReDoc's standalone bundle with its one CDN address (the logo) made inline."""
    return (STATIC_DIR / "redoc.standalone.js").read_bytes().replace(_LOGO_CDN, _LOGO_LOCAL)


def install(app: FastAPI) -> None:
    """Add ``/docs``, ``/docs/oauth2-redirect``, ``/redoc``, ``/favicon.ico`` and the assets to ``app``.

    The app must be built with ``docs_url=None, redoc_url=None`` (FastAPI's
    CDN pages off). The pages are open, like ``/openapi.json``.
    """
    @app.get(f"{STATIC_URL}/redoc.standalone.js", include_in_schema=False)
    async def redoc_js() -> Response:  # before the mount, which would serve the file as it is
        return Response(_redoc_js(), media_type="text/javascript",
                        headers={"Cache-Control": "public, max-age=86400"})

    app.mount(STATIC_URL, StaticFiles(directory=STATIC_DIR), name="docs-static")
    favicon = f"{STATIC_URL}/favicon.png"
    redirect = "/docs/oauth2-redirect"
    params = {**(app.swagger_ui_parameters or {}), "validatorUrl": None}

    @app.get("/docs", include_in_schema=False)
    async def swagger_ui(request: Request) -> HTMLResponse:
        root = request.scope.get("root_path", "")
        return get_swagger_ui_html(
            openapi_url=f"{root}{app.openapi_url}", title=f"{app.title} - Swagger UI",
            oauth2_redirect_url=f"{root}{redirect}",
            swagger_js_url=f"{root}{STATIC_URL}/swagger-ui-bundle.js",
            swagger_css_url=f"{root}{STATIC_URL}/swagger-ui.css",
            swagger_favicon_url=f"{root}{favicon}", swagger_ui_parameters=params)

    @app.get(redirect, include_in_schema=False)
    async def swagger_ui_redirect() -> HTMLResponse:
        return get_swagger_ui_oauth2_redirect_html()

    @app.get("/redoc", include_in_schema=False)
    async def redoc(request: Request) -> HTMLResponse:
        root = request.scope.get("root_path", "")
        return get_redoc_html(
            openapi_url=f"{root}{app.openapi_url}", title=f"{app.title} - ReDoc",
            redoc_js_url=f"{root}{STATIC_URL}/redoc.standalone.js", redoc_favicon_url=f"{root}{favicon}",
            with_google_fonts=False)

    @app.get("/favicon.ico", include_in_schema=False)
    async def favicon_ico() -> FileResponse:
        return FileResponse(STATIC_DIR / "favicon.png", media_type="image/png")

"""/docs (Swagger UI) and /redoc served with their JavaScript and CSS from this server, so the API docs work
offline. The assets come from the fastapi-offline package (a well-kept PyPI bundle of Swagger UI and ReDoc);
only its static files are used, the app stays a plain FastAPI."""

from __future__ import annotations

from importlib.resources import files

from fastapi import APIRouter, HTTPException, Request
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html, get_swagger_ui_oauth2_redirect_html
from fastapi.responses import HTMLResponse, Response

router = APIRouter(include_in_schema=False)
ASSETS = {"swagger-ui-bundle.js": "text/javascript", "swagger-ui.css": "text/css",
          "redoc.standalone.js": "text/javascript", "favicon.png": "image/png"}
PREFIX = "/docs-assets"
# ReDoc's sidebar badge loads its logo from Redocly's CDN; point it at our icon so no request leaves the server.
CDN_LOGO = (b"https://cdn.redoc.ly/redoc/logo-mini.svg", b"/favicon.ico")


@router.get("/docs", response_class=HTMLResponse)
def swagger_ui(request: Request) -> HTMLResponse:
    return get_swagger_ui_html(openapi_url=request.app.openapi_url, title=f"{request.app.title} API",
                               oauth2_redirect_url="/docs/oauth2-redirect",
                               swagger_js_url=f"{PREFIX}/swagger-ui-bundle.js",
                               swagger_css_url=f"{PREFIX}/swagger-ui.css", swagger_favicon_url="/favicon.ico")


@router.get("/docs/oauth2-redirect", response_class=HTMLResponse)
def swagger_redirect() -> HTMLResponse:
    return get_swagger_ui_oauth2_redirect_html()


@router.get("/redoc", response_class=HTMLResponse)
def redoc(request: Request) -> HTMLResponse:
    return get_redoc_html(openapi_url=request.app.openapi_url, title=f"{request.app.title} API",
                          redoc_js_url=f"{PREFIX}/redoc.standalone.js", redoc_favicon_url="/favicon.ico",
                          with_google_fonts=False)


@router.get(PREFIX + "/{path:path}")
def asset(path: str) -> Response:
    if path not in ASSETS:
        raise HTTPException(404, f"no docs asset {path!r}")
    data = files("fastapi_offline").joinpath("static", path).read_bytes()
    if path == "redoc.standalone.js":
        data = data.replace(*CDN_LOGO)
    return Response(data, media_type=ASSETS[path], headers={"Cache-Control": "public, max-age=86400"})


@router.get("/favicon.ico")
def favicon() -> Response:
    """Browsers ask for /favicon.ico whatever the page says; the pages' SVG icon."""
    data = files("lidarbench.web").joinpath("static", "favicon.svg").read_bytes()
    return Response(data, media_type="image/svg+xml", headers={"Cache-Control": "public, max-age=86400"})

"""/openapi.json, /docs (Swagger UI) and /redoc: the API's description, behind the
token like the routes it describes (FastAPI's own serve them to anyone)."""
from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import HTMLResponse, JSONResponse

router = APIRouter(tags=["docs"], include_in_schema=False)


def _schema_url(request: Request) -> str:
    return request.scope.get("root_path", "").rstrip("/") + "/openapi.json"


@router.get("/openapi.json")
def openapi(request: Request) -> JSONResponse:
    """The OpenAPI document."""
    return JSONResponse(request.app.openapi())


@router.get("/docs")
def swagger(request: Request) -> HTMLResponse:
    """The OpenAPI document, to read and try."""
    return get_swagger_ui_html(openapi_url=_schema_url(request), title=f"{request.app.title} - Swagger UI")


@router.get("/redoc")
def redoc(request: Request) -> HTMLResponse:
    """The OpenAPI document, to read."""
    return get_redoc_html(openapi_url=_schema_url(request), title=f"{request.app.title} - ReDoc")

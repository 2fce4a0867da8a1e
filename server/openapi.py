"""The OpenAPI document as the server really answers, and HEAD for every GET route.

FastAPI documents a 422 body (`HTTPValidationError`) that this server never sends (server.errors answers
`ErrorOut`), and its routes answer HEAD with 405. HEAD is served as the GET without its body (RFC 9110
section 9.3.2) and documented as such, so that generated clients and schema-driven testers see the truth."""

from __future__ import annotations

import copy
from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from lidarbench.server.limits import ASGIApp, Message, Receive, Scope, Send
from lidarbench.server.schemas import ERROR_TEXT

FASTAPI_ONLY = ("HTTPValidationError", "ValidationError")


class HeadAsGet:
    """ASGI middleware: a HEAD request runs as GET; the response keeps its status and headers, not its body."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] != "HEAD":
            await self.app(scope, receive, send)
            return

        async def headers_only(message: Message) -> None:
            if message["type"] == "http.response.body":
                if not message.get("more_body", False):
                    await send({"type": "http.response.body", "body": b"", "more_body": False})
                return
            await send(message)

        await self.app({**scope, "method": "GET"}, receive, headers_only)


def openapi_schema(app: FastAPI) -> dict[str, Any]:
    if app.openapi_schema:
        return app.openapi_schema
    schema = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
    for item in schema.get("paths", {}).values():
        for operation in item.values():
            _errors_as_sent(operation)
        get = item.get("get")
        if get is not None and "head" not in item:
            item["head"] = _head_of(get)
    components = schema.get("components", {}).get("schemas", {})
    for name in FASTAPI_ONLY:
        components.pop(name, None)
    app.openapi_schema = schema
    return schema


def _errors_as_sent(operation: dict[str, Any]) -> None:
    """Every 4xx is an ErrorOut JSON body (also on routes whose success is text/plain); a request body that is
    not valid UTF-8 or multipart is answered 400 by FastAPI before validation."""
    responses = operation.setdefault("responses", {})
    if "requestBody" in operation and "400" not in responses:
        responses["400"] = {"description": ERROR_TEXT[400]}
    for code, response in responses.items():
        if code.startswith("4"):
            response["content"] = {"application/json": {"schema": {"$ref": "#/components/schemas/ErrorOut"}}}
            if code == "422":
                response["description"] = ERROR_TEXT[422]


def _head_of(get: dict[str, Any]) -> dict[str, Any]:
    head = copy.deepcopy(get)
    head["operationId"] = f"{get.get('operationId', 'get')}_head"
    head["summary"] = f"{get.get('summary', '')} (headers only)".strip()
    for response in head.get("responses", {}).values():
        response.pop("content", None)
    return head

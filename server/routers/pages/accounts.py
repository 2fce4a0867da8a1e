"""Logging in and out of the pages: the API token kept in an http-only cookie."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Form, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from lidarbench.server.accounts import user_for_token
from lidarbench.server.deps import TOKEN_COOKIE, SessionDep
from lidarbench.server.page_deps import PageUser, safe_next
from lidarbench.server.templating import render

router = APIRouter(tags=["pages"])


@router.get("/login", response_class=HTMLResponse)
def login_form(request: Request, user: PageUser, next: str = "/my") -> HTMLResponse:
    return render(request, "login.html", user=user, next=safe_next(next), error=None)


@router.post("/login", response_class=HTMLResponse)
def login_post(request: Request, session: SessionDep, token: Annotated[str, Form()] = "",
               next: Annotated[str, Form()] = "/my") -> Response:
    token = token.strip()
    target = safe_next(next)
    if not token or user_for_token(session, token) is None:
        return render(request, "login.html", status_code=401, user=None, next=target,
                      error="that token is not valid; ask an admin for one (`lidarbench user add NAME`)")
    response = RedirectResponse(target, status_code=303)
    response.set_cookie(TOKEN_COOKIE, token, httponly=True, samesite="lax")
    return response


@router.post("/logout")
def logout() -> Response:
    response = RedirectResponse("/leaderboard", status_code=303)
    response.delete_cookie(TOKEN_COOKIE)
    return response

"""Logging in and out of the pages: a server-side login session in an http-only cookie (never the API token)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Form, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from lidarbench.server.deps import SessionDep, SettingsDep, check_same_origin, end_login, start_login, token_login
from lidarbench.server.page_deps import PageUser, safe_next
from lidarbench.server.templating import render

router = APIRouter(tags=["pages"])


@router.get("/login", response_class=HTMLResponse)
def login_form(request: Request, user: PageUser, next: str = "/my") -> HTMLResponse:
    return render(request, "login.html", user=user, next=safe_next(next), error=None)


@router.post("/login", response_class=HTMLResponse)
def login_post(request: Request, session: SessionDep, settings: SettingsDep, token: Annotated[str, Form()] = "",
               name: Annotated[str, Form()] = "", next: Annotated[str, Form()] = "/my") -> Response:
    if request.headers.get("origin"):  # a login posted from another site would log this browser in
        check_same_origin(request)
    token, user_name = token.strip(), name.strip() or None
    target = safe_next(next)
    user = token_login(request, session, token, user_name) if token else None
    if user is None:
        return render(request, "login.html", status_code=401, user=None, next=target,
                      error="that token is not valid" + (f" for user {user_name}" if user_name else "")
                      + "; ask an admin for one (`lidarbench user add NAME`)")
    response = RedirectResponse(target, status_code=303)
    start_login(request, response, session, settings, user)
    return response


@router.post("/logout")
def logout(request: Request, session: SessionDep) -> Response:
    check_same_origin(request)
    response = RedirectResponse("/leaderboard", status_code=303)
    end_login(request, response, session)
    return response

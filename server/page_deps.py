"""Authentication dependencies of the HTML pages, the page-side counterparts of deps.CurrentUser/AdminUser.

Pages differ from the API in what a missing login means: a GET page redirects to the login form (and comes
back afterwards), a form POST answers 401/403 with a sentence the error page shows. An invalid cookie is
treated as "not logged in" (the API answers 401 for an invalid token instead)."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, HTTPException, Request
from lidarbench.server.deps import SessionDep, request_user
from lidarbench.server.models import User


def page_user(request: Request, session: SessionDep) -> User | None:
    """The user of the login session cookie (or a Bearer token), else None."""
    return request_user(request, session)


PageUser = Annotated[User | None, Depends(page_user)]


def safe_next(target: str, default: str = "/my") -> str:
    """Only local paths: a login link must not redirect elsewhere."""
    return target if target.startswith("/") and not target.startswith("//") else default


def login_redirect(request: Request, user: PageUser) -> User:
    """A page for logged-in users: without a login, 303 to /login?next=<this page>."""
    if user is None:
        target = safe_next(request.url.path + (f"?{request.url.query}" if request.url.query else ""))
        raise HTTPException(303, "log in to see this page", headers={"Location": f"/login?next={target}"})
    return user


def form_user(user: PageUser) -> User:
    """A form POST that needs a login: 401 with what to do."""
    if user is None:
        raise HTTPException(401, "log in first (Log in, top right, with your API token)")
    return user


def form_admin(user: PageUser) -> User:
    if user is None or not user.is_admin:
        raise HTTPException(403, "only admins start, cancel or re-run jobs; log in with an admin token")
    return user


LoggedInPage = Annotated[User, Depends(login_redirect)]
FormUser = Annotated[User, Depends(form_user)]
FormAdmin = Annotated[User, Depends(form_admin)]

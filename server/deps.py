"""FastAPI dependencies: settings, manifest, database sessions and the authenticated user.

Two credentials: the API token (`Authorization: Bearer ...`, for scripts) and the browser's login session (a
cookie naming a server-side session, never the token itself). Bad tokens are counted per client and answered
429 with Retry-After once too many arrive; a cookie-authenticated change (any method but GET/HEAD/OPTIONS)
must come from a page of this server (Origin, else Referer, equal to this server's origin): SameSite cookies
alone would let the viewer on another port of the same host post with the user's cookie."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated
from urllib.parse import urlsplit

from fastapi import Depends, HTTPException, Path, Request, Response
from lidarbench.pipeline.manifest import Manifest
from lidarbench.server.accounts import end_session, start_session, user_for_session, user_for_token
from lidarbench.server.catalog import Catalog
from lidarbench.server.limits import FailureLimiter
from lidarbench.server.models import User
from lidarbench.server.settings import Settings
from sqlalchemy.orm import Session

SESSION_COOKIE = "lidarbench_session"
SAFE_METHODS = ("GET", "HEAD", "OPTIONS")


def get_settings(request: Request) -> Settings:
    return request.app.state.settings  # type: ignore[no-any-return]


def get_manifest(request: Request) -> Manifest:
    return request.app.state.manifest  # type: ignore[no-any-return]


def get_catalog(request: Request) -> Catalog:
    return Catalog.load(get_manifest(request), get_settings(request).data_dir)


def get_session(request: Request) -> Iterator[Session]:
    with request.app.state.sessions() as session:
        yield session


SettingsDep = Annotated[Settings, Depends(get_settings)]
ManifestDep = Annotated[Manifest, Depends(get_manifest)]
CatalogDep = Annotated[Catalog, Depends(get_catalog)]
SessionDep = Annotated[Session, Depends(get_session)]


def get_limiter(request: Request) -> FailureLimiter:
    return request.app.state.auth_failures  # type: ignore[no-any-return]


def client_key(request: Request) -> str:
    return f"client:{request.client.host if request.client else 'unknown'}"


def check_not_blocked(request: Request, *keys: str) -> None:
    """HTTP 429 while the client (or a named account) has too many recent failures."""
    wait = get_limiter(request).retry_after(client_key(request), *keys)
    if wait is not None:
        raise HTTPException(429, f"too many failed logins or invalid tokens; try again in {wait} s",
                            headers={"Retry-After": str(wait)})


def bearer_token(request: Request) -> str | None:
    """The API token from `Authorization: Bearer ...`."""
    scheme, _, value = request.headers.get("authorization", "").partition(" ")
    return value.strip() or None if scheme.lower() == "bearer" else None


def same_origin(request: Request) -> bool:
    """Whether the request was sent by a page of this server (scheme, host and port all equal)."""
    origin = request.headers.get("origin")
    if not origin:
        referer = urlsplit(request.headers.get("referer", ""))
        origin = f"{referer.scheme}://{referer.netloc}" if referer.scheme and referer.netloc else ""
    return bool(origin) and origin.lower().rstrip("/") == f"{request.url.scheme}://{request.url.netloc}".lower()


def check_same_origin(request: Request) -> None:
    if request.method not in SAFE_METHODS and not same_origin(request):
        raise HTTPException(403, "refused: a change made with the login cookie must come from this server's own "
                                 "pages (the Origin header names another site); scripts send "
                                 "`Authorization: Bearer <token>` instead")


def request_user(request: Request, session: Session) -> User | None:
    """The user of a valid token or login cookie; None without either. HTTP 401 for a bad token, 429 after
    repeated bad tokens, 403 for a cookie-authenticated change from another origin."""
    token = bearer_token(request)
    if token:
        check_not_blocked(request)
        user = user_for_token(session, token)
        if user is None:
            get_limiter(request).record(client_key(request))
            raise HTTPException(401, "the API token is not valid; ask an admin for a new one "
                                     "(`lidarbench user token NAME`)", headers={"WWW-Authenticate": "Bearer"})
        return user
    cookie = request.cookies.get(SESSION_COOKIE)
    user = user_for_session(session, cookie) if cookie else None
    if user is not None:
        check_same_origin(request)
    return user  # an expired login is anonymous: the pages offer to log in again


def token_login(request: Request, session: Session, token: str, name: str | None = None) -> User | None:
    """The user of a token pasted into a form (login, upload), or None; a wrong token counts as a failure of
    the client and, when the form names a user, of that account (whose form logins then pause too)."""
    keys = [f"account:{name.strip().lower()}"] if name and name.strip() else []
    check_not_blocked(request, *keys)
    user = user_for_token(session, token)
    if user is None or (keys and user.name.lower() != name.strip().lower()):  # type: ignore[union-attr]
        get_limiter(request).record(client_key(request), *keys)
        return None
    return user


def start_login(request: Request, response: Response, session: Session, settings: Settings, user: User) -> None:
    """Log the browser in: a new server-side session in an HttpOnly cookie, Secure when served over HTTPS."""
    cookie = start_session(session, user, settings.session_hours)
    response.set_cookie(SESSION_COOKIE, cookie, max_age=int(settings.session_hours * 3600), httponly=True,
                        samesite="lax", secure=request.url.scheme == "https")


def end_login(request: Request, response: Response, session: Session) -> None:
    cookie = request.cookies.get(SESSION_COOKIE)
    if cookie:
        end_session(session, cookie)
    response.delete_cookie(SESSION_COOKIE, httponly=True, samesite="lax", secure=request.url.scheme == "https")


def optional_user(request: Request, session: SessionDep) -> User | None:
    user = request_user(request, session)
    # End the lookup's transaction: it would hold a pooled connection through the whole request (an upload
    # is scored for seconds), and 16 concurrent uploads exhausted SQLAlchemy's default pool of 5 + 10.
    session.commit()
    return user


def require_user(user: Annotated[User | None, Depends(optional_user)]) -> User:
    if user is None:
        raise HTTPException(401, "this needs an API token: send `Authorization: Bearer <token>` "
                                 "(an admin creates one with `lidarbench user add NAME`)",
                            headers={"WWW-Authenticate": "Bearer"})
    return user


def require_admin(user: Annotated[User, Depends(require_user)]) -> User:
    if not user.is_admin:
        raise HTTPException(403, f"user {user.name} is not an admin; this needs an admin token")
    return user


OptionalUser = Annotated[User | None, Depends(optional_user)]
CurrentUser = Annotated[User, Depends(require_user)]
AdminUser = Annotated[User, Depends(require_admin)]


MAX_ID = 2**31 - 1  # ids are INTEGER columns (32-bit in PostgreSQL): larger ones are a 422, not a 500
IdPath = Annotated[int, Path(ge=1, le=MAX_ID, description="numeric id")]

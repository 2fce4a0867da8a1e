"""FastAPI dependencies: settings, manifest, database sessions and the authenticated user."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, HTTPException, Path, Request
from lidarbench.pipeline.manifest import Manifest
from lidarbench.server.accounts import user_for_token
from lidarbench.server.catalog import Catalog
from lidarbench.server.models import User
from lidarbench.server.settings import Settings
from sqlalchemy.orm import Session

TOKEN_COOKIE = "lidarbench_token"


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


def request_token(request: Request) -> str | None:
    """The API token from `Authorization: Bearer ...`, else from the login cookie of the HTML pages."""
    header = request.headers.get("authorization", "")
    scheme, _, value = header.partition(" ")
    if scheme.lower() == "bearer" and value.strip():
        return value.strip()
    return request.cookies.get(TOKEN_COOKIE) or None


def optional_user(request: Request, session: SessionDep) -> User | None:
    token = request_token(request)
    if not token:
        return None
    user = user_for_token(session, token)
    if user is None:
        raise HTTPException(401, "the API token is not valid; ask an admin for a new one "
                                 "(`lidarbench user token NAME`)", headers={"WWW-Authenticate": "Bearer"})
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

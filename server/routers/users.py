"""The current user (accounts are created with `lidarbench user add`)."""

from __future__ import annotations

from fastapi import APIRouter
from lidarbench.server.deps import CurrentUser, SessionDep, SettingsDep
from lidarbench.server.schemas import UserOut, error_responses
from lidarbench.server.submitting import daily_limit, submissions_today

router = APIRouter(prefix="/api/users", tags=["users"])


@router.get("/me", response_model=UserOut, responses=error_responses(401, 429))
def me(user: CurrentUser, session: SessionDep, settings: SettingsDep) -> UserOut:
    return UserOut(id=user.id, name=user.name, is_admin=user.is_admin,
                   submissions_today=submissions_today(session, user), daily_limit=daily_limit(settings, user))

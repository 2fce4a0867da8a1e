"""My submissions (admins: everyone's)."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse
from lidarbench.server.deps import SessionDep, SettingsDep
from lidarbench.server.page_deps import LoggedInPage
from lidarbench.server.submitting import list_for
from lidarbench.server.templating import render
from lidarbench.server.views import redact_for, submission_out

router = APIRouter(tags=["pages"])


@router.get("/my", response_class=HTMLResponse)
def my_submissions(request: Request, user: LoggedInPage, session: SessionDep, settings: SettingsDep) -> HTMLResponse:
    subs = [submission_out(s, settings, redact=redact_for(session, user, s.sequence))
            for s in list_for(session, user, everyone=user.is_admin) if s.deleted_at is None]
    return render(request, "my.html", user=user, subs=subs)

"""A method's page: its links and description, and every row ranked under its name (the paper's and the
uploads), across sequences and sensors."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import HTMLResponse
from lidarbench.server import leaderboard as lb
from lidarbench.server.deps import CatalogDep, SessionDep
from lidarbench.server.models import Submission
from lidarbench.server.page_deps import PageUser
from lidarbench.server.templating import render
from sqlalchemy.orm import Session

router = APIRouter(tags=["pages"])


@router.get("/methods/{name}", response_class=HTMLResponse)
def method_page(name: str, request: Request, user: PageUser, session: SessionDep, catalog: CatalogDep,
                platform: str = "Intel PC") -> HTMLResponse:
    if platform not in lb.PLATFORMS:
        raise HTTPException(422, f"unknown platform {platform!r}; Table IV has {', '.join(lb.PLATFORMS)}")
    rows = lb.method_rows(session, catalog, name, platform)
    if not rows:
        raise HTTPException(404, f"no method {name!r} on the leaderboard; method names are listed at /leaderboard")
    info = _info(session, rows)
    return render(request, "method.html", user=user, rows=rows, info=info, method=rows[0].method,
                  sensors=sorted({r.sensor for r in rows}), sequences=list(dict.fromkeys(r.sequence for r in rows)),
                  platform=platform)


def _info(session: Session, rows: list[lb.Row]) -> dict[str, Any]:
    """Links and description: the paper's reference for its methods, else the newest upload that gives them;
    measured rows add the pipeline version and parameters when the baselines' columns exist."""
    published = lb.PUBLISHED_METHODS.get(rows[0].method, {}) if any(r.origin == "published" for r in rows) else {}
    info: dict[str, Any] = {"paper_url": published.get("paper_url"), "code_url": published.get("code_url"),
                            "description": published.get("description"), "version": None, "parameters": None,
                            "published": bool(published) or any(r.origin == "published" for r in rows)}
    for row in sorted((r for r in rows if r.submission_id), key=lambda r: -(r.submission_id or 0)):
        sub = session.get(Submission, row.submission_id)
        if sub is None:
            continue
        info["paper_url"] = info["paper_url"] or sub.paper_url
        info["code_url"] = info["code_url"] or sub.code_url
        info["version"] = info["version"] or getattr(sub, "pipeline_version", None) or getattr(sub, "version", None)
        info["parameters"] = info["parameters"] or getattr(sub, "parameters", None) or getattr(sub, "params", None)
    return info

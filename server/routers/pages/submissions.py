"""A submission's page, and renaming or deleting it from there (owner or admin)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Form, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from lidarbench.pipeline.benchmark.ranking import LOW_COVERAGE, run_state
from lidarbench.server import svg
from lidarbench.server.catalog import hidden_sequences
from lidarbench.server.deps import CatalogDep, IdPath, SessionDep, SettingsDep
from lidarbench.server.forms import patch_from_fields
from lidarbench.server.page_deps import FormUser, PageUser
from lidarbench.server.submitting import check_owner, soft_delete
from lidarbench.server.templating import render
from lidarbench.server.views import redact_for, submission_or_404, submission_out

router = APIRouter(tags=["pages"])


@router.get("/submissions/{submission_id}", response_class=HTMLResponse)
def submission_page(submission_id: IdPath, request: Request, user: PageUser, session: SessionDep,
                    settings: SettingsDep, catalog: CatalogDep) -> HTMLResponse:
    sub = submission_or_404(session, submission_id)
    hidden = sub.sequence.lower() in hidden_sequences(session)
    plots = {}
    score = sub.score or {}
    if not hidden and score.get("errors"):  # svg copes with nulls and non-finite values of a diverged run
        plots["errors"] = svg.error_over_time(score.get("stamps") or [], score["errors"])
        plots["paths"] = svg.xy_paths(score.get("ref_positions"), score.get("est_positions") or [])
    can_edit = user is not None and (user.is_admin or user.id == sub.user_id)
    redact = redact_for(session, user, sub.sequence)
    # hidden ground truth: only the leaderboard's figures (median/min/max per upload would be an APE oracle)
    stats = {k: None if redact else score.get(k) for k in ("rmse", "mean", "median", "std", "min", "max")}
    state = run_state(sub.diverged, sub.coverage, sub.matched, score.get("rmse_trans"))
    return render(request, "submission.html", sub=sub, out=submission_out(sub, settings, redact=redact),
                  hidden=hidden, redact=redact,
                  plots=plots, stats=stats, score=score, user=user, can_edit=can_edit,
                  low_coverage=state == LOW_COVERAGE,
                  seq=catalog.find(sub.sequence))  # None once a twin's folder is gone


@router.post("/submissions/{submission_id}/delete")
def delete_from_page(submission_id: IdPath, user: FormUser, session: SessionDep) -> Response:
    soft_delete(session, user, submission_or_404(session, submission_id))
    return RedirectResponse("/my", status_code=303)


@router.post("/submissions/{submission_id}/edit")
def edit_from_page(submission_id: IdPath, user: FormUser, session: SessionDep,
                   method: Annotated[str, Form()] = "") -> Response:
    sub = submission_or_404(session, submission_id)
    check_owner(user, sub)
    sub.method = patch_from_fields({"method": method}).method or sub.method
    session.commit()
    return RedirectResponse(f"/submissions/{sub.id}", status_code=303)

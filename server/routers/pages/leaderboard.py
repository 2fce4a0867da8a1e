"""The leaderboard page: the ranking of GET /api/leaderboard as a table with a plain GET form of filters."""

from __future__ import annotations

from typing import Annotated, get_args
from urllib.parse import urlencode

from fastapi import APIRouter, HTTPException, Query, Request
from fastapi.responses import HTMLResponse
from lidarbench.server import leaderboard as lb
from lidarbench.server.deps import CatalogDep, SessionDep, SettingsDep
from lidarbench.server.page_deps import PageUser
from lidarbench.server.routers.leaderboard import parse_query, row_out
from lidarbench.server.schemas import Environment, LeaderboardParams, Modality
from lidarbench.server.templating import render

router = APIRouter(tags=["pages"])
ENVIRONMENTS: tuple[str, ...] = get_args(Environment)
MODALITIES: tuple[str, ...] = get_args(Modality)


@router.get("/", response_class=HTMLResponse)
@router.get("/leaderboard", response_class=HTMLResponse)
def leaderboard_page(request: Request, params: Annotated[LeaderboardParams, Query()], user: PageUser,
                     session: SessionDep, settings: SettingsDep, catalog: CatalogDep) -> HTMLResponse:
    if params.sort not in lb.SORTABLE:
        raise HTTPException(422, f"sort must be one of {', '.join(lb.SORTABLE)}")
    q = parse_query(catalog, params.sequence, params.environment, params.modality, params.sort, params.order,
                    params.platform)
    names, rows = lb.build(session, catalog, q)
    base = {"sequence": q.sequence, "environment": params.environment or "", "modality": params.modality or "",
            "platform": q.platform}

    def sort_link(column: str) -> str:
        flip = "desc" if q.sort == column and q.order == "asc" else "asc"
        return "/leaderboard?" + urlencode({**{k: v for k, v in base.items() if v}, "sort": column, "order": flip})

    choices = [lb.OVERALL] + [s.name for s in catalog.sequences if s.ground_truth.files]
    return render(request, "leaderboard.html", q=q, rows=[(r, row_out(r, settings)) for r in rows], names=names,
                  choices=choices, environments=ENVIRONMENTS, modalities=MODALITIES, platforms=lb.PLATFORMS,
                  sort_link=sort_link, user=user, viewer=bool(settings.viewer_url), is_seq=q.sequence != lb.OVERALL)

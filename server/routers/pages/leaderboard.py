"""The leaderboard page: the ranking of GET /api/leaderboard as a table with a plain GET form of filters."""

from __future__ import annotations

import csv
import io
from typing import Annotated, Literal, get_args
from urllib.parse import urlencode

from fastapi import APIRouter, HTTPException, Query, Request
from fastapi.responses import HTMLResponse, JSONResponse, Response
from lidarbench.pipeline.benchmark.ranking import benchmark_set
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
    q = _query(params, catalog)
    names, rows = lb.build(session, catalog, q)
    base = {"sequence": q.sequence, "environment": params.environment or "", "modality": params.modality or "",
            "platform": q.platform}

    def sort_link(column: str) -> str:
        flip = "desc" if q.sort == column and q.order == "asc" else "asc"
        return "/leaderboard?" + urlencode({**{k: v for k, v in base.items() if v}, "sort": column, "order": flip})

    def export_link(kind: str) -> str:
        return f"/leaderboard.{kind}?" + urlencode({**{k: v for k, v in base.items() if v}, "sort": q.sort,
                                                    "order": q.order})

    choices = [lb.OVERALL] + [s.name for s in catalog.sequences if s.ground_truth.files]
    return render(request, "leaderboard.html", q=q, rows=[(r, row_out(r, settings)) for r in rows], names=names,
                  choices=choices, environments=ENVIRONMENTS, modalities=MODALITIES, platforms=lb.PLATFORMS,
                  sort_link=sort_link, export_link=export_link, user=user, viewer=bool(settings.viewer_url),
                  is_seq=q.sequence != lb.OVERALL, bench=benchmark_set(catalog.manifest, q.environment),
                  measured_tables=lb.measured_tables(settings.data_dir))


@router.get("/leaderboard.{kind}")
def leaderboard_export(kind: Literal["csv", "json"], params: Annotated[LeaderboardParams, Query()],
                       session: SessionDep, catalog: CatalogDep) -> Response:
    """The table view of the same query (filters and sort) as CSV or JSON records."""
    q = _query(params, catalog)
    names, rows = lb.build(session, catalog, q)
    records = lb.export_rows(rows, names)
    stem = f"lidarbench-{q.sequence.lower()}"
    if kind == "json":
        return JSONResponse(records, headers={"Content-Disposition": f'inline; filename="{stem}.json"'})
    buffer = io.StringIO()
    columns = list(records[0]) if records else list(lb.EXPORT_COLUMNS)
    writer = csv.DictWriter(buffer, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows({k: "" if v is None else v for k, v in r.items()} for r in records)
    return Response(buffer.getvalue(), media_type="text/csv",
                    headers={"Content-Disposition": f'attachment; filename="{stem}.csv"'})


def _query(params: LeaderboardParams, catalog: CatalogDep) -> lb.Query:
    if params.sort not in lb.SORTABLE:
        raise HTTPException(422, f"sort must be one of {', '.join(lb.SORTABLE)}")
    return parse_query(catalog, params.sequence, params.environment, params.modality, params.sort, params.order,
                       params.platform)

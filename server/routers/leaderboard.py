"""The ranking as JSON (the HTML page is in pages.py)."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, HTTPException, Query
from lidarbench.server import leaderboard as lb
from lidarbench.server.deps import CatalogDep, SessionDep, SettingsDep
from lidarbench.server.schemas import Environment, LeaderboardOut, LeaderboardRowOut, Modality, Order, error_responses

router = APIRouter(prefix="/api/leaderboard", tags=["leaderboard"])

Sort = Literal[lb.SORTABLE]  # type: ignore[valid-type]


def parse_query(catalog: CatalogDep, sequence: str, environment: str | None, modality: str | None,
                sort: str, order: str, platform: str) -> lb.Query:
    if sequence.lower() != lb.OVERALL:
        try:
            sequence = catalog.sequence(sequence).name
        except KeyError as e:
            raise HTTPException(404, str(e.args[0])) from None
    if platform not in lb.PLATFORMS:
        raise HTTPException(422, f"unknown platform {platform!r}; Table IV has {', '.join(lb.PLATFORMS)}")
    return lb.Query(sequence, environment or None, modality or None, sort, order, platform)


def row_out(row: lb.Row, settings: SettingsDep) -> LeaderboardRowOut:
    data = {k: getattr(row, k) for k in LeaderboardRowOut.model_fields if hasattr(row, k)}
    data["page_url"] = f"/submissions/{row.submission_id}" if row.submission_id else None
    data["viewer_url"] = (settings.viewer_link(row.sequence, row.submission_id)
                          if row.submission_id and row.sequence else None)
    return LeaderboardRowOut(**data)


@router.get("", response_model=LeaderboardOut, responses=error_responses(404, 422))
def get_leaderboard(
    session: SessionDep, settings: SettingsDep, catalog: CatalogDep,
    sequence: str = Query(lb.OVERALL, description="a sequence name, or 'overall'"),
    environment: Environment | None = None, modality: Modality | None = None,
    sort: Sort = "ape_mean", order: Order = "asc",  # type: ignore[valid-type]
    platform: str = Query("Intel PC", description="Table IV platform for the published resource figures"),
) -> LeaderboardOut:
    """Per sequence (a manifest sequence or a digital twin) or overall (the manifest's sequences only)."""
    q = parse_query(catalog, sequence, environment, modality, sort, order, platform)
    names, rows = lb.build(session, catalog, q)
    ranked = catalog.find(q.sequence)
    return LeaderboardOut(sequence=q.sequence, environment=q.environment, modality=q.modality, sort=q.sort,
                          order=q.order, sequences=names, digital_twin=catalog.twin(q.sequence) is not None,
                          sequence_environment=ranked.environment if ranked else None,
                          twins=[t.name for t in catalog.twins], rows=[row_out(r, settings) for r in rows])

"""The sequences page: the manifest's sequences, then the digital twins, with what exists locally."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse
from lidarbench.server.catalog import hidden_sequences
from lidarbench.server.deps import CatalogDep, SessionDep, SettingsDep
from lidarbench.server.page_deps import PageUser
from lidarbench.server.templating import render
from lidarbench.server.views import sequences_out

router = APIRouter(tags=["pages"])


@router.get("/sequences", response_class=HTMLResponse)
def sequences_page(request: Request, user: PageUser, session: SessionDep, settings: SettingsDep,
                   catalog: CatalogDep) -> HTMLResponse:
    """Release "digital twin" for the twins, with their sim config as description."""
    outs = sequences_out(catalog, settings, hidden_sequences(session))
    rows = list(zip(catalog.sequences, outs, strict=True))
    return render(request, "sequences.html", rows=rows, user=user, viewer=settings.viewer_link)

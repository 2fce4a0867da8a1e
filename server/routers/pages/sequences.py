"""The sequences page: the manifest's sequences, then the digital twins, with what exists locally (bags with
their size and a download link), and links to each one's leaderboard and 3D view."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import FileResponse, HTMLResponse
from lidarbench.pipeline.bags.kinds import BAG_SUFFIXES
from lidarbench.server.catalog import hidden_sequences
from lidarbench.server.deps import CatalogDep, SessionDep, SettingsDep
from lidarbench.server.page_deps import PageUser
from lidarbench.server.templating import render
from lidarbench.server.views import sequence_or_404, sequences_out

router = APIRouter(tags=["pages"])
OPTIONAL_COLUMNS = ("bags", "maps", "generated_ground_truth", "calibration")


@router.get("/sequences", response_class=HTMLResponse)
def sequences_page(request: Request, user: PageUser, session: SessionDep, settings: SettingsDep,
                   catalog: CatalogDep) -> HTMLResponse:
    """Release "digital twin" for the twins, with their sim config as description. Columns of local files are
    shown only when some sequence has such files."""
    outs = sequences_out(catalog, settings, hidden_sequences(session))
    rows = []
    for seq, out in zip(catalog.sequences, outs, strict=True):
        root = settings.data_dir / "sequences" / seq.name
        bags = [(b, _size(root / b)) for b in out.bags]
        rows.append((seq, out, bags))
    shown = {c for c in OPTIONAL_COLUMNS if any(getattr(out, c) for _, out, _ in rows)}
    return render(request, "sequences.html", rows=rows, user=user, viewer=settings.viewer_link, shown=shown)


@router.get("/sequences/{name}/files/{path:path}")
def download_bag(name: str, path: str, settings: SettingsDep, catalog: CatalogDep) -> FileResponse:
    """A bag of the sequence folder (bags only: generated ground truth stays behind the hidden-GT rules)."""
    seq = sequence_or_404(catalog, name)
    root = (settings.data_dir / "sequences" / seq.name).resolve()
    target = (root / path).resolve()
    if root not in target.parents or not target.is_file() or target.suffix not in BAG_SUFFIXES:
        raise HTTPException(404, f"no bag {path!r} in {seq.name}; the sequences page lists the bags")
    return FileResponse(target, filename=target.name, media_type="application/octet-stream")


def _size(path: Path) -> int | None:
    if path.is_file():
        return path.stat().st_size
    if path.is_dir():  # a ROS 2 bag folder
        return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    return None

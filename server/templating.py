"""The HTML pages' template environment and value formatting, shared by the page routers and the error
handlers (errors.py renders error.html without importing any router)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fastapi import Request
from fastapi.responses import HTMLResponse
from fastapi.templating import Jinja2Templates

WEB = Path(__file__).resolve().parents[1] / "web"

COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("ape_mean", "APE mean (m)", "m"),
    ("ape_std", "APE std (m)", "m"),
    ("ape_rmse", "APE RMSE (m)", "m"),
    ("rpe_mean", "RPE /1 m (m)", "m"),
    ("kitti_t_percent", "KITTI t (%)", "2"),
    ("coverage", "Coverage", "pct"),
)
RESOURCE_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("cpu_percent", "CPU (%)", "1"),
    ("ram_mb", "RAM (MB)", "1"),
    ("pose_rate_hz", "Pose rate (Hz)", "1"),
)


def fmt(value: Any, kind: str = "m") -> str:
    if value is None:
        return "–"
    if kind == "m":
        return f"{value:.3f}"
    if kind == "pct":
        return f"{100 * value:.1f}%"
    if kind == "2":
        return f"{value:.2f}"
    return f"{value:.1f}"


def templates() -> Jinja2Templates:
    t = Jinja2Templates(directory=str(WEB / "templates"))
    t.env.globals.update(fmt=fmt, COLUMNS=COLUMNS, RESOURCE_COLUMNS=RESOURCE_COLUMNS)
    return t


TEMPLATES = templates()  # read-only after import: one Jinja environment (and its template cache) per process


def render(request: Request, name: str, status_code: int = 200, headers: dict[str, str] | None = None,
           **context: Any) -> HTMLResponse:
    return TEMPLATES.TemplateResponse(request, name, context, status_code=status_code, headers=headers)

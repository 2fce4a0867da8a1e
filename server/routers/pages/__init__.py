"""HTML pages, one router per resource (leaderboard, methods, submissions, submit form, login, my submissions, jobs,
sequences). Usable without JavaScript (forms, links, server-rendered SVG); scripts in web/static add to them."""

from __future__ import annotations

from fastapi import APIRouter
from lidarbench.server.routers.pages import accounts, jobs, leaderboard, methods, mine, sequences, submissions, submit

router = APIRouter(include_in_schema=False)
for _module in (leaderboard, methods, submissions, submit, accounts, mine, jobs, sequences):
    router.include_router(_module.router)

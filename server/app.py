"""The FastAPI application: `create_app(settings)`; `lidarbench serve` runs it with uvicorn."""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles
from lidarbench.pipeline.manifest import load_manifest
from lidarbench.server import errors
from lidarbench.server.catalog import Catalog
from lidarbench.server.db import prepare
from lidarbench.server.jobs.dispatcher import Dispatcher
from lidarbench.server.jobs.store import mark_interrupted
from lidarbench.server.limits import BodySizeLimit, FailureLimiter
from lidarbench.server.openapi import HeadAsGet, openapi_schema
from lidarbench.server.routers import docs, jobs, leaderboard, pages, sequences, submissions, users
from lidarbench.server.settings import Settings
from lidarbench.server.templating import WEB

DESCRIPTION = """Scores SLAM trajectories on the TIERS multi-lidar dataset and runs the ground-truth jobs.

Authenticate with `Authorization: Bearer <token>` (tokens: `lidarbench user add NAME`); repeated invalid
tokens from one client are answered 429 with `Retry-After`. Every error is a 4xx JSON body
`{"detail": "...", "errors": [...]}` (`ErrorOut`), validation errors (422) included. Timestamps are RFC 3339
in UTC. Every GET route answers HEAD too."""


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings.from_env()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        engine, sessions = prepare(settings.database_url)
        with sessions() as session:
            interrupted = mark_interrupted(session)
        if interrupted:
            print(f"lidarbench: marked jobs {interrupted} interrupted (left running by a previous server)", flush=True)
        for reason in Catalog.load(app.state.manifest, settings.data_dir).ignored:
            logging.getLogger("lidarbench.server").warning("lidarbench: %s", reason)
        dispatcher = Dispatcher(settings, sessions)
        app.state.sessions = sessions
        app.state.dispatcher = dispatcher
        dispatcher.start()
        try:
            yield
        finally:
            dispatcher.stop()
            engine.dispose()

    # docs_url/redoc_url None: routers.docs serves both with local assets (offline, no CDN)
    app = FastAPI(title="lidarbench", description=DESCRIPTION, version="0.1.0", lifespan=lifespan, docs_url=None,
                  redoc_url=None)
    app.state.settings = settings
    app.state.auth_failures = FailureLimiter(settings.auth_failures, settings.auth_window_s)
    app.state.manifest = load_manifest(settings.manifest_path)
    errors.install(app)
    for router in (sequences.router, submissions.router, leaderboard.router, jobs.router, users.router,
                   pages.router, docs.router):
        app.include_router(router)
    app.mount("/static", StaticFiles(directory=str(WEB / "static")), name="static")
    app.add_middleware(BodySizeLimit, max_bytes=settings.max_upload_bytes)
    app.add_middleware(HeadAsGet)
    app.openapi = lambda: openapi_schema(app)  # type: ignore[method-assign]
    return app

"""The FastAPI application factory: ``create_app(settings)``.

One app = one :class:`~tagorder.service.db.Database` (migrated to head at start), the
API routes (:mod:`tagorder.service.api`), the dashboard (``static/``, every asset packaged)
and the workers (:mod:`tagorder.service.worker`), started and stopped with the app.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles

from tagorder.errors import BundleError
from tagorder.service.db import Database, upgrade
from tagorder.service.models import now
from tagorder.service.settings import Settings
from tagorder.service.storage import BadUpload, UploadTooLarge
from tagorder.service.worker import Workers

STATIC = Path(__file__).parent / "static"
MULTIPART_SLACK_BYTES = 1 << 20


class BodyLimit:
    """ASGI middleware: a request whose Content-Length is over the upload limit (plus
    room for the multipart framing) is answered 413 before its body is read. Bodies
    without a length are bounded where the upload is copied (:func:`storage.copy_limited`).
    """

    def __init__(self, app, limit_bytes: int) -> None:
        self.app = app
        self.limit = limit_bytes

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] == "http" and scope.get("method") in ("POST", "PUT"):
            for k, v in scope.get("headers", []):
                if k == b"content-length":
                    try:
                        n = int(v)
                    except ValueError:
                        n = 0
                    if n > self.limit + MULTIPART_SLACK_BYTES:
                        resp = JSONResponse(
                            {"detail": f"upload is over the limit of {self.limit} bytes"},
                            status_code=413)
                        await resp(scope, receive, send)
                        return
        await self.app(scope, receive, send)


def create_app(settings: Settings | None = None, *,
               clock: Callable[[], dt.datetime] = now) -> FastAPI:
    """The service for ``settings`` (defaults: SQLite in ``./tagorder-data``).

    ``clock`` gives the time (timezone-aware) by which live surveys' chunks are stamped
    and abandoned (``Settings.abandon_after_s``); tests pass their own."""
    from tagorder.service.api import router
    from tagorder.service.live import OPENAPI_TAG, live_router
    from tagorder.service.uploads import uploads_router

    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        Path(settings.data_dir).mkdir(parents=True, exist_ok=True)
        db = Database(settings.url())
        upgrade(db.engine)
        workers = Workers(db, settings, clock=clock)
        app.state.db = db
        app.state.workers = workers
        workers.start()
        try:
            yield
        finally:
            workers.shutdown()
            db.dispose()

    app = FastAPI(title="tagorder", version="1",
                  description="Catalogue, surveys, misplaced-item alerts and a dashboard "
                              "over tagorder's pipeline.", lifespan=lifespan,
                  openapi_tags=[OPENAPI_TAG])
    app.state.settings = settings
    app.state.clock = clock
    app.add_middleware(BodyLimit, limit_bytes=settings.max_upload_bytes)
    app.include_router(router)
    app.include_router(uploads_router)
    app.include_router(live_router)

    @app.exception_handler(BundleError)
    async def _bundle_error(_req: Request, exc: BundleError) -> JSONResponse:
        return JSONResponse({"detail": str(exc), "file": exc.file, "row": exc.row,
                             "column": exc.column}, status_code=422)

    @app.exception_handler(BadUpload)
    async def _bad_upload(_req: Request, exc: BadUpload) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=422)

    @app.exception_handler(UploadTooLarge)
    async def _too_large(_req: Request, exc: UploadTooLarge) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=413)

    app.mount("/static", StaticFiles(directory=STATIC), name="static")

    @app.get("/", include_in_schema=False)
    def dashboard() -> FileResponse:
        return FileResponse(STATIC / "index.html")

    return app

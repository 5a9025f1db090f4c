"""The API routes (paths kept stable for clients; see the OpenAPI document at
``/openapi.json``). Reading needs no token; writing needs a bearer token of the right
scope (:mod:`tagorder.service.auth`)."""

from __future__ import annotations

import json
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, File, HTTPException, Query, Request, UploadFile
from fastapi import Path as PathParam
from fastapi.responses import FileResponse, JSONResponse
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import BaseModel
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from tagorder.service.auth import allows, lookup
from tagorder.service.db import Database
from tagorder.service.models import Alert, CatalogItem, Measurement, Shelf, Survey, Token, now
from tagorder.service.notify import _iso, alert_json

router = APIRouter(prefix="/api")
bearer = HTTPBearer(auto_error=False, description="an API token (`tagorder token create`)")


# ------------------------------------------------------------------ dependencies
def get_session(request: Request) -> Iterator[Session]:
    db: Database = request.app.state.db
    with db.session() as s:
        yield s


SessionDep = Annotated[Session, Depends(get_session)]
MAX_ID = 2**31 - 1  # the columns are 32-bit integers
Id = Annotated[int, PathParam(ge=1, le=MAX_ID)]


def require(scope: str) -> Callable[..., Token]:
    """A dependency: the caller's token, which must allow ``scope`` (401 / 403)."""

    def dep(session: SessionDep,
            cred: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]) -> Token:
        if cred is None or cred.scheme.lower() != "bearer":
            raise HTTPException(401, "a bearer token is required",
                                headers={"WWW-Authenticate": "Bearer"})
        tok = lookup(session, cred.credentials)
        if tok is None:
            raise HTTPException(401, "unknown or revoked token",
                                headers={"WWW-Authenticate": "Bearer"})
        if not allows(tok.scope, scope):
            raise HTTPException(403, f"this needs a token of scope {scope!r} or higher; "
                                     f"this one is {tok.scope!r}")
        return tok

    return dep


# ------------------------------------------------------------------ response models
class SurveyAccepted(BaseModel):
    id: int
    status: str
    duplicate: bool = False


class SurveyOut(BaseModel):
    id: int
    status: Literal["receiving", "abandoned", "queued", "running", "done", "failed"]
    error: str | None
    filename: str
    size_bytes: int
    method: str
    attempts: int
    reads_received: int | None = None
    last_chunk_at: str | None = None
    created_at: str | None
    started_at: str | None
    finished_at: str | None
    notes: list[str]
    result: dict[str, Any] | None


class ShelfSummary(BaseModel):
    id: int
    name: str
    n_items: int
    open_alerts: int
    last_survey_id: int | None


class CatalogLoaded(BaseModel):
    shelves: list[ShelfSummary]


def _survey_out(s: Survey) -> SurveyOut:
    return SurveyOut(id=s.id, status=s.status, error=s.error, filename=s.filename,  # type: ignore[arg-type]
                     size_bytes=s.size_bytes, method=s.method, attempts=s.attempts,
                     reads_received=s.reads_received, last_chunk_at=_iso(s.last_chunk_at),
                     created_at=_iso(s.created_at), started_at=_iso(s.started_at),
                     finished_at=_iso(s.finished_at), notes=json.loads(s.notes_json),
                     result=None if s.result_json is None else json.loads(s.result_json))


def _shelf_summary(session: Session, shelf: Shelf) -> ShelfSummary:
    n = session.scalar(select(func.count()).where(CatalogItem.shelf_id == shelf.id)) or 0
    alerts = session.scalar(select(func.count()).where(
        Alert.shelf_id == shelf.id, Alert.status == "open")) or 0
    last = session.scalar(select(Measurement.survey_id).where(
        Measurement.shelf_id == shelf.id).order_by(Measurement.id.desc()).limit(1))
    return ShelfSummary(id=shelf.id, name=shelf.name, n_items=n, open_alerts=alerts,
                        last_survey_id=last)


# ------------------------------------------------------------------ catalogue, shelves
@router.post("/catalogs", response_model=CatalogLoaded, status_code=201,
             summary="Load a catalogue CSV (epc, shelf, position, label)")
def post_catalog(request: Request, session: SessionDep,
                 file: Annotated[UploadFile, File(description="catalog.csv")],
                 _tok: Annotated[Token, Depends(require("admin"))]) -> CatalogLoaded:
    """Replace the catalogue of every shelf the CSV names."""
    from tagorder.io.bundle import load_catalog
    from tagorder.service.catalog import import_catalog
    from tagorder.service.storage import copy_limited, relative_error

    settings = request.app.state.settings
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "catalog.csv"
        with open(p, "wb") as f:
            copy_limited(file.file, f, settings.max_upload_bytes)
        from tagorder.errors import BundleError

        try:
            catalog = load_catalog(p)
        except BundleError as exc:
            raise relative_error(exc, Path(d)) from exc
    shelves = import_catalog(session, catalog)
    return CatalogLoaded(shelves=[_shelf_summary(session, s) for s in shelves])


@router.get("/shelves", response_model=list[ShelfSummary], summary="All shelves")
def list_shelves(session: SessionDep) -> list[ShelfSummary]:
    return [_shelf_summary(session, s)
            for s in session.scalars(select(Shelf).order_by(Shelf.name))]


@router.get("/shelves/{shelf_id}", summary="Catalogue order, latest measured order, "
            "misplaced items and survey history of a shelf")
def get_shelf(shelf_id: Id, session: SessionDep) -> dict[str, Any]:
    shelf = session.get(Shelf, shelf_id)
    if shelf is None:
        raise HTTPException(404, f"no shelf {shelf_id}")
    items = session.scalars(select(CatalogItem).where(CatalogItem.shelf_id == shelf_id)
                            .order_by(CatalogItem.position)).all()
    labels = {i.epc: i.label for i in items}
    history = session.execute(
        select(Measurement, Survey).join(Survey, Survey.id == Measurement.survey_id)
        .where(Measurement.shelf_id == shelf_id).order_by(Measurement.id.desc())).all()
    alerts = session.scalars(select(Alert).where(
        Alert.shelf_id == shelf_id, Alert.status != "resolved").order_by(Alert.id)).all()
    measured = None
    if history:
        m, survey = history[0]
        result = json.loads(survey.result_json or "{}")
        tags = {t["epc"]: t for t in result.get("tags", [])}
        detail = {d["epc"]: d for d in result.get("misplaced_detail", [])}
        uncertain = set(result.get("uncertain", []))
        order = []
        for i, epc in enumerate(json.loads(m.order_json)):
            t = tags.get(epc, {})
            d = detail.get(epc)
            order.append({
                "place": i, "epc": epc, "label": labels.get(epc, ""),
                "x_m": t.get("x_m"), "confidence": t.get("confidence"),
                "status": "misplaced" if d else ("uncertain" if epc in uncertain else "ok"),
                "belongs_position": None if d is None else d["expected_position"],
                "belongs_between": None if d is None else d["belongs_between"],
            })
        measured = {"survey_id": survey.id, "at": _iso(m.created_at),
                    "method": result.get("method"), "order": order,
                    "missing": [e for e in result.get("missing", []) if e in labels]}
    return {
        "id": shelf.id, "name": shelf.name,
        "catalogue": [{"position": i.position, "epc": i.epc, "label": i.label}
                      for i in items],
        "measured": measured,
        "misplaced": [alert_json(a, shelf) for a in alerts],
        "history": [{"survey_id": s.id, "at": _iso(m.created_at),
                     "n_misplaced": m.n_misplaced, "status": s.status}
                    for m, s in history],
    }


# ------------------------------------------------------------------ surveys
@router.post("/surveys", status_code=202, response_model=SurveyAccepted,
             responses={200: {"model": SurveyAccepted, "description": "already uploaded"},
                        413: {"description": "over the upload limit"},
                        422: {"description": "not a readable bundle: the loader's "
                                               "file/row/column message"}},
             summary="Upload a survey bundle (.zip or .tar.gz) to be processed")
def post_survey(request: Request,
                file: Annotated[UploadFile, File(description="the bundle, .zip or .tar.gz")],
                _tok: Annotated[Token, Depends(require("upload"))]) -> Any:
    """Idempotent by content: the same bundle again answers 200 with the first survey's
    id and current status."""
    return accept_survey(request, file.file, file.filename or "")


def accept_survey(request: Request, data: Any, filename: str) -> Any:
    """Store an uploaded archive (a binary file object) and queue it, or answer with the
    survey of the same content (200)."""
    from tagorder.service.storage import store

    settings = request.app.state.settings
    db: Database = request.app.state.db
    stored, notes = store(data, Path(settings.data_dir),
                          max_upload_bytes=settings.max_upload_bytes)
    try:
        with db.session() as session:
            s = Survey(digest=stored.digest, status="queued", filename=filename,
                       size_bytes=stored.size_bytes, method=settings.method,
                       notes_json=json.dumps(notes), created_at=now())
            session.add(s)
            session.flush()
            sid = s.id
    except IntegrityError:
        with db.session() as session:
            s = session.scalar(select(Survey).where(Survey.digest == stored.digest))
            if s is None:  # pragma: no cover - a unique violation on another column
                raise
            return JSONResponse(SurveyAccepted(id=s.id, status=s.status,
                                               duplicate=True).model_dump(), status_code=200)
    request.app.state.workers.wake.set()
    return SurveyAccepted(id=sid, status="queued")


@router.get("/surveys", response_model=list[SurveyOut], summary="Surveys, newest first "
            "(without their results)")
def list_surveys(session: SessionDep,
                 limit: Annotated[int, Query(ge=1, le=1000)] = 100) -> list[SurveyOut]:
    rows = session.scalars(select(Survey).order_by(Survey.id.desc()).limit(limit)).all()
    out = []
    for s in rows:
        o = _survey_out(s)
        o.result = None
        out.append(o)
    return out


@router.get("/surveys/{survey_id}", response_model=SurveyOut,
            summary="A survey's status and its tagorder-result/1 result")
def get_survey(survey_id: Id, session: SessionDep) -> SurveyOut:
    s = session.get(Survey, survey_id)
    if s is None:
        raise HTTPException(404, f"no survey {survey_id}")
    return _survey_out(s)


# ------------------------------------------------------------------ alerts
@router.get("/alerts", summary="Misplaced-item alerts: where each item is and belongs")
def list_alerts(session: SessionDep,
                status: Annotated[Literal["open", "acked", "resolved"] | None,
                                  Query(description="only alerts in this state")] = None,
                shelf_id: Annotated[int | None, Query(ge=1, le=MAX_ID)] = None
                ) -> list[dict[str, Any]]:
    q = select(Alert, Shelf).join(Shelf, Shelf.id == Alert.shelf_id).order_by(Alert.id)
    if status is not None:
        q = q.where(Alert.status == status)
    if shelf_id is not None:
        q = q.where(Alert.shelf_id == shelf_id)
    return [alert_json(a, s) for a, s in session.execute(q).all()]


def _move(session: Session, alert_id: int, to: str) -> dict[str, Any]:
    row = session.execute(select(Alert, Shelf).join(Shelf, Shelf.id == Alert.shelf_id)
                          .where(Alert.id == alert_id)).first()
    if row is None:
        raise HTTPException(404, f"no alert {alert_id}")
    alert, shelf = row
    if to == "acked":
        if alert.status == "resolved":
            raise HTTPException(409, f"alert {alert_id} is already resolved")
        if alert.status == "open":
            alert.status, alert.acked_at = "acked", now()
    elif alert.status != "resolved":
        alert.status, alert.resolved_at = "resolved", now()
        alert.acked_at = alert.acked_at or alert.resolved_at
    session.flush()
    return alert_json(alert, shelf)


@router.post("/alerts/{alert_id}/ack", summary="Acknowledge an alert (staff)")
def ack_alert(alert_id: Id, session: SessionDep,
              _tok: Annotated[Token, Depends(require("staff"))]) -> dict[str, Any]:
    return _move(session, alert_id, "acked")


@router.post("/alerts/{alert_id}/resolve", summary="Resolve an alert: the item was moved "
             "(staff)")
def resolve_alert(alert_id: Id, session: SessionDep,
                  _tok: Annotated[Token, Depends(require("staff"))]) -> dict[str, Any]:
    return _move(session, alert_id, "resolved")


@router.get("/health", summary="Liveness and the queue's length")
def health(session: SessionDep) -> dict[str, Any]:
    queued = session.scalar(select(func.count()).where(Survey.status == "queued")) or 0
    running = session.scalar(select(func.count()).where(Survey.status == "running")) or 0
    return {"ok": True, "queued": queued, "running": running}


@router.get("/surveys/{survey_id}/hologram/{epc}.png", response_class=FileResponse,
            responses={200: {"content": {"image/png": {}}}},
            summary="A tag's hologram (default method) in a processed survey")
def hologram(survey_id: Id, epc: str, request: Request, session: SessionDep) -> FileResponse:
    from tagorder.service.pictures import hologram_png

    s = session.get(Survey, survey_id)
    if s is None:
        raise HTTPException(404, f"no survey {survey_id}")
    if s.status != "done" or s.result_json is None:
        raise HTTPException(409, f"survey {survey_id} is {s.status}, not done")
    if not epc.isalnum():
        raise HTTPException(404, f"no tag {epc!r} in survey {survey_id}")
    tags = {t["epc"]: t for t in json.loads(s.result_json).get("tags", [])}
    if epc not in tags:
        raise HTTPException(404, f"no tag {epc} placed in survey {survey_id}")
    t = tags[epc]
    est = None if t["x_m"] is None or t["y_m"] is None else (t["x_m"], t["y_m"])
    data_dir = Path(request.app.state.settings.data_dir)
    out = data_dir / "pictures" / s.digest / f"{epc}.png"
    try:
        hologram_png(data_dir / "surveys" / s.digest, epc, est, out)
    except KeyError as exc:
        raise HTTPException(404, str(exc)) from exc
    return FileResponse(out, media_type="image/png")

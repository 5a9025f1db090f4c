"""Resumable chunked uploads, for live surveys sent while the robot drives and for links
that drop: the archive is sent in pieces, each at the offset the server has, and finished
into a survey as ``POST /api/surveys`` would make it.

``POST /api/uploads`` opens an upload and returns its id; ``PUT /api/uploads/{id}?offset=N``
appends a piece that starts at byte N (anything else is 409 with the server's offset, so a
client that lost an answer asks ``GET /api/uploads/{id}`` and goes on from there);
``POST /api/uploads/{id}/finish`` checks and files the archive. Parts live in
``data_dir/uploads/``, so an upload survives a restart of the service.
"""

from __future__ import annotations

import os
import re
import threading
import uuid
from pathlib import Path
from typing import Annotated, Any

import httpx
from fastapi import APIRouter, Depends, HTTPException, Query, Request

from tagorder.errors import TagorderError
from tagorder.service.api import accept_survey, require
from tagorder.service.models import Token
from tagorder.service.storage import UploadTooLarge

uploads_router = APIRouter(prefix="/api/uploads")
_locks: dict[str, threading.Lock] = {}
_locks_guard = threading.Lock()
ID = re.compile(r"^[0-9a-f]{32}$")


def _part(request: Request, upload_id: str) -> Path:
    if not ID.match(upload_id):
        raise HTTPException(404, f"no upload {upload_id!r}")
    p = Path(request.app.state.settings.data_dir) / "uploads" / f"{upload_id}.part"
    if not p.is_file():
        raise HTTPException(404, f"no upload {upload_id!r}")
    return p


def _lock(upload_id: str) -> threading.Lock:
    with _locks_guard:
        return _locks.setdefault(upload_id, threading.Lock())


Upload = Annotated[Token, Depends(require("upload"))]



@uploads_router.post("", status_code=201, summary="Open a resumable upload")
def open_upload(request: Request, _tok: Upload) -> dict[str, Any]:
    d = Path(request.app.state.settings.data_dir) / "uploads"
    d.mkdir(parents=True, exist_ok=True)
    uid = uuid.uuid4().hex
    (d / f"{uid}.part").touch()
    return {"id": uid, "offset": 0}


@uploads_router.get("/{upload_id}", summary="How many bytes the server has")
def upload_state(upload_id: str, request: Request) -> dict[str, Any]:
    return {"id": upload_id, "offset": _part(request, upload_id).stat().st_size}


@uploads_router.put("/{upload_id}", summary="Append a piece at byte offset",
                    responses={409: {"description": "offset is not the server's"}})
async def put_piece(upload_id: str, request: Request, _tok: Upload,
                    offset: Annotated[int, Query(ge=0)]) -> dict[str, Any]:
    p = _part(request, upload_id)
    limit = request.app.state.settings.max_upload_bytes
    body = await request.body()
    with _lock(upload_id):
        have = p.stat().st_size
        if offset != have:
            raise HTTPException(409, f"the server has {have} bytes; send from there")
        if have + len(body) > limit:
            raise UploadTooLarge(f"upload is over the limit of {limit} bytes")
        with open(p, "ab") as f:
            f.write(body)
            f.flush()
            os.fsync(f.fileno())
        return {"id": upload_id, "offset": have + len(body)}


@uploads_router.post("/{upload_id}/finish", status_code=202,
                     summary="Check and file the uploaded archive as a survey")
def finish(upload_id: str, request: Request, _tok: Upload) -> Any:
    """A bad archive is answered as by ``POST /api/surveys`` (422, 413) and dropped."""
    p = _part(request, upload_id)
    with _lock(upload_id):
        try:
            with open(p, "rb") as f:
                answer = accept_survey(request, f, f"upload-{upload_id}")
        except TagorderError:
            p.unlink(missing_ok=True)
            raise
        p.unlink(missing_ok=True)
    return answer


def upload_resumable(base_url: str, token: str, archive: Path, *, chunk_bytes: int = 1 << 20,
                     client: httpx.Client | None = None, retries: int = 5) -> dict[str, Any]:
    """Send ``archive`` in pieces, resuming from the server's offset after a failed piece;
    returns the finish answer (``{"id", "status"}``)."""
    c = client or httpx.Client(timeout=60)
    h = {"Authorization": f"Bearer {token}"}
    try:
        r = c.post(f"{base_url}/api/uploads", headers=h)
        r.raise_for_status()
        uid = r.json()["id"]
        size = archive.stat().st_size
        offset, failures = 0, 0
        with open(archive, "rb") as f:
            while offset < size:
                f.seek(offset)
                piece = f.read(chunk_bytes)
                try:
                    r = c.put(f"{base_url}/api/uploads/{uid}", params={"offset": offset},
                              content=piece, headers=h)
                    if r.status_code == 409 or r.status_code >= 500:
                        raise httpx.HTTPStatusError("retry", request=r.request, response=r)
                    r.raise_for_status()
                    offset = r.json()["offset"]
                except httpx.HTTPError:
                    failures += 1
                    if failures > retries:
                        raise
                    offset = c.get(f"{base_url}/api/uploads/{uid}").json()["offset"]
        r = c.post(f"{base_url}/api/uploads/{uid}/finish", headers=h)
        r.raise_for_status()
        return r.json()
    finally:
        if client is None:
            c.close()

"""Live surveys: reads and poses streamed in chunks while the robot drives
(``tagorder survey --upload``), filed as a survey when the client says it is finished.

- ``POST /api/surveys/live`` (upload token, the survey's ``survey.json``) opens one: a
  survey in state ``receiving``; its id is the survey's id.
- ``PUT /api/surveys/{id}/chunks/{seq}`` appends chunk ``seq`` (0, 1, 2, ...): the text
  the client's bundle writer appended to ``reads.csv`` and ``poses.csv`` in one flush
  (chunk 0 starts with both header lines). Idempotent per ``seq``: a chunk the server
  has is answered 200 again when its content is the same (409 when it differs); a chunk
  beyond the next one is 409. Every answer says ``next_seq``, the server's acknowledged
  position, which is where a client that lost its connection resumes
  (``GET /api/surveys/{id}/live`` says it too).
- ``POST /api/surveys/{id}/finish`` (the final ``survey.json``, ``catalog.csv`` if any,
  and the number of chunks sent) rebuilds the bundle exactly as the client's writer
  finished it (the journals, then ``reads.parquet`` with one row group per chunk that had
  reads: :func:`~tagorder.acquire.bundle_writer.journal_to_parquet`), checks it as an
  upload is checked and queues it. Its digest is then the one the client's bundle has, so
  uploading that bundle too answers with this survey (and a bundle uploaded first makes
  the finish answer 200 with that survey; the live one is then removed).

The journals live in ``data_dir/live/<id>/`` (``reads.csv``, ``poses.csv`` and
``chunks.jsonl``, one line per chunk written after the journals are synced), so a live
survey survives a restart of the service: journal bytes beyond the last chunk line
(a crash mid-chunk) are cut off before the next chunk is appended.

A live survey that receives no chunk for ``Settings.abandon_after_s`` (24 h; counted from
its opening before the first) is marked ``abandoned`` by the workers
(:meth:`~tagorder.service.worker.Workers.abandon_stale`): its chunks and finish are then
answered 410 with the reason, and everything it was sent stays in its folder, listed with
the survey, until an admin deletes it (``DELETE /api/surveys/{id}``, which removes the
row and the folder). Nothing a client sent is dropped by the expiry itself; the finished
bundle uploaded (``tagorder survey-upload``) is the same survey's content, as a new
survey. Each chunk stamps ``last_chunk_at`` (conditionally on the survey still
receiving) before it is appended, so a chunk and the expiry never both win.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import tempfile
import threading
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any, BinaryIO

from fastapi import APIRouter, Depends, HTTPException, Request
from fastapi import Path as PathParam
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field
from sqlalchemy import delete, select, update
from sqlalchemy.exc import IntegrityError

from tagorder.acquire.bundle_writer import POSE_COLUMNS, READ_COLUMNS, journal_to_parquet
from tagorder.errors import BundleError
from tagorder.io.bundle import CATALOG_FILE, POSES_FILE, READS_CSV, SURVEY_FILE
from tagorder.service.api import MAX_ID, Id, SurveyAccepted, require
from tagorder.service.db import Database
from tagorder.service.models import Survey, Token
from tagorder.service.storage import UploadTooLarge, place, validate

live_router = APIRouter(prefix="/api/surveys", tags=["live surveys"])
OPENAPI_TAG = {"name": "live surveys", "description": (
    "A survey streamed while the robot drives (`tagorder survey --upload`): open it "
    "(`POST /api/surveys/live`), send its chunks in order (`PUT .../chunks/{seq}`, "
    "idempotent per seq; after a dropped connection resume from `next_seq`, which every "
    "answer and `GET .../live` give), then finish it (`POST .../finish`): the bundle is "
    "rebuilt as the client wrote it (the same content digest as the finished bundle "
    "uploaded) and queued. Until then `GET /api/surveys/{id}` shows it `receiving` with "
    "`reads_received`. One that sends no chunk for the service's `abandon_after_s` (24 h) "
    "is `abandoned`: further chunks and its finish are 410, its chunks are kept until an "
    "admin deletes it (`DELETE /api/surveys/{id}`).")}
Upload = Annotated[Token, Depends(require("upload"))]
Admin = Annotated[Token, Depends(require("admin"))]
Seq = Annotated[int, PathParam(ge=0, le=MAX_ID)]
READ_HEADER = ",".join(READ_COLUMNS) + "\n"
POSE_HEADER = ",".join(POSE_COLUMNS) + "\n"
INDEX = "chunks.jsonl"
FINISHED = "finished.json"
_locks: dict[int, list[Any]] = {}  # survey id -> [its lock, threads holding or awaiting it]
_locks_guard = threading.Lock()


class LiveOpen(BaseModel):
    survey_json: str = Field(description="the survey's survey.json, as text")
    name: str = Field("", max_length=200, description="the bundle's folder name")


class LiveChunk(BaseModel):
    reads: str = Field(description="rows appended to reads.csv (chunk 0: with its header)")
    poses: str = Field(description="rows appended to poses.csv (chunk 0: with its header)")


class LiveFinish(BaseModel):
    chunks: int = Field(ge=0, le=MAX_ID, description="how many chunks the client sent")
    survey_json: str = Field(description="the final survey.json, as text")
    catalog_csv: str | None = Field(None, description="catalog.csv, as text, if any")
    digest: str | None = Field(None, pattern="^[0-9a-f]{64}$", description=(
        "the client's content digest of its finished bundle, if it has one: a rebuild "
        "that differs (another pyarrow writing reads.parquet) is said, not hidden"))


class LiveFinished(SurveyAccepted):
    digest_matches: bool | None = Field(None, description=(
        "whether the rebuilt bundle has the client's digest (None: none was sent); when "
        "not, the finished bundle uploaded too would be a second survey"))


class LiveState(BaseModel):
    id: int
    status: str
    next_seq: int = Field(description="the chunks the server has: 0 .. next_seq - 1")
    reads_received: int


# ------------------------------------------------------------------ files
def _dir(request: Request, survey_id: int) -> Path:
    return Path(request.app.state.settings.data_dir) / "live" / str(survey_id)


@contextlib.contextmanager
def _locked(folder: Path, survey_id: int) -> Iterator[None]:
    """One writer per live survey: a thread lock, and a file lock for other processes
    sharing the data folder.

    The thread locks are counted: a survey's entry in ``_locks`` lives while some thread
    holds or awaits its lock and is removed by the last one out, so the table holds only
    the surveys with a request in flight (not every survey ever opened). Taking and
    leaving happen under ``_locks_guard``, so two requests for one survey always share
    one lock: an entry is never removed while another thread counts on it."""
    with _locks_guard:
        entry = _locks.setdefault(survey_id, [threading.Lock(), 0])
        entry[1] += 1
    try:
        with entry[0], _open_lock(folder, survey_id) as f:
            try:
                import fcntl
            except ImportError:  # pragma: no cover - not POSIX: the thread lock only
                yield
                return
            fcntl.flock(f.fileno(), fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(f.fileno(), fcntl.LOCK_UN)
    finally:
        with _locks_guard:
            entry[1] -= 1
            if entry[1] == 0:
                del _locks[survey_id]


def _open_lock(folder: Path, survey_id: int) -> BinaryIO:
    try:
        return open(folder / ".lock", "a+b")
    except FileNotFoundError:  # deleted while this request waited for it
        raise HTTPException(404, f"survey {survey_id} was deleted") from None


def _index(folder: Path) -> list[dict[str, Any]]:
    """The chunks on disk (a partly written last line, from a crash, is not one)."""
    p = folder / INDEX
    if not p.is_file():
        return []
    out = []
    for line in p.read_text(encoding="utf-8").splitlines(keepends=True):
        if not line.endswith("\n"):
            break
        out.append(json.loads(line))
    return out


def _repair(folder: Path, idx: list[dict[str, Any]]) -> None:
    """Cut the journals and the index back to the last whole chunk."""
    ends = (idx[-1]["reads_end"], idx[-1]["poses_end"]) if idx else (0, 0)
    for name, end in zip((READS_CSV, POSES_FILE), ends, strict=True):
        p = folder / name
        if p.stat().st_size != end:
            os.truncate(p, end)
    whole = "".join(json.dumps(c) + "\n" for c in idx).encode()
    p = folder / INDEX
    if p.stat().st_size != len(whole):
        os.truncate(p, len(whole))


def _append(p: Path, data: bytes) -> int:
    with open(p, "ab") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
        return f.tell()


def _survey(db: Database, survey_id: int) -> Survey:
    with db.session() as s:
        row = s.get(Survey, survey_id)
    if row is None:
        raise HTTPException(404, f"no survey {survey_id}")
    return row


def _live_folder(request: Request, survey_id: int) -> Path:
    folder = _dir(request, survey_id)
    if not (folder / SURVEY_FILE).is_file():
        _survey(request.app.state.db, survey_id)  # 404 when there is no such survey
        raise HTTPException(404, f"survey {survey_id} is not a live survey")
    return folder


def _state(survey_id: int, status: str, idx: list[dict[str, Any]]) -> LiveState:
    return LiveState(id=survey_id, status=status, next_seq=len(idx),
                     reads_received=sum(c["rows"] for c in idx))


def _not_receiving(survey_id: int, row: Survey) -> HTTPException:
    """The refusal of a chunk or a finish for a survey that is not receiving: 410 with
    the reason when it was abandoned, else 409."""
    if row.status == "abandoned":
        return HTTPException(410, f"survey {survey_id} was {row.error or 'abandoned'}")
    return HTTPException(409, f"survey {survey_id} is {row.status}, not receiving")


def _check_survey_json(text: str) -> None:
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise BundleError(f"not JSON: {exc.msg}", file=SURVEY_FILE, row=exc.lineno,
                          column=exc.colno) from exc
    if not isinstance(doc, dict):
        raise BundleError("must be a JSON object", file=SURVEY_FILE)


def _check_chunk(seq: int, chunk: LiveChunk) -> int:
    """The chunk's read rows; a malformed chunk is a 422 naming the file."""
    for name, text, head in ((READS_CSV, chunk.reads, READ_HEADER),
                             (POSES_FILE, chunk.poses, POSE_HEADER)):
        if text and not text.endswith("\n"):
            raise BundleError(f"chunk {seq} does not end with a whole row", file=name)
        if (seq == 0) != text.startswith(head):
            raise BundleError(f"chunk {seq} {'lacks' if seq == 0 else 'repeats'} the "
                              "header line", file=name, row=1)
    return chunk.reads.count("\n") - (seq == 0)


# ------------------------------------------------------------------ routes
@live_router.post("/live", status_code=201, response_model=LiveState,
                  responses={422: {"description": "survey.json is not a JSON object"}},
                  summary="Open a live survey (reads streamed in chunks while it runs)")
def open_live(body: LiveOpen, request: Request, _tok: Upload) -> LiveState:
    """The survey shows as ``receiving`` with its reads so far until it is finished."""
    _check_survey_json(body.survey_json)
    db: Database = request.app.state.db
    at = request.app.state.clock()
    with db.session() as s:
        row = Survey(digest=f"live-{uuid.uuid4().hex}", status="receiving",
                     filename=body.name or "live survey", size_bytes=0,
                     method=request.app.state.settings.method, notes_json="[]",
                     reads_received=0, created_at=at, last_chunk_at=at)
        s.add(row)
        s.flush()
        sid = row.id
    folder = _dir(request, sid)
    folder.mkdir(parents=True, exist_ok=True)
    for name in (READS_CSV, POSES_FILE, INDEX):
        (folder / name).touch()
    tmp = folder / f".{SURVEY_FILE}.tmp"
    tmp.write_text(body.survey_json, encoding="utf-8")
    os.replace(tmp, folder / SURVEY_FILE)
    return _state(sid, "receiving", [])


@live_router.get("/{survey_id}/live", response_model=LiveState,
                 summary="A live survey's acknowledged position (where to resume)")
def live_state(survey_id: Id, request: Request) -> LiveState:
    """``next_seq``: the chunks the server has are 0 .. next_seq - 1; a client that lost
    its connection sends ``next_seq`` next."""
    folder = _live_folder(request, survey_id)
    return _state(survey_id, _survey(request.app.state.db, survey_id).status,
                  _index(folder))


@live_router.put("/{survey_id}/chunks/{seq}", response_model=LiveState,
                 responses={409: {"description": "not the next chunk, a different chunk "
                                                 "under a sequence number the server has, "
                                                 "or the survey is no longer receiving"},
                            410: {"description": "the survey was abandoned (no chunk for "
                                                 "the service's abandon_after_s): the "
                                                 "reason"},
                            413: {"description": "over the upload limit"},
                            422: {"description": "not whole CSV rows"}},
                 summary="Append one chunk of a live survey (idempotent per seq)")
def put_chunk(survey_id: Id, seq: Seq, chunk: LiveChunk, request: Request,
              _tok: Upload) -> Any:
    """``reads`` and ``poses``: the rows one flush of the client's bundle writer appended
    to ``reads.csv`` and ``poses.csv`` (chunk 0 starts with both header lines). The
    chunk is on disk (synced) before it is answered; the answer's ``next_seq`` is where
    the client goes on."""
    folder = _live_folder(request, survey_id)
    db: Database = request.app.state.db
    rows = _check_chunk(seq, chunk)
    reads, poses = chunk.reads.encode(), chunk.poses.encode()
    sha = hashlib.sha256(reads + b"\0" + poses).hexdigest()
    with _locked(folder, survey_id):
        idx = _index(folder)
        if seq < len(idx):
            if idx[seq]["sha256"] != sha:
                raise HTTPException(409, f"chunk {seq} is here with other content")
            return _state(survey_id, _survey(db, survey_id).status, idx)
        row = _survey(db, survey_id)
        status = row.status
        if status != "receiving":
            raise _not_receiving(survey_id, row)
        if seq > len(idx):
            return JSONResponse({"detail": f"the server has chunks 0..{len(idx) - 1}; "
                                           f"send {len(idx)} next",
                                 "next_seq": len(idx)}, status_code=409)
        _repair(folder, idx)
        limit = request.app.state.settings.max_upload_bytes
        have = (idx[-1]["reads_end"] + idx[-1]["poses_end"]) if idx else 0
        if have + len(reads) + len(poses) > limit:
            raise UploadTooLarge(f"live survey {survey_id} is over the upload limit of "
                                 f"{limit} bytes")
        with db.session() as s:  # stamped first: the expiry cannot take it meanwhile
            n = s.execute(update(Survey).where(Survey.id == survey_id,
                                               Survey.status == "receiving")
                          .values(last_chunk_at=request.app.state.clock())).rowcount
        if n != 1:  # abandoned (or filed) since it was read
            raise _not_receiving(survey_id, _survey(db, survey_id))
        entry = {"seq": seq, "rows": rows, "sha256": sha,
                 "reads_end": _append(folder / READS_CSV, reads),
                 "poses_end": _append(folder / POSES_FILE, poses)}
        _append(folder / INDEX, (json.dumps(entry) + "\n").encode())
        idx.append(entry)
        state = _state(survey_id, status, idx)
        with db.session() as s:
            s.execute(update(Survey).where(Survey.id == survey_id,
                                           Survey.status == "receiving")
                      .values(reads_received=state.reads_received))
        return state


@live_router.post("/{survey_id}/finish", status_code=202, response_model=LiveFinished,
                  responses={200: {"model": LiveFinished,
                                   "description": "finished already, or the same survey "
                                                  "was uploaded before (its id)"},
                             409: {"description": "chunks are missing"},
                             410: {"description": "the survey was abandoned: the reason"},
                             422: {"description": "not a readable bundle: the loader's "
                                                  "file/row/column message"}},
                  summary="Finish a live survey: the bundle rebuilt, checked and queued")
def finish_live(survey_id: Id, body: LiveFinish, request: Request, _tok: Upload) -> Any:
    """A bundle the loader refuses is answered 422 and the survey stays ``receiving``
    with everything it was sent (nothing is dropped).

    The rebuilt bundle is loaded once, as an upload is (:func:`storage.place`); only when
    it is refused is the journal as sent loaded too, so that the error names the row and
    column of ``reads.csv`` that the client wrote (its error when it has one, else the
    rebuilt bundle's)."""
    folder = _live_folder(request, survey_id)
    db: Database = request.app.state.db
    settings = request.app.state.settings
    with _locked(folder, survey_id):
        if (folder / FINISHED).is_file():
            return JSONResponse(json.loads((folder / FINISHED).read_text()), status_code=200)
        row = _survey(db, survey_id)
        if row.status == "abandoned":
            raise _not_receiving(survey_id, row)
        idx = _index(folder)
        if body.chunks != len(idx):
            return JSONResponse({"detail": f"the server has {len(idx)} of {body.chunks} "
                                           f"chunks; send from {len(idx)}",
                                 "next_seq": len(idx)}, status_code=409)
        _check_survey_json(body.survey_json)
        _repair(folder, idx)
        data_dir = Path(settings.data_dir)
        (data_dir / "incoming").mkdir(parents=True, exist_ok=True)
        work = Path(tempfile.mkdtemp(dir=data_dir / "incoming"))
        try:
            root = _journal_bundle(folder, work / "bundle", body)
            blocks = [c["rows"] for c in idx if c["rows"]]
            try:
                if blocks:
                    journal_to_parquet(root, blocks)
                stored, notes = place(root, data_dir)  # the one load: the bundle as stored
            except Exception:
                if blocks:  # refused as rebuilt: the journal as sent says where, when it can
                    validate(_journal_bundle(folder, work / "journal", body))
                raise
        finally:
            shutil.rmtree(work, ignore_errors=True)
        matches = None if body.digest is None else body.digest == stored.digest
        if matches is False:
            notes.append(f"rebuilt from the live chunks, this bundle's digest "
                         f"{stored.digest[:12]}… differs from the client's "
                         f"{body.digest[:12]}… (reads.parquet written by another pyarrow?): "
                         "its finished bundle uploaded too would be a second survey")
        answer, code = _file(db, survey_id, stored.digest, stored.size_bytes, notes)
        answer["digest_matches"] = matches
        (folder / FINISHED).write_text(json.dumps(answer))
        for name in (READS_CSV, POSES_FILE):
            (folder / name).unlink(missing_ok=True)
    request.app.state.workers.wake.set()
    return JSONResponse(answer, status_code=code)


@live_router.delete("/{survey_id}", status_code=200, response_model=LiveState,
                    responses={409: {"description": "the survey is not abandoned"}},
                    summary="Delete an abandoned live survey and what it was sent (admin)")
def delete_abandoned(survey_id: Id, request: Request, _tok: Admin) -> LiveState:
    """Only an ``abandoned`` live survey can be deleted: its row and its folder (the
    chunks) go. The answer is its state just before."""
    folder = _live_folder(request, survey_id)
    db: Database = request.app.state.db
    with _locked(folder, survey_id):
        row = _survey(db, survey_id)
        if row.status != "abandoned":
            raise HTTPException(409, f"survey {survey_id} is {row.status}; only an "
                                     "abandoned live survey can be deleted")
        state = _state(survey_id, row.status, _index(folder))
        with db.session() as s:
            n = s.execute(delete(Survey).where(Survey.id == survey_id,
                                               Survey.status == "abandoned")).rowcount
        if n != 1:  # pragma: no cover - abandoned rows change only here
            raise HTTPException(409, f"survey {survey_id} changed meanwhile")
        shutil.rmtree(folder)
    return state


def _journal_bundle(folder: Path, root: Path, body: LiveFinish) -> Path:
    """The live survey's journals with the finish's ``survey.json`` and ``catalog.csv``, as
    a bundle folder ``root`` (reads as ``reads.csv``)."""
    root.mkdir()
    for name in (READS_CSV, POSES_FILE):
        shutil.copyfile(folder / name, root / name)
    (root / SURVEY_FILE).write_bytes(body.survey_json.encode())
    if body.catalog_csv is not None:
        (root / CATALOG_FILE).write_bytes(body.catalog_csv.encode())
    return root


def _file(db: Database, survey_id: int, digest: str, size: int, notes: list[str]
          ) -> tuple[dict[str, Any], int]:
    """The live survey becomes the stored bundle's survey, queued; or, when that bundle
    is a survey already, the live one is removed and that one is the answer. (A finish
    under way when the survey is found abandoned wins: it has every chunk.)"""
    try:
        with db.session() as s:
            s.execute(update(Survey).where(Survey.id == survey_id).values(
                digest=digest, status="queued", size_bytes=size,
                notes_json=json.dumps(notes), error=None, finished_at=None))
        return SurveyAccepted(id=survey_id, status="queued").model_dump(), 202
    except IntegrityError:
        with db.session() as s:
            other = s.scalar(select(Survey).where(Survey.digest == digest))
            if other is None:  # pragma: no cover - a unique violation on another column
                raise
            s.execute(delete(Survey).where(Survey.id == survey_id))
            return SurveyAccepted(id=other.id, status=other.status,
                                  duplicate=True).model_dump(), 200

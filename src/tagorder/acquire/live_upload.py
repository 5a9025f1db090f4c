"""``tagorder survey --upload``: the survey streamed to a tagorder service while it runs.

Every flush of the bundle writer (once a second) becomes one chunk: the text just
appended to ``reads.csv`` and ``poses.csv``. :meth:`LiveUpload.add` only writes it to the
spool, ``<bundle>/.upload/chunk-NNNNNN.json`` (synced; a hidden folder, so not part of
the bundle's content or digest), and returns: the survey never waits for the network. A
thread sends the spool in order (the service's live API, :mod:`tagorder.service.live`),
removes each chunk the server acknowledged and, after a failure (connection refused or
dropped, a timeout, a 5xx, the service restarting), waits with exponential backoff, asks
the server for its acknowledged position and resumes from there: a chunk whose answer
was lost is not sent twice (and would be answered as the same chunk if it were), none is
skipped. :meth:`LiveUpload.finish`, after the survey, waits for the spool to empty and
files the survey with its final ``survey.json`` and ``catalog.csv``.

``.upload/state.json`` records the service, the live survey's id and how many chunks
were made, so that :func:`resume_upload` can finish an upload that a stopped client left.
"""

from __future__ import annotations

import json
import os
import threading
from pathlib import Path
from typing import Any

import httpx

from tagorder.io.bundle import CATALOG_FILE, SURVEY_FILE

SPOOL = ".upload"
STATE = "state.json"


class UploadFailed(RuntimeError):
    """The service refused the live upload for good (a 4xx other than a conflict), or the
    spool did not empty in time; the bundle and the spool are kept. ``gone``: the service
    abandoned the live survey (410: no chunk for too long); the finished bundle can still
    be uploaded whole (:func:`send_survey` does)."""

    def __init__(self, message: str, *, gone: bool = False) -> None:
        super().__init__(message)
        self.gone = gone


def _write_synced(p: Path, text: str) -> None:
    tmp = p.with_name(f".{p.name}.tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, p)


class LiveUpload:
    """A live survey's sender (module docstring).

    Parameters
    ----------
    base_url : str
        The service, e.g. ``http://host:8000`` (``""`` with a TestClient).
    token : str
        An ``upload``-scope token.
    client : httpx.Client, optional
        The client to use (tests pass FastAPI's TestClient); default one of our own.
    backoff_s : tuple of float
        First and longest wait between failed tries, wall-clock seconds.
    request_timeout_s : float
        Per request, for the client made here.
    """

    def __init__(self, base_url: str, token: str, *, client: httpx.Client | None = None,
                 backoff_s: tuple[float, float] = (0.2, 5.0),
                 request_timeout_s: float = 10.0) -> None:
        self.base = base_url.rstrip("/")
        self.headers = {"Authorization": f"Bearer {token}"}
        self._own = client is None
        self.client = client or httpx.Client(timeout=request_timeout_s)
        self.backoff_s = backoff_s
        self.survey_id: int | None = None
        self.n_chunks = 0
        """Chunks made so far (their seq are 0 .. n_chunks - 1)."""
        self.acked = 0
        """The server's acknowledged position (chunks it has)."""
        self.retries = 0
        self.last_error: str | None = None
        self.answer: dict[str, Any] | None = None
        self.spool: Path | None = None
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._finish: dict[str, Any] | None = None
        self._fatal: str | None = None
        self._gone = False
        self._done = threading.Event()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._synced = True

    # -------------------------------------------------------------- the survey's side
    def start(self, bundle_dir: str | Path) -> None:
        """Begin sending the bundle at ``bundle_dir`` (its ``survey.json`` written); an
        existing ``.upload/state.json`` there (an upload left unfinished) is resumed."""
        self.bundle = Path(bundle_dir)
        self.spool = self.bundle / SPOOL
        self.spool.mkdir(exist_ok=True)
        st = self.spool / STATE
        if st.is_file():
            old = json.loads(st.read_text(encoding="utf-8"))
            if old.get("url") == self.base:
                self.survey_id, self.n_chunks = old["id"], old["chunks"]
        # a chunk spooled just before a stop, its state.json not yet updated
        seqs = [int(p.stem.split("-")[1]) for p in self.spool.glob("chunk-*.json")]
        self.n_chunks = max([self.n_chunks, *(q + 1 for q in seqs)])
        self._synced = self.survey_id is None
        self._thread = threading.Thread(target=self._run, daemon=True, name="live-upload")
        self._thread.start()

    def add(self, reads_text: str, poses_text: str) -> None:
        """Spool one chunk (the bundle writer's ``on_chunk``); never touches the network."""
        assert self.spool is not None, "start() first"
        with self._lock:
            seq = self.n_chunks
            _write_synced(self.spool / f"chunk-{seq:06d}.json",
                          json.dumps({"reads": reads_text, "poses": poses_text}))
            self.n_chunks = seq + 1
            self._save_state()
        self._wake.set()

    def finish(self, timeout_s: float = 120.0) -> dict[str, Any]:
        """After the survey (and any rewrite of ``survey.json``): wait up to ``timeout_s``
        for every chunk to be acknowledged, file the survey, return the service's answer
        ``{"id", "status", "duplicate", "digest_matches"}`` and remove the spool
        (``digest_matches``: whether the service's rebuild is this bundle, byte for byte).

        Raises
        ------
        UploadFailed
            Refused, or not done in time (the spool is kept: :func:`resume_upload`).
        """
        from tagorder.service.storage import digest_of

        assert self.spool is not None, "start() first"
        catalog = self.bundle / CATALOG_FILE
        self._finish = {"survey_json": (self.bundle / SURVEY_FILE).read_bytes().decode(),
                        "catalog_csv": catalog.read_bytes().decode()
                        if catalog.is_file() else None,
                        "digest": digest_of(self.bundle)}
        self._wake.set()
        if not self._done.wait(timeout_s):
            raise UploadFailed(f"the upload did not finish within {timeout_s:.0f} s "
                               f"({self.acked} of {self.n_chunks} chunks acknowledged; "
                               f"last error: {self.last_error})")
        if self._fatal is not None:
            raise UploadFailed(self._fatal, gone=self._gone)
        assert self.answer is not None
        for p in self.spool.iterdir():
            p.unlink()
        self.spool.rmdir()
        return self.answer

    def close(self) -> None:
        """Stop the sender (what is unsent stays in the spool)."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(10)
        if self._own:
            self.client.close()

    @property
    def pending(self) -> int:
        """Chunks made but not acknowledged."""
        return self.n_chunks - self.acked

    # -------------------------------------------------------------- the sender thread
    def _save_state(self) -> None:
        assert self.spool is not None
        _write_synced(self.spool / STATE, json.dumps(
            {"url": self.base, "id": self.survey_id, "chunks": self.n_chunks}))

    def _call(self, method: str, path: str, **kw) -> httpx.Response:
        headers = {**self.headers, **kw.pop("headers", {})}
        r = self.client.request(method, f"{self.base}{path}", headers=headers, **kw)
        if r.status_code >= 500:
            r.raise_for_status()
        if r.status_code >= 400 and r.status_code != 409:
            self._gone = r.status_code == 410
            self._fatal = (f"{method} {path}: {r.status_code} "
                           f"{r.text[:500]} (the bundle and its spool are kept)")
        return r

    def _run(self) -> None:
        wait = self.backoff_s[0]
        while not self._stop.is_set() and self._fatal is None:
            try:
                self._wake.clear()  # before the step: a wake-up set during it is kept
                if self._step():
                    wait = self.backoff_s[0]
                    continue
                if self._done.is_set():
                    return
                self._wake.wait(0.5)
            except httpx.HTTPError as exc:  # down, dropped, restarting: back off, resume
                self.retries += 1
                self.last_error = f"{type(exc).__name__}: {exc}"
                self._stop.wait(wait)
                wait = min(2 * wait, self.backoff_s[1])
                try:
                    self._resync()
                except httpx.HTTPError:
                    pass
            except Exception as exc:  # a bug or the disk: say so at finish, keep the spool
                self._fatal = f"the sender stopped: {type(exc).__name__}: {exc}"
        if self._fatal is not None:
            self._done.set()

    def _resync(self) -> None:
        """Ask the server where it is; forget the chunks it has."""
        if self.survey_id is None:
            return
        r = self._call("GET", f"/api/surveys/{self.survey_id}/live")
        if r.status_code == 200:
            self._acked(r.json()["next_seq"])

    def _acked(self, next_seq: int) -> None:
        assert self.spool is not None
        for seq in range(self.acked, min(next_seq, self.n_chunks)):
            (self.spool / f"chunk-{seq:06d}.json").unlink(missing_ok=True)
        self.acked = max(self.acked, next_seq)

    def _step(self) -> bool:
        """One request; True when it made progress."""
        assert self.spool is not None
        if self.survey_id is None:
            r = self._call("POST", "/api/surveys/live", json={
                "survey_json": (self.bundle / SURVEY_FILE).read_bytes().decode(),
                "name": self.bundle.name})
            if r.status_code != 201:
                return False
            with self._lock:
                self.survey_id = r.json()["id"]
                self._save_state()
            return True
        if not self._synced:  # resumed: where is the server?
            self._resync()
            self._synced = True
            return True
        if self.acked < self.n_chunks:
            seq = self.acked
            p = self.spool / f"chunk-{seq:06d}.json"
            if not p.is_file():
                self._fatal = f"{p}: chunk {seq} is not in the spool (unacknowledged)"
                return False
            r = self._call("PUT", f"/api/surveys/{self.survey_id}/chunks/{seq}",
                           content=p.read_bytes(),
                           headers={"Content-Type": "application/json"})
            if r.status_code == 200:
                self._acked(r.json()["next_seq"])
                return True
            if r.status_code == 409:
                self._resync()
                if self.acked <= seq:  # the server does not have it, yet refuses it
                    self._fatal = f"chunk {seq}: {r.text[:500]}"
            return False
        if self._finish is None:
            return False
        r = self._call("POST", f"/api/surveys/{self.survey_id}/finish",
                       json={"chunks": self.n_chunks, **self._finish})
        if r.status_code in (200, 202):
            self.answer = r.json()
            self._done.set()
            return False
        if r.status_code == 409:
            self._resync()
            if self.acked >= self.n_chunks:
                self._fatal = f"finish: {r.text[:500]}"
        return False


def resume_upload(bundle_dir: str | Path, base_url: str, token: str, *,
                  client: httpx.Client | None = None, timeout_s: float = 120.0
                  ) -> dict[str, Any]:
    """Finish the live upload a stopped ``tagorder survey --upload`` left in
    ``bundle_dir/.upload`` (the chunks still spooled, then the finish); returns the
    service's answer."""
    up = LiveUpload(base_url, token, client=client)
    try:
        up.start(bundle_dir)
        if up.survey_id is None and up.n_chunks == 0:
            raise UploadFailed(f"{Path(bundle_dir) / SPOOL / STATE}: no live upload to "
                               f"{up.base} to resume")
        return up.finish(timeout_s)
    finally:
        up.close()


def send_survey(bundle_dir: str | Path, base_url: str, token: str, *,
                client: httpx.Client | None = None, timeout_s: float = 120.0
                ) -> tuple[dict[str, Any], str | None]:
    """``tagorder survey-upload``: finish the live upload left in ``bundle_dir/.upload``
    (:func:`resume_upload`), or else upload the whole bundle (resumable,
    :func:`tagorder.acquire.upload.upload_bundle`); the whole bundle too when the service
    has abandoned the live survey (no chunk for too long). Returns the service's answer
    and, after that fallback, a note saying so.

    Raises
    ------
    UploadFailed, httpx.HTTPError, OSError
    """
    from tagorder.acquire.upload import upload_bundle

    note = None
    if (Path(bundle_dir) / SPOOL).is_dir():
        try:
            return resume_upload(bundle_dir, base_url, token, client=client,
                                 timeout_s=timeout_s), None
        except UploadFailed as exc:
            if not exc.gone:
                raise
            note = (f"the service abandoned the live survey ({exc}); the whole bundle was "
                    "uploaded instead")
    return upload_bundle(bundle_dir, base_url, token, client=client), note

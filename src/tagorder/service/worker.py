"""Workers: threads of the service process that take queued surveys off the database,
process them (:mod:`tagorder.service.processing`) and send alert notifications
(:mod:`tagorder.service.notify`), all off the request path.

A survey is claimed by one conditional UPDATE (``status`` queued → running), so several
workers, in one process or in several sharing the database, never take the same survey.
The claiming worker writes a heartbeat every ``lease_s / 4``; a running survey whose
heartbeat is older than ``lease_s`` belonged to a process that died and is claimed again
(after ``max_attempts`` such claims it is failed with the reason). A failure is recorded
with its error, never dropped.

Between claims the workers also look after live surveys (:meth:`Workers.abandon_stale`,
at most once a minute per process): one that has received no chunk for
``abandon_after_s`` is marked abandoned, each by a conditional UPDATE that a chunk
arriving meanwhile defeats. Its chunks stay on disk until it is deleted.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import os
import socket
import threading
import time
import traceback
import uuid
from collections.abc import Callable

from sqlalchemy import func, or_, select, update
from sqlalchemy.exc import IntegrityError

from tagorder.errors import BundleError, TagorderError
from tagorder.service.db import Database
from tagorder.service.models import Survey, now
from tagorder.service.settings import Settings

log = logging.getLogger("tagorder.service")


class Workers:
    """``settings.workers`` survey threads and one notification thread.

    ``clock`` is the service's time (:func:`~tagorder.service.models.now`; tests pass
    their own), the one the live API stamps chunks with."""

    SWEEP_S = 60.0
    """How often (at most) a process looks for abandoned live surveys."""

    def __init__(self, db: Database, settings: Settings,
                 clock: Callable[[], dt.datetime] = now) -> None:
        self.db = db
        self.settings = settings
        self.clock = clock
        self._sweep_lock = threading.Lock()
        self._next_sweep = 0.0
        self.stop = threading.Event()
        self.wake = threading.Event()
        self.threads: list[threading.Thread] = []
        self.name = f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:6]}"

    def start(self) -> None:
        from tagorder.service.notify import Notifier

        for i in range(self.settings.workers):
            t = threading.Thread(target=self._loop, name=f"tagorder-worker-{i}", daemon=True)
            t.start()
            self.threads.append(t)
        if self.settings.workers:
            notifier = Notifier(self.db, self.settings)
            t = threading.Thread(target=notifier.run, args=(self.stop,),
                                 name="tagorder-notifier", daemon=True)
            t.start()
            self.threads.append(t)

    def shutdown(self, timeout_s: float = 5.0) -> None:
        self.stop.set()
        self.wake.set()
        for t in self.threads:
            t.join(timeout_s)

    def _loop(self) -> None:
        while not self.stop.is_set():
            self._maintain()
            try:
                sid = self.claim()
            except Exception:  # the database is away for a moment: try again later
                log.exception("claiming a survey failed")
                sid = None
            if sid is None:
                self.wake.wait(self.settings.poll_s)
                self.wake.clear()
                continue
            self.process(sid)

    def _maintain(self) -> None:
        """:meth:`abandon_stale`, by one worker thread at a time, at most every
        ``SWEEP_S`` seconds."""
        if not self.settings.abandon_after_s or not self._sweep_lock.acquire(blocking=False):
            return
        try:
            if time.monotonic() < self._next_sweep:
                return
            self._next_sweep = time.monotonic() + min(self.SWEEP_S,
                                                      self.settings.abandon_after_s / 4)
            self.abandon_stale()
        except Exception:  # the database is away for a moment: the next sweep will do
            log.exception("looking for abandoned live surveys failed")
        finally:
            self._sweep_lock.release()

    def abandon_stale(self) -> list[int]:
        """Mark abandoned every live survey that has received no chunk (or, before its
        first, was opened) more than ``abandon_after_s`` ago by :attr:`clock`; returns
        their ids. Each is one conditional UPDATE (still receiving, still stale), so a
        chunk stamped meanwhile keeps its survey receiving. The error says since when and
        that the chunks are kept."""
        limit = self.settings.abandon_after_s
        if not limit:
            return []
        at = self.clock()
        cutoff = at - dt.timedelta(seconds=limit)
        last = func.coalesce(Survey.last_chunk_at, Survey.created_at)
        with self.db.session() as session:
            cands = session.execute(select(Survey.id, last).where(
                Survey.status == "receiving", last < cutoff).order_by(Survey.id)).all()
        done = []
        for sid, since in cands:
            with self.db.session() as session:
                n = session.execute(update(Survey).where(
                    Survey.id == sid, Survey.status == "receiving", last < cutoff).values(
                    status="abandoned", finished_at=at,
                    error=f"abandoned: no chunk for over {_duration(limit)} (the last at "
                          f"{_utc(since)}); it takes no more chunks. What it was sent is "
                          f"kept until it is deleted (DELETE /api/surveys/{sid}, admin); "
                          "upload the finished bundle as a new survey "
                          "(tagorder survey-upload)")).rowcount
            if n == 1:
                log.info("live survey %s abandoned (no chunk since %s)", sid, _utc(since))
                done.append(int(sid))
        return done

    def claim(self) -> int | None:
        """Take the oldest queued survey, or a running one whose worker died."""
        s = self.settings
        stale = now() - dt.timedelta(seconds=s.lease_s)
        with self.db.session() as session:
            cands = session.execute(
                select(Survey.id, Survey.status, Survey.attempts, Survey.heartbeat_at)
                .where(or_(Survey.status == "queued",
                           (Survey.status == "running") & (Survey.heartbeat_at < stale)))
                .order_by(Survey.id).limit(10)).all()
        for sid, status, attempts, beat in cands:
            with self.db.session() as session:
                cond = (Survey.status == status) & (Survey.attempts == attempts)
                if status == "running":
                    cond = cond & (Survey.heartbeat_at == beat)
                if attempts >= s.max_attempts:
                    n = session.execute(update(Survey).where(Survey.id == sid, cond).values(
                        status="failed", finished_at=now(),
                        error=f"processing was interrupted {attempts} times (the worker "
                              "died each time); not retried")).rowcount
                    continue
                n = session.execute(update(Survey).where(Survey.id == sid, cond).values(
                    status="running", attempts=attempts + 1, worker=self.name,
                    heartbeat_at=now(), started_at=now())).rowcount
            if n == 1:
                return int(sid)
        return None

    def _beat(self, sid: int, done: threading.Event) -> None:
        while not done.wait(self.settings.lease_s / 4):
            try:
                with self.db.session() as session:
                    session.execute(update(Survey).where(
                        Survey.id == sid, Survey.worker == self.name,
                        Survey.status == "running").values(heartbeat_at=now()))
            except Exception:
                log.exception("heartbeat of survey %s failed", sid)

    def process(self, sid: int) -> None:
        """Process claimed survey ``sid`` and record done or failed."""
        from tagorder.service.processing import locate_stored

        done = threading.Event()
        beat = threading.Thread(target=self._beat, args=(sid, done), daemon=True)
        beat.start()
        try:
            with self.db.session() as session:
                survey = session.get(Survey, sid)
                assert survey is not None
                path = self.settings.data_dir / "surveys" / survey.digest
                method = survey.method
            result, bundle, notes = locate_stored(
                self.db, path, method, misplaced_rate=self.settings.misplaced_rate)
            self.record_done(sid, result, bundle, notes)
        except Exception as exc:
            if isinstance(exc, BundleError):
                from tagorder.service.storage import relative_error

                msg = str(relative_error(exc, self.settings.data_dir / "surveys"
                                         / _digest(self.db, sid)))
            elif isinstance(exc, TagorderError | ValueError | KeyError):
                msg = f"{type(exc).__name__}: {exc}"
            else:
                msg = "".join(traceback.format_exception_only(exc)).strip()
                log.exception("survey %s failed", sid)
            try:
                with self.db.session() as session:
                    session.execute(update(Survey).where(
                        Survey.id == sid, Survey.worker == self.name).values(
                        status="failed", error=msg, finished_at=now()))
            except Exception:
                log.exception("recording the failure of survey %s failed", sid)
        finally:
            done.set()

    def record_done(self, sid: int, result, bundle, notes: list[str], *,
                    tries: int = 3) -> int:
        """Record survey ``sid``'s measurements and alerts and mark it done, in one
        transaction; returns how many tries it took.

        Two surveys of one shelf recorded at once can both find no open alert for an item
        and both insert one: the database refuses the second (the partial unique index
        ``uq_alerts_unresolved``), and the transaction is then made again, finding the
        other's alert and updating it."""
        from tagorder.service.processing import record

        for attempt in range(1, tries + 1):
            try:
                with self.db.session() as session:
                    record(session, self.settings, sid, result, bundle)
                    mine = session.execute(update(Survey).where(
                        Survey.id == sid, Survey.worker == self.name).values(
                        status="done", result_json=json.dumps(result.to_json()),
                        notes_json=json.dumps(notes), finished_at=now(),
                        error=None)).rowcount
                    if mine != 1:  # another worker took it over (we were presumed dead)
                        session.rollback()
                return attempt
            except IntegrityError:
                if attempt == tries:
                    raise
                log.info("survey %s: an alert was opened meanwhile; recording again", sid)
        raise AssertionError("unreachable")  # pragma: no cover


def _duration(seconds: float) -> str:
    """``24 h``, ``90 min``, ``30 s``."""
    for unit, n in (("h", 3600), ("min", 60)):
        if seconds >= n and seconds % n == 0:
            return f"{seconds / n:g} {unit}"
    return f"{seconds:g} s"


def _utc(t: dt.datetime) -> str:
    """An ISO time in UTC (SQLite hands back naive times, which are UTC)."""
    t = t.replace(tzinfo=dt.UTC) if t.tzinfo is None else t.astimezone(dt.UTC)
    return t.isoformat(timespec="seconds")


def _digest(db: Database, sid: int) -> str:
    with db.session() as session:
        return session.get(Survey, sid).digest  # type: ignore[union-attr]

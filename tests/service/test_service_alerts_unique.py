"""One unresolved alert per (shelf, item), enforced by the database (the partial unique
index of migration 0002), on SQLite and PostgreSQL; and two surveys of one shelf recorded
at once end with one alert per misplaced item, both surveys done."""

from __future__ import annotations

import threading
import time

import pytest
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError

from tagorder.service import Settings
from tagorder.service.db import Database, upgrade
from tagorder.service.models import Alert, Measurement, Shelf, Survey, now
from tagorder.service.worker import Workers


def _alert(shelf_id: int, survey_id: int, status: str = "open") -> Alert:
    return Alert(shelf_id=shelf_id, survey_id=survey_id, epc="E1", label="", status=status,
                 found_rank=0, found_between_json="[]", expected_position=0,
                 belongs_between_json="[]", created_at=now())


@pytest.fixture
def db(db_url):
    d = Database(db_url)
    upgrade(d.engine)
    yield d
    d.dispose()


def _survey(session, digest: str, worker: str = "") -> int:
    s = Survey(digest=digest, status="running", worker=worker, created_at=now())
    session.add(s)
    session.flush()
    return s.id


def test_the_database_refuses_a_second_unresolved_alert(db):
    with db.session() as s:
        shelf = Shelf(name="A")
        s.add(shelf)
        s.flush()
        sid = _survey(s, "a" * 64)
        s.add(_alert(shelf.id, sid))
        shelf_id = s.get(Shelf, shelf.id).id
    for status in ("open", "acked"):
        with pytest.raises(IntegrityError), db.session() as s:
            s.add(_alert(shelf_id, sid, status))
    with db.session() as s:  # resolved ones are history: any number
        s.add(_alert(shelf_id, sid, "resolved"))
        s.add(_alert(shelf_id, sid, "resolved"))
    with db.session() as s:  # once the open one is resolved, a new one may open
        s.execute(Alert.__table__.update().where(Alert.status == "open")
                  .values(status="resolved"))
        s.add(_alert(shelf_id, sid))
    with db.session() as s:
        assert s.scalar(select(func.count()).select_from(Alert)) == 4


def test_two_surveys_of_one_shelf_recorded_at_once(db, db_url, shelves, tmp_path,
                                                   monkeypatch):
    """The first transaction holds its new alerts uncommitted while the second records
    the same shelf: on PostgreSQL the second's inserts wait on the index, fail when the
    first commits, and the second records again (updating the alerts); SQLite lets one
    writer in at a time. Either way: one alert per item, both surveys done."""
    from tagorder.service import processing

    settings = Settings(db_url=db_url, data_dir=tmp_path / "data", workers=0)
    result, bundle, notes = processing.locate_stored(db, shelves[0], "default")
    assert result.misplacements  # so that there are alerts to race for
    workers = Workers(db, settings)
    with db.session() as s:
        ids = [_survey(s, c * 64, workers.name) for c in "cd"]
    real = processing.record
    first_in = threading.Event()

    def held(session, *a, **kw):
        new = real(session, *a, **kw)
        if not first_in.is_set():
            first_in.set()
            time.sleep(1.5)  # the other records meanwhile, before this commits
        return new

    monkeypatch.setattr(processing, "record", held)
    tries = {}

    def run(sid):
        tries[sid] = workers.record_done(sid, result, bundle, notes)

    a = threading.Thread(target=run, args=(ids[0],))
    a.start()
    assert first_in.wait(30)
    b = threading.Thread(target=run, args=(ids[1],))
    b.start()
    a.join(60)
    b.join(60)
    with db.session() as s:
        assert [s.get(Survey, i).status for i in ids] == ["done", "done"]
        assert s.scalar(select(func.count()).select_from(Measurement)) == 2
        rows = s.execute(select(Alert.epc, func.count()).where(Alert.status == "open")
                         .group_by(Alert.epc)).all()
    assert sorted(e for e, _ in rows) == sorted(m.epc for m in result.misplacements)
    assert all(n == 1 for _, n in rows)
    if db_url.startswith("postgresql"):
        assert sorted(tries.values()) == [1, 2]  # the race happened and was refused
    else:
        assert tries == {ids[0]: 1, ids[1]: 1}


def test_migration_folds_duplicates_an_older_version_made(db_url):
    """A database at 0001 with two open alerts of one item (uniqueness was only in code):
    the upgrade keeps the newest open, resolves the older, then makes the index."""
    d = Database(db_url)
    try:
        upgrade(d.engine, "0001")
        with d.engine.begin() as c:
            c.execute(Shelf.__table__.insert().values(id=1, name="A", updated_at=now()))
            c.execute(Survey.__table__.insert().values(
                id=1, digest="e" * 64, status="done", filename="", size_bytes=0,
                method="default", notes_json="[]", attempts=1, created_at=now()))
            for i in (1, 2, 3):
                c.execute(Alert.__table__.insert().values(
                    id=i, shelf_id=1, survey_id=1, epc="E1" if i < 3 else "E2", label="",
                    status="open", found_rank=0, found_between_json="[]",
                    expected_position=0, belongs_between_json="[]", created_at=now()))
        upgrade(d.engine)
        with d.session() as s:
            got = {a.id: (a.status, a.resolved_at is not None) for a in s.scalars(
                select(Alert))}
            assert got == {1: ("resolved", True), 2: ("open", False), 3: ("open", False)}
            assert s.get(Survey, 1).reads_received is None
        with pytest.raises(IntegrityError), d.session() as s:
            s.add(_alert(1, 1))  # E1 again, beside the open one
    finally:
        d.dispose()

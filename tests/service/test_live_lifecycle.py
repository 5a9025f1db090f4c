"""A live survey's life on the service, without the emulators: the per-survey locks,
the finish's one load of the bundle, and the expiry of abandoned surveys (an injected
clock, no sleeping)."""

from __future__ import annotations

import datetime as dt
import json
import threading

import pytest
from conftest import bearer, make_token
from fastapi.testclient import TestClient

from tagorder.service import Settings, create_app
from tagorder.service import live as live_mod

HEAD_R = "time_s,epc,antenna,frequency_hz,phase_rad,rssi_dbm,channel,doppler_hz\n"
HEAD_P = "time_s,x_m,y_m,z_m,heading_rad\n"
SURVEY = json.dumps({"format": "tagorder-survey/1", "antennas": {
    "1": {"offset_m": [0, 0, 0.3], "boresight": [0, 1, 0]}}})
C0 = {"reads": HEAD_R + "0.5,E1,1,9.2e8,1.0,-50,1,0\n",
      "poses": HEAD_P + "0.0,0,0,0,0\n1.0,0.1,0,0,0\n"}
C1 = {"reads": "1.5,E1,1,9.2e8,1.1,-50,1,0\n", "poses": "2.0,0.2,0,0,0\n"}


def _app(tmp_path, **kw):
    return create_app(Settings(db_url=f"sqlite:///{tmp_path / 'db'}",
                               data_dir=tmp_path / "data", workers=0, **kw))


def _open(c, h) -> int:
    r = c.post("/api/surveys/live", headers=h, json={"survey_json": SURVEY})
    assert r.status_code == 201, r.json()
    return r.json()["id"]


# ------------------------------------------------------------------ locks
def test_a_surveys_lock_is_shared_while_in_use_and_then_forgotten(tmp_path):
    """Two requests for one survey always get the same lock: the entry outlives the
    holder while another waits, and goes once nobody holds or awaits it."""
    sid = 7
    inside, seen = threading.Event(), []
    release = [threading.Event() for _ in range(3)]

    def hold(i: int) -> None:
        with live_mod._locked(tmp_path, sid):
            seen.append((i, live_mod._locks[sid][0]))
            inside.set()
            release[i].wait(10)

    a = threading.Thread(target=hold, args=(0,))
    a.start()
    assert inside.wait(10)
    inside.clear()
    b = threading.Thread(target=hold, args=(1,))
    b.start()
    for _ in range(1000):  # b is waiting on a's lock
        with live_mod._locks_guard:
            if live_mod._locks[sid][1] == 2:
                break
        threading.Event().wait(0.005)
    assert live_mod._locks[sid][1] == 2
    release[0].set()
    a.join(10)
    assert inside.wait(10)  # b holds it now; the entry was not dropped under it
    c = threading.Thread(target=hold, args=(2,))
    c.start()
    release[1].set()
    b.join(10)
    release[2].set()
    c.join(10)
    assert [i for i, _ in seen] == [0, 1, 2]
    assert len({id(lk) for _, lk in seen}) == 1  # one lock for the survey, throughout
    assert sid not in live_mod._locks


def test_locks_do_not_pile_up_over_many_surveys(tmp_path):
    app = _app(tmp_path)
    with TestClient(app) as c:
        h = bearer(make_token(c.app, "upload"))
        for i in range(5):  # the last one is the first's bundle again: removed at finish
            sid = _open(c, h)
            body = {**C0, "reads": C0["reads"].replace("1.0,", f"1.{i % 4},")}
            for _ in range(2):
                assert c.put(f"/api/surveys/{sid}/chunks/0", headers=h,
                             json=body).status_code == 200
            r = c.post(f"/api/surveys/{sid}/finish", headers=h,
                       json={"chunks": 1, "survey_json": SURVEY})
            assert r.status_code == (200 if i == 4 else 202), r.json()
        assert live_mod._locks == {}


def test_concurrent_chunks_of_one_survey_are_appended_once_each(tmp_path):
    app = _app(tmp_path)
    with TestClient(app) as c:
        h = bearer(make_token(c.app, "upload"))
        sid = _open(c, h)
        chunks = [C0] + [{"reads": f"{1 + i}.5,E1,1,9.2e8,1.1,-50,1,0\n",
                          "poses": f"{2 + i}.0,0.2,0,0,0\n"} for i in range(6)]
        errors: list[str] = []

        def sender() -> None:  # every thread sends every chunk in order, as retries do
            for seq, body in enumerate(chunks):
                while True:
                    r = c.put(f"/api/surveys/{sid}/chunks/{seq}", headers=h, json=body)
                    if r.status_code == 200:
                        break
                    if r.status_code != 409 or "next_seq" not in r.json():
                        errors.append(r.text)
                        return

        ts = [threading.Thread(target=sender) for _ in range(4)]
        for t in ts:
            t.start()
        for t in ts:
            t.join(60)
        assert not errors
        st = c.get(f"/api/surveys/{sid}/live").json()
        assert st["next_seq"] == len(chunks) and st["reads_received"] == len(chunks)
        folder = tmp_path / "data" / "live" / str(sid)
        assert (folder / "reads.csv").read_text().count("\n") == len(chunks) + 1
        assert live_mod._locks == {}


# ------------------------------------------------------------------ finish
def test_finish_loads_the_bundle_once(tmp_path, monkeypatch):
    import tagorder.io

    calls = []
    real = tagorder.io.load_bundle

    def counting(root, **kw):
        calls.append(sorted(p.name for p in root.iterdir()))
        return real(root, **kw)

    monkeypatch.setattr(tagorder.io, "load_bundle", counting)
    app = _app(tmp_path)
    with TestClient(app) as c:
        h = bearer(make_token(c.app, "upload"))
        sid = _open(c, h)
        for seq, body in enumerate((C0, C1)):
            assert c.put(f"/api/surveys/{sid}/chunks/{seq}", headers=h,
                         json=body).status_code == 200
        r = c.post(f"/api/surveys/{sid}/finish", headers=h,
                   json={"chunks": 2, "survey_json": SURVEY})
        assert r.status_code == 202, r.json()
        assert calls == [["poses.csv", "reads.parquet", "survey.json"]]  # once, as stored


def test_a_refused_finish_names_the_journals_row(tmp_path, monkeypatch):
    app = _app(tmp_path)
    with TestClient(app) as c:
        h = bearer(make_token(c.app, "upload"))
        sid = _open(c, h)
        bad = {"reads": "1.5,E1,1,9.2e8,7.5,-50,1,0\n", "poses": "2.0,0.2,0,0,0\n"}
        for seq, body in enumerate((C0, bad)):
            assert c.put(f"/api/surveys/{sid}/chunks/{seq}", headers=h,
                         json=body).status_code == 200
        r = c.post(f"/api/surveys/{sid}/finish", headers=h,
                   json={"chunks": 2, "survey_json": SURVEY})
        assert r.status_code == 422
        j = r.json()
        assert (j["file"], j["row"], j["column"]) == ("reads.csv", 3, "phase_rad"), j
        assert c.get(f"/api/surveys/{sid}").json()["status"] == "receiving"
        assert not list((tmp_path / "data" / "incoming").iterdir())


# ------------------------------------------------------------------ expiry
T0 = dt.datetime(2030, 5, 1, 8, 0, tzinfo=dt.UTC)


class Clock:
    """The service's time, moved by the test."""

    def __init__(self) -> None:
        self.t = T0

    def __call__(self) -> dt.datetime:
        return self.t

    def at(self, **delta) -> None:
        self.t = T0 + dt.timedelta(**delta)


def test_a_silent_live_survey_is_abandoned_kept_and_refused(tmp_path, db_url):
    clock = Clock()
    app = create_app(Settings(db_url=db_url, data_dir=tmp_path / "data", workers=0,
                              abandon_after_s=3600), clock=clock)
    with TestClient(app) as c:
        h = bearer(make_token(c.app, "upload"))
        admin = bearer(make_token(c.app, "admin"))
        sid = _open(c, h)
        quiet = _open(c, h)  # opened, never sent a chunk: counted from its opening
        busy = _open(c, h)
        clock.at(minutes=10)
        assert c.put(f"/api/surveys/{sid}/chunks/0", headers=h, json=C0).status_code == 200
        sweep = c.app.state.workers.abandon_stale
        clock.at(minutes=59)
        assert c.put(f"/api/surveys/{busy}/chunks/0", headers=h, json=C0).status_code == 200
        clock.at(minutes=65)
        assert sweep() == [quiet]
        clock.at(minutes=69)
        assert sweep() == []  # sid's last chunk is 59 min old
        clock.at(minutes=71)
        assert sweep() == [sid]
        assert sweep() == []
        j = c.get(f"/api/surveys/{sid}").json()
        assert j["status"] == "abandoned" and j["reads_received"] == 1
        assert j["last_chunk_at"] == "2030-05-01T08:10:00+00:00"
        assert "no chunk for over 1 h (the last at 2030-05-01T08:10:00+00:00)" in j["error"]
        listed = {s["id"]: s["status"] for s in c.get("/api/surveys").json()}
        assert listed == {sid: "abandoned", quiet: "abandoned", busy: "receiving"}
        assert c.get(f"/api/surveys/{sid}/live").json()["status"] == "abandoned"
        # no more chunks, nor a finish: 410 with the reason
        r = c.put(f"/api/surveys/{sid}/chunks/1", headers=h, json=C1)
        assert r.status_code == 410
        assert r.json()["detail"].startswith(f"survey {sid} was abandoned: no chunk for "
                                             "over 1 h")
        assert "kept until it is deleted" in r.json()["detail"]
        # a chunk it has, sent again (its answer lost), is still answered as the same
        assert c.put(f"/api/surveys/{sid}/chunks/0", headers=h, json=C0).json() == {
            "id": sid, "status": "abandoned", "next_seq": 1, "reads_received": 1}
        r = c.post(f"/api/surveys/{sid}/finish", headers=h,
                   json={"chunks": 1, "survey_json": SURVEY})
        assert r.status_code == 410 and "abandoned" in r.json()["detail"]
        # what it was sent is kept
        folder = tmp_path / "data" / "live" / str(sid)
        assert (folder / "reads.csv").read_text() == C0["reads"]
        assert (folder / "poses.csv").read_text() == C0["poses"]
        # until an admin deletes it
        assert c.delete(f"/api/surveys/{sid}", headers=h).status_code == 403
        assert c.delete(f"/api/surveys/{busy}", headers=admin).status_code == 409
        r = c.delete(f"/api/surveys/{sid}", headers=admin)
        assert r.status_code == 200 and r.json()["next_seq"] == 1
        assert not folder.exists()
        assert c.get(f"/api/surveys/{sid}").status_code == 404
        assert c.put(f"/api/surveys/{sid}/chunks/1", headers=h, json=C1).status_code == 404
        assert c.delete(f"/api/surveys/{sid}", headers=admin).status_code == 404
        assert c.get(f"/api/surveys/{busy}").json()["status"] == "receiving"
        assert live_mod._locks == {}


def test_the_workers_abandon_on_their_own_and_zero_means_never(tmp_path):
    clock = Clock()
    app = create_app(Settings(db_url=f"sqlite:///{tmp_path / 'db'}",
                              data_dir=tmp_path / "data", poll_s=0.05,
                              abandon_after_s=600), clock=clock)
    with TestClient(app) as c:
        h = bearer(make_token(c.app, "upload"))
        sid = _open(c, h)
        clock.at(minutes=11)
        workers = c.app.state.workers
        workers._next_sweep = 0.0  # the next sweep now, not a minute after the last
        workers.wake.set()
        for _ in range(400):
            if c.get(f"/api/surveys/{sid}").json()["status"] == "abandoned":
                break
            threading.Event().wait(0.025)
        assert c.get(f"/api/surveys/{sid}").json()["status"] == "abandoned"
    never = create_app(Settings(db_url=f"sqlite:///{tmp_path / 'db2'}",
                                data_dir=tmp_path / "data2", workers=0, abandon_after_s=0),
                       clock=clock)
    with TestClient(never) as c:
        h = bearer(make_token(c.app, "upload"))
        sid = _open(c, h)
        clock.at(days=400)
        assert c.app.state.workers.abandon_stale() == []
        assert c.put(f"/api/surveys/{sid}/chunks/0", headers=h, json=C0).status_code == 200


def test_survey_upload_sends_the_whole_bundle_when_the_live_survey_was_abandoned(
        tmp_path, shelves):
    import shutil

    from tagorder.acquire.live_upload import (
        LiveUpload,
        UploadFailed,
        resume_upload,
        send_survey,
    )

    clock = Clock()
    app = create_app(Settings(db_url=f"sqlite:///{tmp_path / 'db'}",
                              data_dir=tmp_path / "data", workers=0,
                              abandon_after_s=3600), clock=clock)
    bundle = tmp_path / "shelf"
    shutil.copytree(shelves[0], bundle)
    with TestClient(app) as c:
        tok = make_token(c.app, "upload")
        up = LiveUpload("", tok, client=c)
        up.start(bundle)
        try:
            up.add(C0["reads"], C0["poses"])
            for _ in range(400):
                if up.acked == 1:
                    break
                threading.Event().wait(0.025)
            assert up.acked == 1
        finally:
            up.close()
        # the survey went on after the link dropped: one more chunk spooled
        (bundle / ".upload" / "chunk-000001.json").write_text(json.dumps(C1))
        clock.at(hours=2)
        sid = up.survey_id
        assert c.app.state.workers.abandon_stale() == [sid]
        with pytest.raises(UploadFailed) as exc:
            resume_upload(bundle, "", tok, client=c, timeout_s=30)
        assert exc.value.gone and "410" in str(exc.value)
        ans, note = send_survey(bundle, "", tok, client=c, timeout_s=30)
        assert ans["status"] == "queued" and ans["id"] != sid
        assert note and "abandoned the live survey" in note
        assert c.get(f"/api/surveys/{sid}").json()["status"] == "abandoned"  # still kept

"""The API in process (FastAPI's TestClient), on SQLite and on PostgreSQL."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from conftest import archive, bearer, make_token, wait_status
from fastapi.testclient import TestClient
from sqlalchemy import select

from tagorder.service import Settings, create_app
from tagorder.service.models import Token


def client_for(db_url: str, tmp_path: Path, **kw) -> TestClient:
    return TestClient(create_app(Settings(db_url=db_url, data_dir=tmp_path / "data",
                                          poll_s=0.05, **kw)))


def upload(c: TestClient, data: bytes, token: str, name: str = "shelf.tar.gz"):
    return c.post("/api/surveys", files={"file": (name, data)}, headers=bearer(token))


def test_tokens_scopes_and_hashing(db_url, tmp_path, shelves):
    with client_for(db_url, tmp_path, workers=0) as c:
        up, staff, admin = (make_token(c.app, s) for s in ("upload", "staff", "admin"))
        data = archive(shelves[0])
        cat = (shelves[0] / "catalog.csv").read_bytes()
        # nothing anonymous writes
        assert c.post("/api/surveys", files={"file": ("a.tgz", data)}).status_code == 401
        assert c.post("/api/catalogs", files={"file": ("c.csv", cat)}).status_code == 401
        assert c.post("/api/alerts/1/ack").status_code == 401
        assert upload(c, data, "tgo_not-a-token").status_code == 401
        # a wrong scope is 403
        assert c.post("/api/catalogs", files={"file": ("c.csv", cat)},
                      headers=bearer(up)).status_code == 403
        assert c.post("/api/catalogs", files={"file": ("c.csv", cat)},
                      headers=bearer(staff)).status_code == 403
        assert c.post("/api/alerts/1/ack", headers=bearer(up)).status_code == 403
        r = c.post("/api/catalogs", files={"file": ("c.csv", cat)}, headers=bearer(admin))
        assert r.status_code == 201, r.text
        assert r.json()["shelves"][0]["name"] == "S0"
        assert r.json()["shelves"][0]["n_items"] == 10
        # reading needs no token
        assert c.get("/api/shelves").status_code == 200
        # stored hashed: the token itself is nowhere in the table
        with c.app.state.db.session() as s:
            rows = s.scalars(select(Token)).all()
        assert len(rows) == 3
        for tok in (up, staff, admin):
            assert all(tok not in (r.token_sha256, r.name) for r in rows)
            assert all(len(r.token_sha256) == 64 for r in rows)


def test_upload_processes_to_result_shelf_and_alerts(db_url, tmp_path, shelves):
    from tagorder.io import load_bundle

    truth = load_bundle(shelves[1], resolve=False).truth
    with client_for(db_url, tmp_path) as c:
        admin, up, staff = (make_token(c.app, s) for s in ("admin", "upload", "staff"))
        r = c.post("/api/catalogs", files={"file": ("c.csv",
                   (shelves[1] / "catalog.csv").read_bytes())}, headers=bearer(admin))
        assert r.status_code == 201
        r = upload(c, archive(shelves[1]), up)
        assert r.status_code == 202, r.text
        assert r.json()["status"] == "queued"
        j = wait_status(c.get, r.json()["id"])
        assert j["status"] == "done", j["error"]
        res = j["result"]
        assert res["format"] == "tagorder-result/1"
        assert sorted(t["rank"] for t in res["tags"]) == list(range(10))
        assert len(res["misplaced"]) >= 1
        assert any("catalog.csv of the bundle not used" in n for n in j["notes"])
        shelves_ = c.get("/api/shelves").json()
        assert [s["name"] for s in shelves_] == ["S1"]
        sh = c.get(f"/api/shelves/{shelves_[0]['id']}").json()
        assert len(sh["catalogue"]) == 10
        order = sh["measured"]["order"]
        assert [o["epc"] for o in order] == [
            t["epc"] for t in sorted(res["tags"], key=lambda t: t["rank"])]
        flagged = {o["epc"] for o in order if o["status"] == "misplaced"}
        assert flagged == set(res["misplaced"])
        assert flagged <= set(truth.misplaced)  # the demo's misplaced books are clear-cut
        assert sh["history"][0]["survey_id"] == j["id"]
        alerts = c.get("/api/alerts", params={"status": "open"}).json()
        assert {a["epc"] for a in alerts} == flagged
        a = alerts[0]
        assert a["belongs"]["position"] == [o for o in order if o["epc"] == a["epc"]][0][
            "belongs_position"]
        # acknowledge, then resolve
        r = c.post(f"/api/alerts/{a['id']}/ack", headers=bearer(staff))
        assert r.status_code == 200 and r.json()["status"] == "acked"
        assert a["id"] not in [x["id"] for x in c.get("/api/alerts?status=open").json()]
        assert [x["id"] for x in c.get("/api/alerts?status=acked").json()] == [a["id"]]
        r = c.post(f"/api/alerts/{a['id']}/resolve", headers=bearer(staff))
        assert r.json()["status"] == "resolved" and r.json()["resolved_at"]
        assert c.post(f"/api/alerts/{a['id']}/ack", headers=bearer(staff)).status_code == 409
        assert c.post("/api/alerts/99999/ack", headers=bearer(staff)).status_code == 404
        assert len(c.get("/api/alerts?status=open").json()) == len(flagged) - 1


def test_idempotent_by_content(db_url, tmp_path, shelves):
    with client_for(db_url, tmp_path, workers=0) as c:
        up = make_token(c.app, "upload")
        r1 = upload(c, archive(shelves[2]), up)
        r2 = upload(c, archive(shelves[2], "zip"), up, "shelf.zip")  # same files, other archive
        r3 = upload(c, archive(shelves[3]), up)
        assert r1.status_code == 202 and r3.status_code == 202
        assert r2.status_code == 200 and r2.json()["duplicate"] is True
        assert r2.json()["id"] == r1.json()["id"] != r3.json()["id"]
        assert len(c.get("/api/surveys").json()) == 2


def test_malformed_bundle_is_422_with_the_loaders_message(db_url, tmp_path, shelves):
    bad = tmp_path / "bad"
    shutil.copytree(shelves[0], bad)
    lines = (bad / "reads.csv").read_text().splitlines()
    cols = lines[0].split(",")
    cells = lines[3].split(",")
    cells[cols.index("phase_rad")] = "not-a-number"
    lines[3] = ",".join(cells)
    (bad / "reads.csv").write_text("\n".join(lines) + "\n")
    with client_for(db_url, tmp_path, workers=0) as c:
        up = make_token(c.app, "upload")
        r = upload(c, archive(bad), up)
        assert r.status_code == 422
        j = r.json()
        assert j["file"] == "reads.csv" and j["row"] == 4 and j["column"] == "phase_rad"
        assert j["detail"].startswith("reads.csv, row 4, column 'phase_rad'")
        assert str(tmp_path) not in j["detail"]  # no server paths
        r = upload(c, b"this is not an archive", up)
        assert r.status_code == 422 and "neither a .zip nor a .tar.gz" in r.json()["detail"]
        (bad / "survey.json").unlink()
        r = upload(c, archive(bad), up)
        assert r.status_code == 422 and "survey.json" in r.json()["detail"]
        assert c.get("/api/surveys").json() == []


def test_upload_over_the_limit_is_413(db_url, tmp_path, shelves):
    data = archive(shelves[0])
    with client_for(db_url, tmp_path, workers=0, max_upload_bytes=len(data) // 2) as c:
        up = make_token(c.app, "upload")
        r = upload(c, data, up)
        assert r.status_code == 413
        assert "limit" in r.json()["detail"]
        assert c.get("/api/surveys").json() == []


def test_processing_failure_is_recorded(db_url, tmp_path, shelves):
    with client_for(db_url, tmp_path, method="no-such-method") as c:
        up = make_token(c.app, "upload")
        sid = upload(c, archive(shelves[0]), up).json()["id"]
        j = wait_status(c.get, sid)
        assert j["status"] == "failed"
        assert "no-such-method" in j["error"]
        assert j["result"] is None


def test_path_traversal_is_refused(tmp_path):
    import io
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("../evil.txt", "x")
    with client_for(f"sqlite:///{tmp_path / 'db'}", tmp_path, workers=0) as c:
        up = make_token(c.app, "upload")
        r = upload(c, buf.getvalue(), up, "evil.zip")
        assert r.status_code == 422 and "outside the bundle" in r.json()["detail"]
    assert not (tmp_path / "data" / "evil.txt").exists()
    assert not (tmp_path / "evil.txt").exists()


def test_bad_catalogue_is_422_naming_row(tmp_path):
    with client_for(f"sqlite:///{tmp_path / 'db'}", tmp_path, workers=0) as c:
        admin = make_token(c.app, "admin")
        csv = b"epc,shelf,position,label\nE200AA,A,0,x\nE200AB,A,-1,y\n"
        r = c.post("/api/catalogs", files={"file": ("c.csv", csv)}, headers=bearer(admin))
        assert r.status_code == 422
        assert r.json()["detail"].startswith("catalog.csv, row 3, column 'position'")


def test_openapi_lists_the_paths(tmp_path):
    with client_for(f"sqlite:///{tmp_path / 'db'}", tmp_path, workers=0) as c:
        paths = set(c.get("/openapi.json").json()["paths"])
    assert {"/api/catalogs", "/api/shelves", "/api/shelves/{shelf_id}", "/api/surveys",
            "/api/surveys/{survey_id}", "/api/alerts", "/api/alerts/{alert_id}/ack",
            "/api/alerts/{alert_id}/resolve"} <= paths


def test_json_roundtrip_of_result(tmp_path, shelves):
    """The stored result is the pipeline's own tagorder-result/1 JSON."""
    from tagorder.io import load_bundle
    from tagorder.pipeline import locate_bundle

    direct = locate_bundle(load_bundle(shelves[4])).to_json()
    with client_for(f"sqlite:///{tmp_path / 'db'}", tmp_path) as c:
        up = make_token(c.app, "upload")
        j = wait_status(c.get, upload(c, archive(shelves[4]), up).json()["id"])
    assert j["result"] == json.loads(json.dumps(direct))


def test_interrupted_too_often_is_failed_not_retried(db_url, tmp_path):
    """A running survey whose worker went silent is claimed again, until max_attempts."""
    import datetime as dt

    from tagorder.service.db import Database, upgrade
    from tagorder.service.models import Survey
    from tagorder.service.worker import Workers

    db = Database(db_url)
    upgrade(db.engine)
    old = dt.datetime.now(dt.UTC) - dt.timedelta(seconds=120)
    fresh = dt.datetime.now(dt.UTC)
    try:
        with db.session() as s:
            s.add_all([
                Survey(digest="a" * 64, status="running", attempts=3, heartbeat_at=old,
                       worker="dead"),
                Survey(digest="b" * 64, status="running", attempts=1, heartbeat_at=fresh,
                       worker="alive"),
                Survey(digest="c" * 64, status="running", attempts=1, heartbeat_at=old,
                       worker="dead"),
            ])
        w = Workers(db, Settings(db_url=db_url, data_dir=tmp_path, lease_s=60,
                                 max_attempts=3))
        got = w.claim()
        with db.session() as s:
            rows = {r.digest[0]: r for r in s.query(Survey).all()}
        assert rows["a"].status == "failed" and "interrupted 3 times" in rows["a"].error
        assert rows["b"].status == "running" and rows["b"].worker == "alive"
        assert got == rows["c"].id and rows["c"].attempts == 2 and rows["c"].worker == w.name
        assert w.claim() is None  # nothing else to take
    finally:
        db.dispose()


def test_the_misplaced_rate_setting_reaches_the_catalogue_diff(tmp_path, shelves):
    """``Settings.misplaced_rate`` (``tagorder serve --misplaced-rate``) is the prior the
    workers' catalogue diff uses: the service lists what the pipeline lists at that rate,
    and on this shelf a far lower rate drops one of the three books."""
    from tagorder.io import load_bundle
    from tagorder.pipeline import locate_bundle

    bundle = load_bundle(shelves[2])
    flagged = {}
    for rate in (0.3, 1e-9):
        want = set(locate_bundle(bundle, "default", misplaced_rate=rate).misplaced)
        url = f"sqlite:///{tmp_path / f'rate{rate}.db'}"
        with client_for(url, tmp_path / f"d{rate}", misplaced_rate=rate) as c:
            up = make_token(c.app, "upload")
            r = upload(c, archive(shelves[2]), up)
            assert r.status_code == 202, r.text
            j = wait_status(c.get, r.json()["id"])
            assert j["status"] == "done", j["error"]
            flagged[rate] = set(j["result"]["misplaced"])
            assert flagged[rate] == want
            alerts = c.get("/api/alerts", params={"status": "open"}).json()
            assert {a["epc"] for a in alerts} == want
    assert flagged[1e-9] < flagged[0.3], "this shelf no longer tells the rates apart"

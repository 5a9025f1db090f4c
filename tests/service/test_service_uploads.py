"""Resumable chunked uploads; ``tagorder serve --demo``'s loader."""

from __future__ import annotations

import httpx
from conftest import archive, bearer, make_token, wait_status
from fastapi.testclient import TestClient

from tagorder.service import Settings, create_app
from tagorder.service.uploads import upload_resumable


def client_for(tmp_path, **kw) -> TestClient:
    return TestClient(create_app(Settings(db_url=f"sqlite:///{tmp_path / 'db'}",
                                          data_dir=tmp_path / "data", poll_s=0.05, **kw)))


def test_pieces_offsets_and_finish(tmp_path, shelves):
    data = archive(shelves[0])
    with client_for(tmp_path, workers=0) as c:
        up = make_token(c.app, "upload")
        assert c.post("/api/uploads").status_code == 401
        uid = c.post("/api/uploads", headers=bearer(up)).json()["id"]
        half = len(data) // 2
        r = c.put(f"/api/uploads/{uid}", params={"offset": 0}, content=data[:half],
                  headers=bearer(up))
        assert r.json()["offset"] == half
        # a piece sent again (its answer was lost) or from a wrong place: 409, nothing added
        r = c.put(f"/api/uploads/{uid}", params={"offset": 0}, content=data[:half],
                  headers=bearer(up))
        assert r.status_code == 409 and f"has {half} bytes" in r.json()["detail"]
        assert c.get(f"/api/uploads/{uid}").json()["offset"] == half
        r = c.put(f"/api/uploads/{uid}", params={"offset": half}, content=data[half:],
                  headers=bearer(up))
        assert r.json()["offset"] == len(data)
        r = c.post(f"/api/uploads/{uid}/finish", headers=bearer(up))
        assert r.status_code == 202, r.text
        sid = r.json()["id"]
        assert c.get(f"/api/uploads/{uid}").status_code == 404
        # the same survey by the one-shot path is the same survey
        r = c.post("/api/surveys", files={"file": ("s.tar.gz", data)}, headers=bearer(up))
        assert r.status_code == 200 and r.json()["id"] == sid
        assert c.get("/api/uploads/not-an-id").status_code == 404


def test_over_the_limit_and_malformed(tmp_path, shelves):
    data = archive(shelves[0])
    with client_for(tmp_path, workers=0, max_upload_bytes=len(data) - 1) as c:
        up = make_token(c.app, "upload")
        uid = c.post("/api/uploads", headers=bearer(up)).json()["id"]
        r = c.put(f"/api/uploads/{uid}", params={"offset": 0}, content=data[:100],
                  headers=bearer(up))
        assert r.status_code == 200
        r = c.put(f"/api/uploads/{uid}", params={"offset": 100}, content=data[100:],
                  headers=bearer(up))
        assert r.status_code == 413
        r = c.post(f"/api/uploads/{uid}/finish", headers=bearer(up))
        assert r.status_code == 422  # 100 bytes of a gzip stream: not a readable archive


class Dropping:
    """A client whose every second PUT loses its answer after the server took it."""

    def __init__(self, c: TestClient) -> None:
        self.c, self.n, self.dropped = c, 0, 0

    def post(self, *a, **kw):
        return self.c.post(*a, **kw)

    def get(self, *a, **kw):
        return self.c.get(*a, **kw)

    def put(self, *a, **kw):
        r = self.c.put(*a, **kw)
        self.n += 1
        if self.n % 2 == 0:
            self.dropped += 1
            raise httpx.ReadError("connection dropped")
        return r


def test_resumes_after_dropped_connections(tmp_path, shelves):
    p = tmp_path / "s.tar.gz"
    p.write_bytes(archive(shelves[1]))
    with client_for(tmp_path) as c:
        up = make_token(c.app, "upload")
        drop = Dropping(c)
        r = upload_resumable("", up, p, chunk_bytes=len(p.read_bytes()) // 5 + 1,
                             client=drop, retries=10)
        assert drop.dropped >= 2
        assert r["status"] == "queued"
        j = wait_status(c.get, r["id"])
        assert j["status"] == "done", j["error"]
        assert len(j["result"]["tags"]) == 10


def test_demo_loader(tmp_path):
    from tagorder.service.demo import load_demo

    settings = Settings(db_url=f"sqlite:///{tmp_path / 'db'}", data_dir=tmp_path / "data",
                        poll_s=0.05)
    staff = load_demo(settings)
    with TestClient(create_app(settings)) as c:
        shelves = c.get("/api/shelves").json()
        assert len(shelves) == 1 and shelves[0]["n_items"] == 20
        sh = c.get(f"/api/shelves/{shelves[0]['id']}").json()
        assert len(sh["measured"]["order"]) == 20
        alerts = c.get("/api/alerts?status=open").json()
        assert alerts
        r = c.post(f"/api/alerts/{alerts[0]['id']}/ack", headers=bearer(staff))
        assert r.status_code == 200

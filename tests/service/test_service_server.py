"""The service as a real process (``tagorder serve`` under uvicorn), on SQLite and
PostgreSQL: concurrent uploads, a kill mid-processing and a restart, the token CLI."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import httpx
from conftest import archive, bearer, make_token, wait_status

from tagorder.service.db import Database


def token_cli(db_url: str, scope: str, name: str = "cli") -> str:
    r = subprocess.run([sys.executable, "-m", "tagorder.cli", "token", "create", "--db",
                        db_url, "--scope", scope, "--name", name],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert lines[-1].startswith("tgo_") and " " not in lines[-1]
    assert lines[-1] not in "\n".join(lines[:-1])  # printed once
    return lines[-1]


def test_token_cli_rejects_a_bad_scope(tmp_path):
    from typer.testing import CliRunner

    from tagorder.cli import app

    r = CliRunner().invoke(app, ["token", "create", "--db", f"sqlite:///{tmp_path / 'db'}",
                                 "--scope", "root", "--name", "x"])
    assert r.exit_code == 2
    assert "scope must be one of upload, staff, admin" in r.output


def post(url: str, data: bytes, token: str, name: str = "s.tar.gz") -> httpx.Response:
    return httpx.post(url + "/api/surveys", files={"file": (name, data)},
                      headers=bearer(token), timeout=120)


def run_threads(fn, args_list) -> list:
    out: list = [None] * len(args_list)
    barrier = threading.Barrier(len(args_list))

    def one(i, args):
        barrier.wait()
        out[i] = fn(*args)

    ts = [threading.Thread(target=one, args=(i, a)) for i, a in enumerate(args_list)]
    for t in ts:
        t.start()
    for t in ts:
        t.join(300)
    return out


def test_concurrent_uploads(db_url, shelves, server_factory):
    """8 different surveys and 2 more copies of one of them, all at once: 8 surveys,
    none lost or duplicated; then the same survey again at once: one. (No workers: the
    test is about the upload path; processing is tested elsewhere.)"""
    token = token_cli(db_url, "upload")
    srv = server_factory(db_url, "--workers", "0")
    datas = [archive(p) for p in shelves]
    rs = run_threads(post, [(srv.url, d, token) for d in datas + [datas[0], datas[0]]])
    codes = [r.status_code for r in rs]
    assert sorted(codes) == [200] * 2 + [202] * 8, [r.text for r in rs]
    ids = [r.json()["id"] for r in rs]
    assert len(set(ids[:8])) == 8 and ids[8] == ids[9] == ids[0]
    assert sorted(codes[i] for i in (0, 8, 9)) == [200, 200, 202]
    listed = srv.get("/api/surveys").json()
    assert sorted(s["id"] for s in listed) == sorted(ids[:8])
    assert all(s["status"] == "queued" for s in listed)
    import hashlib

    stored = sorted(p.name for p in (srv.data_dir / "surveys").iterdir())
    assert len(stored) == 8 and len(set(stored)) == 8
    assert all(len(n) == len(hashlib.sha256().hexdigest()) for n in stored)
    rs = run_threads(post, [(srv.url, datas[3], token)] * 3)
    assert [r.status_code for r in rs] == [200] * 3
    assert {r.json()["id"] for r in rs} == {ids[3]}


def test_killed_mid_processing_then_restarted_completes(db_url, shelves, server_factory,
                                                       tmp_path):
    token = make_token(db_url, "upload")
    data_dir = tmp_path / "data"
    a = server_factory(db_url, "--lease-s", "2", data_dir=data_dir)
    sid = post(a.url, archive(shelves[6]), token).json()["id"]
    wait_status(a.get, sid, want=("running", "done", "failed"))
    a.kill()  # SIGKILL: no clean shutdown
    db = Database(db_url)
    try:
        from tagorder.service.models import Survey

        with db.session() as s:
            row = s.get(Survey, sid)
            assert row.status == "running" and row.attempts == 1 and row.result_json is None
    finally:
        db.dispose()
    t0 = time.monotonic()
    b = server_factory(db_url, "--lease-s", "2", data_dir=data_dir)
    j = wait_status(b.get, sid, timeout_s=300)
    assert j["status"] == "done", j["error"]
    assert j["attempts"] == 2
    assert time.monotonic() - t0 < 240
    assert j["result"]["format"] == "tagorder-result/1"
    assert len(j["result"]["tags"]) == 10

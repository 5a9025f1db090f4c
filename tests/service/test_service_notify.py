"""Alerts out: a webhook (JSON POST, retried with backoff) and e-mail (SMTP), each against
a local receiver."""

from __future__ import annotations

import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest
from conftest import archive, bearer, free_port, make_token, wait_status
from fastapi.testclient import TestClient
from sqlalchemy import select

from tagorder.service import Settings, create_app
from tagorder.service.models import Notification


class Hook:
    """An HTTP receiver that answers 500 to the first ``fail`` POSTs of each alert, then
    204."""

    def __init__(self, fail: int) -> None:
        self.fail = fail
        self.posts: list[tuple[float, int, dict]] = []
        hook = self

        class H(BaseHTTPRequestHandler):
            def do_POST(self):  # noqa: N802
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                aid = body["alert"]["id"]
                seen = sum(1 for _, _, b in hook.posts if b["alert"]["id"] == aid)
                code = 500 if seen < hook.fail else 204
                hook.posts.append((time.monotonic(), code, body))
                self.send_response(code)
                self.end_headers()

            def log_message(self, *a):
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), H)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/hook"
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def close(self) -> None:
        self.server.shutdown()


@pytest.fixture
def smtp():
    from aiosmtpd.controller import Controller

    class Sink:
        def __init__(self):
            self.messages: list = []

        async def handle_DATA(self, server, session, envelope):  # noqa: N802
            self.messages.append(envelope)
            return "250 OK"

    sink = Sink()
    port = free_port()
    ctl = Controller(sink, hostname="127.0.0.1", port=port)
    ctl.start()
    sink.port = port
    yield sink
    ctl.stop()


def wait_for(pred, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError("timed out")
        time.sleep(0.05)


def test_webhook_retried_with_backoff_and_email_sent(tmp_path, shelves, smtp):
    hook = Hook(fail=2)
    settings = Settings(db_url=f"sqlite:///{tmp_path / 'db'}", data_dir=tmp_path / "data",
                        poll_s=0.05, webhook_url=hook.url, smtp_host="127.0.0.1",
                        smtp_port=smtp.port, smtp_to=("clerk@example.org",),
                        notify_backoff_s=0.3)
    try:
        with TestClient(create_app(settings)) as c:
            up = make_token(c.app, "upload")
            r = c.post("/api/surveys", files={"file": ("s.tar.gz", archive(shelves[2]))},
                       headers=bearer(up))
            j = wait_status(c.get, r.json()["id"])
            assert j["status"] == "done"
            alerts = c.get("/api/alerts?status=open").json()
            n = len(alerts)
            assert n >= 1
            def rows():
                with c.app.state.db.session() as s:
                    return s.scalars(select(Notification)).all()

            wait_for(lambda: len(rows()) == 2 * n and all(r.status != "pending"
                                                          for r in rows()))
            rows = rows()
            assert sorted(r.channel for r in rows) == sorted(["webhook", "email"] * n)
            assert all(r.status == "sent" for r in rows)
            assert all(r.attempts == (3 if r.channel == "webhook" else 1) for r in rows)
    finally:
        hook.close()
    # the two failures were retried after the backoff (0.3 s, then 0.6 s)
    assert len(hook.posts) == 3 * n
    for a in alerts:
        mine = [t for t, _, b in hook.posts if b["alert"]["id"] == a["id"]]
        assert len(mine) == 3
        assert mine[1] - mine[0] >= 0.29 and mine[2] - mine[1] >= 0.59
    sent = {b["alert"]["epc"] for _, code, b in hook.posts if code == 204}
    assert sent == {a["epc"] for a in alerts}
    body = hook.posts[-1][2]["alert"]
    assert {"shelf", "found", "belongs", "label"} <= set(body)
    msg = smtp.messages[0]
    assert msg.rcpt_tos == ["clerk@example.org"]
    text = msg.content.decode()
    assert "misplaced" in text and "Belongs at catalogue position" in text


def test_webhook_gives_up_with_the_error(tmp_path, shelves):
    hook = Hook(fail=100)
    settings = Settings(db_url=f"sqlite:///{tmp_path / 'db'}", data_dir=tmp_path / "data",
                        poll_s=0.05, webhook_url=hook.url, notify_attempts=3,
                        notify_backoff_s=0.05)
    try:
        with TestClient(create_app(settings)) as c:
            up = make_token(c.app, "upload")
            r = c.post("/api/surveys", files={"file": ("s.tar.gz", archive(shelves[3]))},
                       headers=bearer(up))
            wait_status(c.get, r.json()["id"])
            n = len(c.get("/api/alerts?status=open").json())
            wait_for(lambda: len(hook.posts) == 3 * n)

            def all_failed():
                with c.app.state.db.session() as s:
                    rows = s.scalars(select(Notification)).all()
                return len(rows) == n and all(r.status == "failed" for r in rows)

            wait_for(all_failed)
            with c.app.state.db.session() as s:
                row = s.scalars(select(Notification)).first()
            assert row.attempts == 3 and "HTTP 500" in row.last_error
            time.sleep(0.3)
            assert len(hook.posts) == 3 * n  # not retried past the limit
    finally:
        hook.close()

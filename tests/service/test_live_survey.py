"""``tagorder survey --upload``: the survey streamed to the service while it runs, against
the real emulators; whole, once, and the same survey as its finished bundle uploaded."""

from __future__ import annotations

import contextlib
import json
import re
import socket
import subprocess
import sys
import threading
import time

import httpx
import pytest
from conftest import bearer, make_token, wait_status
from fastapi.testclient import TestClient

from tagorder.acquire.live_upload import SPOOL, LiveUpload, UploadFailed, resume_upload
from tagorder.acquire.rig import Rig, start_emulate
from tagorder.acquire.survey import SurveyPlan
from tagorder.acquire.upload import upload_bundle
from tagorder.io import load_bundle
from tagorder.service import Settings, create_app
from tagorder.service.storage import digest_of

PLAN = SurveyPlan(length_m=1.5, speed_m_s=0.1)


def _survey_live(out, up, on_update=None, scale=5.0):
    rig = Rig(scale=scale)
    try:
        st = rig.survey(out, PLAN, upload=up, on_update=on_update)
    finally:
        rig.close()
    assert st.ended == "done"
    return rig, st


def test_live_survey_arrives_whole_and_is_its_bundle(tmp_path):
    app = create_app(Settings(db_url=f"sqlite:///{tmp_path / 'db'}",
                              data_dir=tmp_path / "data", poll_s=0.05))
    with TestClient(app) as c:
        tok = make_token(c.app, "upload")
        up = LiveUpload("", tok, client=c)
        seen = []

        def watch(st):  # while the survey runs, the service shows it receiving
            if up.survey_id is not None and up.acked:
                j = c.get(f"/api/surveys/{up.survey_id}").json()
                seen.append((j["status"], j["reads_received"], st.reads))

        out = tmp_path / "b"
        try:
            _survey_live(out, up, watch)
            # survey.json rewritten after the survey, as --references does: finish sends
            # the final one
            from dataclasses import replace

            from tagorder.io._meta import survey_to_json
            from tagorder.model import SpeedCalibration

            sv = replace(load_bundle(out).survey,
                         speed_calibration=SpeedCalibration(0.1, 10.0, 1.03))
            (out / "survey.json").write_text(json.dumps(survey_to_json(sv), indent=2))
            ans = up.finish(60)
        finally:
            up.close()
        assert ans["status"] == "queued" and not ans["duplicate"]
        assert ans["digest_matches"] is True
        assert not (out / SPOOL).exists()
        assert seen and all(s == "receiving" for s, _, _ in seen)
        got = [n for _, n, _ in seen]
        # reads-so-far grows (the first chunks may hold poses only: the reads wait for
        # the reader's clock to be settled)
        assert got == sorted(got) and len({n for n in got if n > 0}) >= 2
        b = load_bundle(out)
        row = c.get(f"/api/surveys/{ans['id']}").json()
        assert row["reads_received"] == len(b.reads)
        # the same content as the client's bundle, byte for byte
        from tagorder.service.models import Survey

        with c.app.state.db.session() as s:
            assert s.get(Survey, ans["id"]).digest == digest_of(out)
        stored = tmp_path / "data" / "surveys" / digest_of(out) / "survey.json"
        assert json.loads(stored.read_text())["speed_calibration"]["duration_s"] == 10.0
        done = wait_status(c.get, ans["id"])
        assert done["status"] == "done", done
        assert len(done["result"]["tags"]) == b.reads.n_tags
        # and uploading the finished bundle is the same survey
        again = upload_bundle(out, "", tok, client=c)
        assert again["id"] == ans["id"]
        # finishing twice (an answer lost) answers the same
        r = c.post(f"/api/surveys/{ans['id']}/finish", headers=bearer(tok), json={
            "chunks": up.n_chunks, "survey_json": (out / "survey.json").read_text()})
        assert r.status_code == 200 and r.json()["id"] == ans["id"]


def test_live_chunks_are_idempotent_per_seq(tmp_path):
    app = create_app(Settings(db_url=f"sqlite:///{tmp_path / 'db'}",
                              data_dir=tmp_path / "data", workers=0))
    head_r = "time_s,epc,antenna,frequency_hz,phase_rad,rssi_dbm,channel,doppler_hz\n"
    head_p = "time_s,x_m,y_m,z_m,heading_rad\n"
    with TestClient(app) as c:
        h = bearer(make_token(c.app, "upload"))
        sid = c.post("/api/surveys/live", headers=h,
                     json={"survey_json": json.dumps({"format": "tagorder-survey/1"})}
                     ).json()["id"]
        assert c.get(f"/api/surveys/{sid}").json()["status"] == "receiving"
        c0 = {"reads": head_r + "0.5,E1,1,9.2e8,1.0,-50,1,0\n",
              "poses": head_p + "0.0,0,0,0,0\n1.0,0.1,0,0,0\n"}
        c1 = {"reads": "1.5,E1,1,9.2e8,1.1,-50,1,0\n", "poses": "2.0,0.2,0,0,0\n"}
        put = lambda seq, body: c.put(f"/api/surveys/{sid}/chunks/{seq}",  # noqa: E731
                                      headers=h, json=body)
        assert put(1, c1).status_code == 409  # ahead of the server
        assert put(1, c1).json()["next_seq"] == 0
        assert put(0, c0).json()["next_seq"] == 1
        assert put(0, c0).json()["next_seq"] == 1  # again: the same, not appended twice
        assert put(0, c1).status_code in (409, 422)  # other content under seq 0
        assert put(1, {"reads": head_r, "poses": ""}).status_code == 422  # header again
        bad = put(1, {"reads": "1.5,E1", "poses": ""})
        assert bad.status_code == 422 and bad.json()["file"] == "reads.csv"
        assert put(1, c1).json() == {"id": sid, "status": "receiving", "next_seq": 2,
                                     "reads_received": 2}
        assert c.get(f"/api/surveys/{sid}").json()["reads_received"] == 2
        r = c.post(f"/api/surveys/{sid}/finish", headers=h,
                   json={"chunks": 3, "survey_json": "{}"})
        assert r.status_code == 409 and r.json()["next_seq"] == 2
        survey = json.dumps({"format": "tagorder-survey/1", "antennas": {
            "1": {"offset_m": [0, 0, 0.3], "boresight": [0, 1, 0]}}})
        r = c.post(f"/api/surveys/{sid}/finish", headers=h,  # the loader refuses it
                   json={"chunks": 2, "survey_json": "{}"})
        assert r.status_code == 422 and r.json()["file"] == "survey.json", r.json()
        assert c.get(f"/api/surveys/{sid}/live").json()["status"] == "receiving"
        r = c.post(f"/api/surveys/{sid}/finish", headers=h,
                   json={"chunks": 2, "survey_json": survey, "digest": "0" * 64})
        assert r.status_code == 202, r.json()
        assert r.json()["digest_matches"] is False
        notes = c.get(f"/api/surveys/{sid}").json()["notes"]
        assert any("differs from the client's" in n for n in notes), notes
        assert c.put(f"/api/surveys/{sid}/chunks/2", json=c1).status_code == 401


class Link:
    """A client's network link that can go down: requests raise as a refused
    connection does."""

    def __init__(self, client) -> None:
        self.client, self.down, self.refused = client, False, 0

    def request(self, *a, **kw):
        if self.down:
            self.refused += 1
            raise httpx.ConnectError("connection refused (the link is down)")
        return self.client.request(*a, **kw)

    def close(self) -> None:
        pass


def test_network_down_to_the_end_then_survey_upload_resumes(tmp_path):
    """The link goes down mid-survey and stays down: the survey goes on and ends as
    usual, the unsent chunks wait in the bundle's spool, finish gives up with
    UploadFailed; later (tagorder survey-upload) the spool is sent from the server's
    position and the survey filed whole, the same as its bundle."""
    app = create_app(Settings(db_url=f"sqlite:///{tmp_path / 'db'}",
                              data_dir=tmp_path / "data", workers=0))
    with TestClient(app) as c:
        tok = make_token(c.app, "upload")
        link = Link(c)
        up = LiveUpload("", tok, client=link, backoff_s=(0.05, 0.2))

        def cut(st):
            if up.acked >= 3:
                link.down = True

        out = tmp_path / "b"
        try:
            _, st = _survey_live(out, up, cut, scale=2.5)  # room for the sender to lag
            acked, made = up.acked, up.n_chunks
            with pytest.raises(UploadFailed, match="did not finish"):
                up.finish(2)
        finally:
            up.close()
        assert st.ended == "done" and link.refused > 0
        assert 3 <= acked < made - 3  # most of the survey was made with the link down
        spooled = sorted((out / SPOOL).glob("chunk-*.json"))
        assert [int(p.stem[6:]) for p in spooled] == list(range(acked, made))
        sid = up.survey_id
        assert c.get(f"/api/surveys/{sid}").json()["status"] == "receiving"
        ans = resume_upload(out, "", tok, client=c, timeout_s=60)
        assert ans == {"id": sid, "status": "queued", "duplicate": False,
                       "digest_matches": True}
        assert not (out / SPOOL).exists()
        row = c.get(f"/api/surveys/{sid}").json()
        assert row["reads_received"] == len(load_bundle(out).reads)
        from tagorder.service.models import Survey

        with c.app.state.db.session() as s:
            assert s.get(Survey, sid).digest == digest_of(out)


class Proxy:
    """A TCP proxy on loopback in front of a server, that can lose answers: in that mode
    a connection whose server side answers is cut instead (the request was handled, the
    client never hears so), as a link dropping at the worst moment does."""

    def __init__(self, port: int) -> None:
        self.target = port
        self.lose = 0
        self.lost = 0
        self.lock = threading.Lock()
        self.srv = socket.create_server(("127.0.0.1", 0))
        self.port = self.srv.getsockname()[1]
        self.url = f"http://127.0.0.1:{self.port}"
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                cli, _ = self.srv.accept()
            except OSError:
                return
            try:
                up = socket.create_connection(("127.0.0.1", self.target), timeout=5)
            except OSError:
                cli.close()  # the server is down: so is the link
                continue
            for a, b, answer in ((cli, up, False), (up, cli, True)):
                threading.Thread(target=self._pipe, args=(a, b, answer, (cli, up)),
                                 daemon=True).start()

    def _pipe(self, a, b, answer, both) -> None:
        try:
            while data := a.recv(65536):
                if answer:
                    with self.lock:
                        cut = self.lose > 0
                        if cut:
                            self.lose -= 1
                            self.lost += 1
                    if cut:
                        break
                b.sendall(data)
        except OSError:
            pass
        for s in both:
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
            s.close()

    def close(self) -> None:
        self.srv.close()


def test_live_survey_survives_lost_answers_and_a_restart(tmp_path, db_url, server_factory):
    """Mid-survey the link loses answers (requests handled, answers cut), then the service
    is killed (-9) and started again: the survey is still whole, once, its bundle."""
    srv = server_factory(db_url, "--workers", "1")
    tok = make_token(db_url, "upload")
    proxy = Proxy(srv.port)
    up = LiveUpload(proxy.url, tok, backoff_s=(0.1, 1.0), request_timeout_s=5)
    events = []

    def chaos():
        proxy.lose = 3
        end = time.monotonic() + 60
        while proxy.lose and time.monotonic() < end:
            time.sleep(0.05)
        events.append(("lost", proxy.lost, up.acked))
        srv.kill()
        time.sleep(1.0)
        srv.start()
        events.append(("restarted", up.acked))

    def on_update(st):
        if len(events) == 0 and up.acked >= 2:
            events.append(("start", up.acked))
            threading.Thread(target=chaos, daemon=True).start()

    out = tmp_path / "b"
    try:
        rig = Rig(scale=2.5)
        try:
            st = rig.survey(out, PLAN, upload=up, on_update=on_update)
        finally:
            rig.close()
        assert st.ended == "done"
        for _ in range(600):  # the restart may outlast the survey: the upload catches up
            if events and events[-1][0] == "restarted":
                break
            time.sleep(0.1)
        ans = up.finish(120)
    finally:
        up.close()
        proxy.close()
    assert [e[0] for e in events] == ["start", "lost", "restarted"], events
    assert proxy.lost == 3 and up.retries >= 2
    b = load_bundle(out)
    row = srv.get(f"/api/surveys/{ans['id']}").json()
    assert row["reads_received"] == len(b.reads)  # whole, and no chunk twice
    done = wait_status(srv.get, ans["id"])
    assert done["status"] == "done", done
    # the same survey as the finished bundle: uploading it answers with this one
    again = upload_bundle(out, srv.url, tok)
    assert again["id"] == ans["id"] and again["status"] == "done"
    assert len(srv.get("/api/surveys").json()) == 1


def test_survey_upload_with_the_cli(tmp_path, server_factory):
    """tagorder emulate + tagorder survey --upload against a real server: filed once; the
    bundle sent again with tagorder survey-upload is the same survey."""
    srv = server_factory(f"sqlite:///{tmp_path / 'db'}")
    tok = make_token(f"sqlite:///{tmp_path / 'db'}", "upload")
    cli = [sys.executable, "-m", "tagorder.cli"]
    emu, lines = start_emulate(["--seed", "5", "--port", "0", "--time-scale", "5"])
    try:
        out = tmp_path / "bundle"
        done = subprocess.run(cli + [
            "survey", "--reader", lines["reader"], "--robot", lines["robot"], "--length",
            "1.5", "--out", str(out), "--time-scale", "5", "--speed", "0.1",
            "--no-locate", "--upload", srv.url, "--token", tok],
            capture_output=True, text=True, timeout=300)
    finally:
        emu.terminate()
        emu.wait(30)
    assert done.returncode == 0, done.stdout + done.stderr
    m = re.search(r"uploaded to \S+: survey (\d+) \(queued\)", done.stdout)
    assert m, done.stdout
    sid = int(m.group(1))
    assert srv.get(f"/api/surveys/{sid}").json()["reads_received"] == len(
        load_bundle(out).reads)
    again = subprocess.run(cli + ["survey-upload", str(out), "--upload", srv.url,
                                  "--token", tok], capture_output=True, text=True,
                           timeout=120)
    assert again.returncode == 0, again.stdout + again.stderr
    assert f"survey {sid} (" in again.stdout and "already there" in again.stdout

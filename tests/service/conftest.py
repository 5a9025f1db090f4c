"""Fixtures of the service tests: databases (SQLite and a throwaway PostgreSQL server),
simulated survey bundles as archives, in-process clients and real server processes."""

from __future__ import annotations

import io
import os
import shutil
import signal
import socket
import subprocess
import sys
import tarfile
import tempfile
import time
import uuid
import zipfile
from pathlib import Path

import httpx
import pytest

ROOT = Path(__file__).resolve().parents[2]
PG_SCRIPT = ROOT / "scripts" / "pg-throwaway.sh"


# ---------------------------------------------------------------- PostgreSQL
@pytest.fixture(scope="session")
def pg_server():
    """The URL of a throwaway PostgreSQL server's database (``$TAGORDER_TEST_PG_URL``
    or one started by ``scripts/pg-throwaway.sh``). Skipped, with the reason, only when
    no server can start, and never under CI (CI=true fails instead)."""
    url = os.environ.get("TAGORDER_TEST_PG_URL")
    if url:
        yield url
        return
    folder = Path(tempfile.mkdtemp(prefix="tagorder-pg-"))
    folder.chmod(0o755)
    r = subprocess.run(["bash", str(PG_SCRIPT), "start", str(folder / "pg")],
                       capture_output=True, text=True, timeout=120)
    if r.returncode != 0:
        shutil.rmtree(folder, ignore_errors=True)
        reason = f"PostgreSQL could not start: {r.stderr.strip() or r.stdout.strip()}"
        print(reason, file=sys.stderr)
        if os.environ.get("CI"):
            pytest.fail(reason)
        pytest.skip(reason)
    try:
        yield r.stdout.strip().splitlines()[-1]
    finally:
        subprocess.run(["bash", str(PG_SCRIPT), "stop", str(folder / "pg")],
                       capture_output=True, timeout=60)
        shutil.rmtree(folder, ignore_errors=True)


def fresh_pg_database(server_url: str) -> str:
    """A new empty database on the server of ``server_url``; its URL."""
    import psycopg

    name = f"t_{uuid.uuid4().hex[:12]}"
    dsn = server_url.replace("postgresql+psycopg://", "postgresql://")
    with psycopg.connect(dsn, autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    return server_url.rsplit("/", 1)[0] + "/" + name


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request, tmp_path) -> str:
    """Each test that takes this runs on both databases."""
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'service.db'}"
    return fresh_pg_database(request.getfixturevalue("pg_server"))


# ---------------------------------------------------------------- bundles
def archive(folder: Path, kind: str = "tar.gz") -> bytes:
    """``folder`` packed as one top-level folder in a .tar.gz or .zip, in memory."""
    buf = io.BytesIO()
    if kind == "zip":
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
            for p in sorted(folder.rglob("*")):
                if p.is_file():
                    z.write(p, f"{folder.name}/{p.relative_to(folder).as_posix()}")
    else:
        with tarfile.open(fileobj=buf, mode="w:gz") as t:
            t.add(folder, arcname=folder.name)
    return buf.getvalue()


@pytest.fixture(scope="session")
def shelves(tmp_path_factory) -> list[Path]:
    """Eight different simulated 10-book shelves with 3 misplaced books each (the demo
    preset, seeds 0-7, each shelf named by its seed in its catalog.csv)."""
    from tagorder import sim
    from tagorder.io import write_bundle

    out = []
    base = tmp_path_factory.mktemp("shelves")
    for seed in range(8):
        b = sim.simulate("library-demo", seed=seed, n_tags=10)
        p = write_bundle(b, base / f"shelf{seed}")
        cat = (p / "catalog.csv").read_text().splitlines()
        head, rows = cat[0], cat[1:]
        i = head.split(",").index("shelf")
        fixed = []
        for r in rows:
            cells = r.split(",")
            cells[i] = f"S{seed}"
            fixed.append(",".join(cells))
        (p / "catalog.csv").write_text("\n".join([head, *fixed]) + "\n")
        out.append(p)
    return out


# ---------------------------------------------------------------- clients
def make_token(app_or_url, scope: str, name: str = "test") -> str:
    """A token of ``scope`` in the app's database (or the database at a URL)."""
    from tagorder.service.auth import create_token
    from tagorder.service.db import Database, upgrade

    if isinstance(app_or_url, str):
        db = Database(app_or_url)
        upgrade(db.engine)
        try:
            with db.session() as s:
                return create_token(s, name=name, scope=scope)
        finally:
            db.dispose()
    with app_or_url.state.db.session() as s:
        return create_token(s, name=name, scope=scope)


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def wait_status(get, sid: int, want=("done", "failed"), timeout_s: float = 120.0) -> dict:
    """Poll ``get(path)`` (a client's get) until survey ``sid`` is in ``want``."""
    deadline = time.monotonic() + timeout_s
    while True:
        j = get(f"/api/surveys/{sid}").json()
        if j["status"] in want:
            return j
        if time.monotonic() > deadline:
            raise AssertionError(f"survey {sid} still {j['status']} after {timeout_s} s")
        time.sleep(0.1)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``tagorder serve`` in a subprocess (a real uvicorn), killed on stop."""

    def __init__(self, db_url: str, data_dir: Path, *extra: str) -> None:
        self.db_url, self.data_dir, self.extra = db_url, data_dir, extra
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc: subprocess.Popen | None = None
        self.log = data_dir / f"server-{self.port}.log"

    def start(self, timeout_s: float = 60.0) -> Server:
        self.data_dir.mkdir(parents=True, exist_ok=True)
        cmd = [sys.executable, "-m", "tagorder.cli", "serve", "--db", self.db_url,
               "--data-dir", str(self.data_dir), "--port", str(self.port), *self.extra]
        self.proc = subprocess.Popen(cmd, stdout=open(self.log, "ab"),
                                     stderr=subprocess.STDOUT, start_new_session=True)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise AssertionError(f"server exited: {self.log.read_text()[-3000:]}")
            try:
                if httpx.get(self.url + "/api/health", timeout=1).status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise AssertionError(f"server did not start: {self.log.read_text()[-3000:]}")

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(10)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.kill()

    def get(self, path: str) -> httpx.Response:
        return httpx.get(self.url + path, timeout=30)


@pytest.fixture
def server_factory(tmp_path):
    """Start real servers; every one is stopped at the end of the test."""
    started: list[Server] = []

    def start(db_url: str, *extra: str, data_dir: Path | None = None) -> Server:
        s = Server(db_url, data_dir or tmp_path / "data", *extra).start()
        started.append(s)
        return s

    yield start
    for s in started:
        s.stop()

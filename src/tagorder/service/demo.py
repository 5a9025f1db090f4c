"""``tagorder serve --demo``: the demo shelf processed into the database before serving."""

from __future__ import annotations

import dataclasses
import tarfile
import tempfile
import time
from pathlib import Path

from tagorder.service.settings import Settings


def load_demo(settings: Settings, *, seed: int = 7) -> str:
    """Simulate the ``library-demo`` shelf (as ``make demo``), upload it through the app
    and wait until it is processed. Returns a new staff token for the dashboard."""
    from fastapi.testclient import TestClient

    from tagorder import sim
    from tagorder.io import write_bundle
    from tagorder.service import create_app
    from tagorder.service.auth import create_token
    from tagorder.service.db import Database, upgrade

    Path(settings.data_dir).mkdir(parents=True, exist_ok=True)
    db = Database(settings.url())
    try:
        upgrade(db.engine)
        with db.session() as session:
            staff = create_token(session, name="demo dashboard", scope="staff")
            upload = create_token(session, name="demo upload", scope="upload")
    finally:
        db.dispose()
    with tempfile.TemporaryDirectory() as d:
        root = write_bundle(sim.simulate("library-demo", seed=seed), Path(d) / "shelf")
        archive = Path(d) / "shelf.tar.gz"
        with tarfile.open(archive, "w:gz") as t:
            t.add(root, arcname="shelf")
        loader = dataclasses.replace(settings, workers=max(1, settings.workers))
        with TestClient(create_app(loader)) as client:
            with open(archive, "rb") as f:
                r = client.post("/api/surveys", files={"file": ("shelf.tar.gz", f)},
                                headers={"Authorization": f"Bearer {upload}"})
            r.raise_for_status()
            sid = r.json()["id"]
            deadline = time.monotonic() + 300
            while time.monotonic() < deadline:
                status = client.get(f"/api/surveys/{sid}").json()["status"]
                if status in ("done", "failed"):
                    break
                time.sleep(0.2)
            if status != "done":
                raise RuntimeError(f"the demo survey did not process: {status}")
    return staff

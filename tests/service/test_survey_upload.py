"""``tagorder survey --upload``'s sender: a bundle reaches the service whole, once."""

from __future__ import annotations

import pytest
from conftest import bearer, make_token, wait_status
from fastapi.testclient import TestClient

from tagorder.acquire.upload import upload_bundle
from tagorder.service import Settings, create_app


def test_bundle_uploaded_in_pieces_is_processed_once(tmp_path, shelves):
    app = create_app(Settings(db_url=f"sqlite:///{tmp_path / 'db'}",
                              data_dir=tmp_path / "data", poll_s=0.05))
    with TestClient(app) as c:
        up = make_token(c.app, "upload")
        ans = upload_bundle(shelves[0], "", up, client=c, chunk_bytes=4096)
        assert ans["status"] == "queued"
        done = wait_status(c.get, ans["id"])
        assert done["status"] == "done", done
        again = upload_bundle(shelves[0], "", up, client=c, chunk_bytes=8192)
        assert again["id"] == ans["id"]  # idempotent by content
        assert len(c.get("/api/surveys", headers=bearer(up)).json()) >= 1
    with pytest.raises(FileNotFoundError, match="not a bundle"):
        upload_bundle(tmp_path, "", up, client=None)

"""Send a finished survey bundle to a tagorder service (``tagorder survey --upload``).

The bundle is packed as one ``.tar.gz`` and sent with the service's resumable chunked
upload (:func:`tagorder.service.uploads.upload_resumable`): a dropped connection resumes
from the server's offset, so a survey made over a flaky link still arrives whole, once
(the service is idempotent by content).
"""

from __future__ import annotations

import tarfile
import tempfile
from pathlib import Path
from typing import Any


def upload_bundle(bundle_dir: str | Path, base_url: str, token: str, *, client=None,
                  chunk_bytes: int = 1 << 20) -> dict[str, Any]:
    """Pack ``bundle_dir`` and upload it to ``base_url`` (e.g. ``http://host:8000``) with an
    ``upload``-scope ``token``; returns the service's answer ``{"id", "status"}``.

    ``client``: an ``httpx.Client`` to use (tests pass FastAPI's TestClient)."""
    from tagorder.service.uploads import upload_resumable

    bundle_dir = Path(bundle_dir)
    if not (bundle_dir / "survey.json").is_file():
        raise FileNotFoundError(f"{bundle_dir}: not a bundle (no survey.json)")
    with tempfile.TemporaryDirectory() as tmp:
        arc = Path(tmp) / f"{bundle_dir.name}.tar.gz"
        with tarfile.open(arc, "w:gz") as t:
            t.add(bundle_dir, arcname=bundle_dir.name)
        return upload_resumable(base_url.rstrip("/"), token, arc, chunk_bytes=chunk_bytes,
                                client=client)

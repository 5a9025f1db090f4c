"""Bundle I/O: read and write survey bundles and results; import other recorders' files.

- :func:`load_bundle` / :func:`write_bundle`: the ``tagorder-survey/1`` directory format.
- :func:`read_result` / :func:`write_result`: ``tagorder-result/1`` JSON.
- :func:`import_itemtest`, :func:`import_sllurp_reports`, :func:`import_sllurp_jsonl`,
  :func:`import_any`: Impinj ItemTest CSV exports and sllurp tag reports as bundles.

Every bad input raises :class:`tagorder.errors.BundleError` naming the file, row and
column; every recovery applied is listed in ``Bundle.notes``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Literal

from tagorder.errors import BundleError
from tagorder.io._meta import load_survey, load_truth
from tagorder.io.bundle import (
    TIME_TOLERANCE_S,
    load_bundle,
    load_catalog,
    load_metadata,
    load_poses,
    load_reads,
    write_bundle,
)
from tagorder.io.itemtest import import_itemtest, looks_like_itemtest
from tagorder.io.resultio import read_result, validate_result, write_result
from tagorder.io.sllurp_reports import (
    import_sllurp_jsonl,
    import_sllurp_reports,
    read_sllurp_jsonl,
)
from tagorder.model.survey import Bundle, Poses, Survey

__all__ = [
    "TIME_TOLERANCE_S",
    "import_any",
    "import_itemtest",
    "import_sllurp_jsonl",
    "import_sllurp_reports",
    "load_bundle",
    "load_catalog",
    "load_metadata",
    "load_poses",
    "load_reads",
    "load_survey",
    "load_truth",
    "read_result",
    "read_sllurp_jsonl",
    "validate_result",
    "write_bundle",
    "write_result",
]


def detect_kind(path: str | Path) -> Literal["bundle", "itemtest", "sllurp"]:
    """Tell a bundle directory, an ItemTest CSV and a sllurp JSON-lines file apart by content.

    Raises
    ------
    BundleError
        When the file is none of them.
    """
    p = Path(path)
    if p.is_dir():
        return "bundle"
    if not p.is_file():
        raise BundleError("file not found", file=str(p))
    with open(p, "rb") as f:
        head = f.read(8192).decode("utf-8-sig", errors="replace")
    start = head.lstrip()
    while start.startswith("#"):  # comment lines of a JSON-lines file
        start = start.split("\n", 1)[1].lstrip() if "\n" in start else ""
    if start.startswith(("{", "[")):
        return "sllurp"
    if looks_like_itemtest(head):
        return "itemtest"
    raise BundleError("cannot tell the format: neither an Impinj ItemTest CSV (// comments, "
                      "a header with EPC and PhaseAngle) nor sllurp JSON lines ({...} per "
                      "line); pass kind", file=str(p), row=1)


def import_any(
    path: str | Path,
    kind: Literal["auto", "itemtest", "sllurp"] = "auto",
    hop_table_hz: Sequence[float] | None = None,
    *,
    survey: Survey | None = None,
    poses: Poses | None = None,
) -> Bundle:
    """Import a recording of any supported kind.

    Parameters
    ----------
    path : str or Path
        An ItemTest CSV, a sllurp JSON-lines file, or (with ``kind="auto"``) a bundle
        directory, which is simply loaded.
    kind : {"auto", "itemtest", "sllurp"}
        ``auto`` detects by content (:func:`detect_kind`).
    hop_table_hz : sequence of float, optional
        The hop table for sllurp reports (else taken from the file's ``hop_table_hz``
        line).
    survey, poses : optional
        Geometry and odometry, as for :func:`import_itemtest`.

    Returns
    -------
    Bundle
    """
    if kind not in ("auto", "itemtest", "sllurp"):
        raise ValueError(f"kind must be 'auto', 'itemtest' or 'sllurp', got {kind!r}")
    found = detect_kind(path) if kind == "auto" else kind
    if found == "bundle":
        return load_bundle(path)
    if found == "itemtest":
        return import_itemtest(path, survey=survey, poses=poses)
    return import_sllurp_jsonl(path, hop_table_hz=hop_table_hz, survey=survey, poses=poses)

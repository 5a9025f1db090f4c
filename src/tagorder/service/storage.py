"""Uploaded survey archives: size limit, safe extraction, content digest, validation.

An upload is a ``.zip`` or ``.tar.gz`` of one bundle directory (its files at the top, or in
one folder). It is extracted into a private folder, checked entry by entry (no absolute
paths, no ``..``, no links or devices, at most ``max_extracted_bytes`` in all), located,
digested and moved to ``data_dir/surveys/<digest>/``.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tarfile
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import BinaryIO

from tagorder.errors import BundleError, TagorderError

CHUNK = 1 << 20


class UploadTooLarge(TagorderError):
    """The upload is over the configured limit (HTTP 413)."""


class BadUpload(TagorderError):
    """The upload is not a readable bundle archive (HTTP 422)."""


@dataclass
class Stored:
    digest: str
    path: Path
    size_bytes: int


def copy_limited(src: BinaryIO, dst: BinaryIO, limit_bytes: int) -> int:
    """Copy ``src`` to ``dst``; raise :class:`UploadTooLarge` past ``limit_bytes``."""
    n = 0
    while chunk := src.read(CHUNK):
        n += len(chunk)
        if n > limit_bytes:
            raise UploadTooLarge(f"upload is over the limit of {limit_bytes} bytes")
        dst.write(chunk)
    return n


def _check_name(name: str) -> PurePosixPath:
    p = PurePosixPath(name.replace("\\", "/"))
    if p.is_absolute() or ".." in p.parts or (p.parts and ":" in p.parts[0]):
        raise BadUpload(f"archive entry {name!r} points outside the bundle")
    return p


def extract(archive: Path, dest: Path, *, max_extracted_bytes: int) -> None:
    """Extract a zip or tar.gz ``archive`` into ``dest`` safely (see the module docstring).

    Raises
    ------
    BadUpload
        Not a zip or gzip'd tar, a corrupt archive, or an unsafe entry.
    """
    with open(archive, "rb") as f:
        magic = f.read(4)
    total = 0
    try:
        if magic.startswith(b"PK"):
            with zipfile.ZipFile(archive) as z:
                for info in z.infolist():
                    rel = _check_name(info.filename)
                    if info.is_dir():
                        continue
                    mode = (info.external_attr >> 16) & 0o170000
                    if mode and mode != 0o100000:
                        raise BadUpload(f"archive entry {info.filename!r} is not a plain file")
                    total += info.file_size
                    if total > max_extracted_bytes:
                        raise BadUpload(f"archive unpacks to over {max_extracted_bytes} bytes")
                    out = dest / rel
                    out.parent.mkdir(parents=True, exist_ok=True)
                    with z.open(info) as src, open(out, "wb") as dst:
                        copy_limited(src, dst, max_extracted_bytes - total + info.file_size)
        elif magic.startswith(b"\x1f\x8b"):
            with tarfile.open(archive, "r:gz") as t:
                for m in t:
                    rel = _check_name(m.name)
                    if m.isdir():
                        continue
                    if not m.isfile():
                        raise BadUpload(f"archive entry {m.name!r} is not a plain file")
                    total += m.size
                    if total > max_extracted_bytes:
                        raise BadUpload(f"archive unpacks to over {max_extracted_bytes} bytes")
                    out = dest / rel
                    out.parent.mkdir(parents=True, exist_ok=True)
                    src = t.extractfile(m)
                    assert src is not None
                    with src, open(out, "wb") as dst:
                        shutil.copyfileobj(src, dst, CHUNK)
        else:
            raise BadUpload("the upload is neither a .zip nor a .tar.gz archive")
    except UploadTooLarge as exc:
        raise BadUpload(f"archive unpacks to over {max_extracted_bytes} bytes") from exc
    except (zipfile.BadZipFile, tarfile.TarError, EOFError, OSError) as exc:
        raise BadUpload(f"the archive cannot be read: {exc}") from exc


def bundle_root(folder: Path) -> Path:
    """The folder of ``survey.json``: ``folder`` itself or its one subfolder."""
    if (folder / "survey.json").is_file():
        return folder
    subs = [p for p in folder.iterdir() if p.is_dir() and p.name != "__MACOSX"]
    if len(subs) == 1 and (subs[0] / "survey.json").is_file():
        return subs[0]
    raise BadUpload("survey.json: missing required file (the archive holds no bundle: "
                    "survey.json at its top or in its one folder)")


def digest_of(root: Path) -> str:
    """SHA-256 over the bundle's relative file names and contents (hidden files skipped)."""
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root).as_posix()
        if not p.is_file() or any(part.startswith(".") for part in rel.split("/")):
            continue
        fh = hashlib.sha256()
        with open(p, "rb") as f:
            while chunk := f.read(CHUNK):
                fh.update(chunk)
        h.update(f"{rel}\0{fh.hexdigest()}\n".encode())
    return h.hexdigest()


def relative_error(exc: BundleError, root: Path) -> BundleError:
    """The loader's error with the file named relative to the bundle (``reads.csv``), not
    by the server's path."""
    file = exc.file
    if file is not None:
        try:
            file = Path(file).resolve().relative_to(root.resolve()).as_posix()
        except ValueError:
            file = Path(file).name
    return BundleError(exc.message, file=file, row=exc.row, column=exc.column)


def validate(root: Path) -> list[str]:
    """Load the bundle as ``tagorder locate`` would; returns the loader's notes.

    Raises
    ------
    BundleError
        The loader's error, naming the file (relative to the bundle), row and column.
    """
    from tagorder.io import load_bundle

    try:
        return load_bundle(root, resolve=False).notes
    except BundleError as exc:
        raise relative_error(exc, root) from exc


def store(upload: BinaryIO, data_dir: Path, *, max_upload_bytes: int) -> tuple[Stored, list[str]]:
    """Save, extract, check and file one upload. Returns where it is and the loader's notes.

    Raises
    ------
    UploadTooLarge, BadUpload, BundleError
    """
    incoming = data_dir / "incoming"
    incoming.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(dir=incoming))
    try:
        archive = work / "upload"
        with open(archive, "wb") as f:
            size = copy_limited(upload, f, max_upload_bytes)
        tree = work / "tree"
        tree.mkdir()
        extract(archive, tree, max_extracted_bytes=max(20 * max_upload_bytes, 1 << 26))
        stored, notes = place(bundle_root(tree), data_dir)
        stored.size_bytes = size
        return stored, notes
    finally:
        shutil.rmtree(work, ignore_errors=True)


def place(root: Path, data_dir: Path) -> tuple[Stored, list[str]]:
    """Check the bundle folder ``root`` (on the same file system as ``data_dir``), digest
    it and move it to ``data_dir/surveys/<digest>/`` (kept as it is when that survey is
    there already). Returns where it is and the loader's notes.

    Raises
    ------
    BundleError
    """
    notes = validate(root)
    digest = digest_of(root)
    final = data_dir / "surveys" / digest
    final.parent.mkdir(parents=True, exist_ok=True)
    if not final.exists():
        try:
            os.replace(root, final)
        except OSError:
            if not final.exists():
                raise
    size = sum(p.stat().st_size for p in final.rglob("*") if p.is_file())
    return Stored(digest=digest, path=final, size_bytes=size), notes

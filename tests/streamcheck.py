"""A survey located streamed (two workers, small batches) and in memory must agree."""

from __future__ import annotations

from pathlib import Path

from tagorder.io import load_bundle, write_bundle
from tagorder.model import Bundle
from tagorder.pipeline import locate_bundle
from tagorder.stream import locate_stream


def streamed_and_in_memory(bundle: Bundle, tmp_path: Path, *, batch_tags: int,
                           method: str = "default"):
    """``bundle`` written as Parquet, then located by two stream workers in batches of
    ``batch_tags`` tags and in memory; asserts the two result JSONs are equal and
    returns (streamed, in-memory) results."""
    root = write_bundle(bundle, tmp_path / "b", reads_format="parquet")
    ref = locate_bundle(load_bundle(root), method)
    got = locate_stream(root, method, workers=2, batch_tags=batch_tags)
    assert got.to_json() == ref.to_json()
    return got, ref

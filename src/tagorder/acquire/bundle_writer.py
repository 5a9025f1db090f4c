"""A survey bundle written as the survey goes, so that a crash loses at most a second.

While the survey runs, ``reads.csv`` and ``poses.csv`` are append-only journals: every
:meth:`LiveBundleWriter.flush` (once a second) appends whole rows in one ``write`` and
``fsync``s both files, so after a crash, a ``kill -9`` or a power loss the directory is a
valid ``tagorder-survey/1`` bundle holding everything up to the last flush (reads are
only written once a pose at or after their time is, so none lies beyond the poses' span).
``survey.json`` and ``catalog.csv`` are written (atomically) at the start.

:meth:`LiveBundleWriter.finish` converts the reads journal into ``reads.parquet``, one row
group per flush (the incremental structure kept), then removes ``reads.csv``.

Why not Parquet from the start: a Parquet file is readable only once its footer is
written, at close; a survey killed mid-way would leave an unreadable ``reads.parquet``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from tagorder.io._meta import survey_to_json
from tagorder.io.bundle import CATALOG_FILE, POSES_FILE, READS_CSV, READS_PARQUET, SURVEY_FILE
from tagorder.model import Catalog, Survey

READ_COLUMNS = ("time_s", "epc", "antenna", "frequency_hz", "phase_rad", "rssi_dbm",
                "channel", "doppler_hz")
POSE_COLUMNS = ("time_s", "x_m", "y_m", "z_m", "heading_rad")


def _f(v: float) -> str:
    return "" if v != v else repr(float(v))  # NaN -> empty cell


class LiveBundleWriter:
    """Append-only bundle writer (module docstring).

    Parameters
    ----------
    path : Path
        The bundle directory (created; an existing bundle there is refused).
    survey : Survey
    catalog : Catalog, optional
    on_chunk : callable, optional
        Called after each flush that wrote anything, once it is on disk, with the text
        just appended to ``reads.csv`` and to ``poses.csv`` (the first call includes their
        header lines): what a live upload streams (:mod:`tagorder.acquire.live_upload`).
        It must not block (it runs under the survey's loop).
    """

    def __init__(self, path: str | Path, survey: Survey, catalog: Catalog | None = None,
                 *, on_chunk: Callable[[str, str], None] | None = None) -> None:
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)
        for name in (READS_CSV, READS_PARQUET, POSES_FILE):
            if (self.path / name).exists():
                raise FileExistsError(f"{self.path / name} exists: choose a new --out folder")
        tmp = self.path / f".{SURVEY_FILE}.tmp"
        tmp.write_text(json.dumps(survey_to_json(survey), indent=2) + "\n", encoding="utf-8")
        os.replace(tmp, self.path / SURVEY_FILE)
        if catalog is not None:
            rows = ["epc,shelf,position,label"] + [
                f"{e},{_csv_text(s)},{int(p)},{_csv_text(lab)}"
                for e, s, p, lab in zip(catalog.epc, catalog.shelf, catalog.position,
                                        catalog.label, strict=True)]
            (self.path / CATALOG_FILE).write_text("\n".join(rows) + "\n", encoding="utf-8")
        self._reads = open(self.path / READS_CSV, "a", encoding="utf-8")  # noqa: SIM115
        self._poses = open(self.path / POSES_FILE, "a", encoding="utf-8")  # noqa: SIM115
        self.on_chunk = on_chunk
        self._chunk = [",".join(READ_COLUMNS) + "\n", ",".join(POSE_COLUMNS) + "\n"]
        self._reads.write(self._chunk[0])
        self._poses.write(self._chunk[1])
        self._sync()
        self._pending_reads: list[str] = []
        self._pending_t: list[float] = []
        self._pending_poses: list[str] = []
        self._last_pose_t = -np.inf
        self.blocks: list[int] = []
        """Reads written per flush (the row groups of the final reads.parquet)."""
        self.n_reads = 0
        self.n_poses = 0
        self.closed = False

    def _sync(self) -> None:
        # poses first: a kill between the two leaves poses ahead of the reads, never reads
        # beyond the last pose (which the loader rightly refuses)
        for f in (self._poses, self._reads):
            f.flush()
            os.fsync(f.fileno())

    def add_reads(self, time_s: np.ndarray, epc: np.ndarray, antenna: np.ndarray,
                  frequency_hz: np.ndarray, phase_rad: np.ndarray, rssi_dbm: np.ndarray,
                  channel: np.ndarray, doppler_hz: np.ndarray) -> None:
        """Queue reads (shape (n,) each) for the next flush."""
        for row in zip(time_s, epc, antenna, frequency_hz, phase_rad, rssi_dbm, channel,
                       doppler_hz, strict=True):
            t, e, a, f, ph, r, c, d = row
            self._pending_t.append(float(t))
            self._pending_reads.append(f"{_f(t)},{e},{int(a)},{_f(f)},{_f(ph)},{_f(r)},"
                                       f"{int(c)},{_f(d)}")

    def add_pose(self, time_s: float, x_m: float, y_m: float, z_m: float,
                 heading_rad: float) -> None:
        """Queue a pose; times must increase strictly (equal or earlier ones are dropped)."""
        if time_s <= self._last_pose_t:
            return
        self._last_pose_t = time_s
        self._pending_poses.append(",".join(_f(v) for v in (time_s, x_m, y_m, z_m,
                                                            heading_rad)))

    def flush(self, *, final: bool = False) -> int:
        """Append the queued poses and the queued reads no later than the last pose
        (all of them when ``final``), in one write each, and fsync. Returns reads written."""
        if self.closed:
            return 0
        if self._pending_poses:
            text = "\n".join(self._pending_poses) + "\n"
            self._poses.write(text)
            self._chunk[1] += text
            self.n_poses += len(self._pending_poses)
            self._pending_poses = []
            # on disk before any read they cover (a large reads write bypasses the buffer)
            self._poses.flush()
            os.fsync(self._poses.fileno())
        t = np.asarray(self._pending_t)
        ok = np.ones(len(t), bool) if final else t <= self._last_pose_t
        rows = [r for r, k in zip(self._pending_reads, ok, strict=True) if k]
        self._pending_reads = [r for r, k in zip(self._pending_reads, ok, strict=True)
                               if not k]
        self._pending_t = [float(v) for v in t[~ok]]
        if rows:
            text = "\n".join(rows) + "\n"
            self._reads.write(text)
            self._chunk[0] += text
            self.blocks.append(len(rows))
            self.n_reads += len(rows)
        self._sync()
        if self._chunk != ["", ""]:
            reads_text, poses_text = self._chunk
            self._chunk = ["", ""]
            if self.on_chunk is not None:
                self.on_chunk(reads_text, poses_text)
        return len(rows)

    def finish(self, *, parquet: bool = True) -> Path:
        """Flush everything, close the journals and (``parquet``) turn ``reads.csv`` into
        ``reads.parquet`` with one row group per flush. Returns the bundle path."""
        if self.closed:
            return self.path
        self.flush(final=True)
        self._reads.close()
        self._poses.close()
        self.closed = True
        if parquet and self.n_reads:
            journal_to_parquet(self.path, self.blocks)
        return self.path


def journal_to_parquet(path: Path, blocks: list[int]) -> None:
    """Turn the bundle's ``reads.csv`` journal into ``reads.parquet``, one row group per
    entry of ``blocks`` (rows per flush), and remove the journal.

    The same bytes come out for the same journal and blocks (the service rebuilds a live
    upload's bundle with this, so that it digests as the client's own bundle does).
    """
    src = path / READS_CSV
    table = pacsv.read_csv(src, convert_options=pacsv.ConvertOptions(column_types={
        "epc": pa.string(), "antenna": pa.int32(), "channel": pa.int32()}))
    if sum(blocks) != table.num_rows:
        raise ValueError(f"{src}: {table.num_rows} rows, but the flushes wrote "
                         f"{sum(blocks)}")
    tmp = path / f".{READS_PARQUET}.tmp"
    with pq.ParquetWriter(tmp, table.schema) as w:
        start = 0
        for n in blocks:
            w.write_table(table.slice(start, n), row_group_size=max(n, 1))
            start += n
    with open(tmp, "rb") as f:
        os.fsync(f.fileno())
    os.replace(tmp, path / READS_PARQUET)
    src.unlink()


def _csv_text(s) -> str:
    s = str(s)
    if any(c in s for c in ',"\n'):
        return '"' + s.replace('"', '""') + '"'
    return s

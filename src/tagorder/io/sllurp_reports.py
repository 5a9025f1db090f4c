"""Import sllurp (LLRP) tag-report dicts, live or from a JSON-lines file.

One report per read, with the keys sllurp produces for an Impinj reader with
``impinj_reports`` enabled:

========================== ================================================ ==============
key                        meaning                                          becomes
========================== ================================================ ==============
``EPC`` / ``EPC-96``       the EPC: raw bytes, ASCII-hex bytes (older        ``epc``
                           sllurp's ``EPC-96``) or a hex string; also
                           ``EPCData: {"EPC": ...}``
``AntennaID``              reader antenna port                              ``antenna``
``ChannelIndex``           1-based index into the hop table                 ``frequency_hz``
``FirstSeenTimestampUTC``  microseconds (``LastSeenTimestampUTC`` if        ``time_s``
                           absent, noted)
``ImpinjRFPhaseAngle``     0..4095 for 0..2π                                ``phase_rad``
``ImpinjPeakRSSI``         dBm × 100 (else ``PeakRSSI`` in dBm)             ``rssi_dbm``
``ImpinjRFDopplerFrequency`` Hz × 16, signed (a 16-bit unsigned value is    ``doppler_hz``
                           read as two's complement)
========================== ================================================ ==============

Values may be plain or single-element tuples/lists (sllurp wraps many). Bytes that are
all ASCII hex digits are taken as hex text, other bytes as the raw EPC.

A JSON-lines file holds one report object per line (bytes as hex strings; ``#`` lines and
blank lines are skipped); a whole-file JSON list of reports is accepted too. A line that
is an object with ``hop_table_hz`` and no EPC gives the hop table, so a recording can
carry its own channel plan.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tagorder.errors import BundleError
from tagorder.io._assemble import assemble
from tagorder.model.survey import Bundle, Poses, Survey

__all__ = ["import_sllurp_jsonl", "import_sllurp_reports", "read_sllurp_jsonl"]

_HEX = re.compile(r"[0-9A-Fa-f]+")
_HEX_BYTES = re.compile(rb"[0-9A-Fa-f]+")
TWO_PI = 2.0 * math.pi


def _unwrap(v: Any) -> Any:
    """sllurp wraps many values in 1-tuples/lists: ``(1234,)`` -> ``1234``."""
    while isinstance(v, tuple | list) and len(v) == 1:
        v = v[0]
    return v


class _Report:
    def __init__(self, report: Any, row: int, label: str, file: str) -> None:
        self.r, self.row, self.label, self.file = report, row, label, file
        if not isinstance(report, dict):
            raise self.error(f"not a dict but {type(report).__name__}", None)

    def error(self, message: str, key: str | None) -> BundleError:
        return BundleError(f"{self.label}: {message}", file=self.file, row=self.row,
                           column=key)

    def number(self, key: str, *, required: bool = True, integer: bool = False) -> float:
        if key not in self.r:
            if required:
                raise self.error(f"no '{key}'", key)
            return math.nan
        v = _unwrap(self.r[key])
        if isinstance(v, str):
            try:
                v = float(v)
            except ValueError:
                raise self.error(f"'{key}' is not a number: {v!r}", key) from None
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise self.error(f"'{key}' must be a number, got {v!r}", key)
        if integer and v != int(v):
            raise self.error(f"'{key}' must be an integer, got {v!r}", key)
        return float(v)

    def epc(self) -> str:
        for key in ("EPC", "EPC-96", "EPCData", "EPCUnknown"):
            if key in self.r:
                v = _unwrap(self.r[key])
                if key == "EPCData" and isinstance(v, dict):
                    v = _unwrap(v.get("EPC"))
                break
        else:
            raise self.error("no 'EPC' (nor 'EPC-96')", "EPC")
        if isinstance(v, bytes | bytearray):
            b = bytes(v)
            s = b.decode("ascii") if _HEX_BYTES.fullmatch(b) else b.hex()
        elif isinstance(v, str):
            s = v.strip()
            if s.lower().startswith("0x"):
                s = s[2:]
        else:
            raise self.error(f"EPC must be bytes or a hex string, got {v!r}", key)
        if not _HEX.fullmatch(s):
            raise self.error(f"EPC {v!r} is not hexadecimal", key)
        return s.upper()


def _import(reports: Iterable[Any], rows: Iterable[int] | None, *, file: str,
            hop_table_hz: Sequence[float], t0_us: float | None, survey: Survey | None,
            poses: Poses | None, notes: list[str]) -> Bundle:
    hop = np.asarray(hop_table_hz, dtype=np.float64).ravel()
    if hop.size == 0 or not np.all(np.isfinite(hop) & (hop > 0)):
        raise BundleError("hop_table_hz must be a non-empty list of positive frequencies "
                          "(hertz)", file=file, column="hop_table_hz")
    if np.all(hop < 1e5):
        raise BundleError("hop_table_hz looks like MHz; give hertz", file=file,
                          column="hop_table_hz")
    epc: list[str] = []
    cols: dict[str, list[float]] = {k: [] for k in ("t", "ant", "ch", "ph", "rssi", "dop")}
    row_list: list[int] = []
    used_last_seen = 0
    row_iter = iter(rows) if rows is not None else None
    for k, raw in enumerate(reports):
        if row_iter is not None:
            row = next(row_iter)
            label = f"line {row}"
        else:
            row, label = k + 1, f"reports[{k}]"
        r = _Report(raw, row, label, file)
        epc.append(r.epc())
        if "FirstSeenTimestampUTC" in r.r:
            t = r.number("FirstSeenTimestampUTC")
        elif "LastSeenTimestampUTC" in r.r:
            t = r.number("LastSeenTimestampUTC")
            used_last_seen += 1
        else:
            raise r.error("no 'FirstSeenTimestampUTC'", "FirstSeenTimestampUTC")
        ant = r.number("AntennaID", integer=True)
        ch = r.number("ChannelIndex", integer=True)
        if not 1 <= ch <= len(hop):
            raise r.error(f"ChannelIndex {int(ch)} is outside the hop table (1..{len(hop)})",
                          "ChannelIndex")
        ph = r.number("ImpinjRFPhaseAngle")
        if not 0 <= ph <= 4095:
            raise r.error(f"ImpinjRFPhaseAngle {ph:g} is outside 0..4095",
                          "ImpinjRFPhaseAngle")
        if "ImpinjPeakRSSI" in r.r:
            rssi = r.number("ImpinjPeakRSSI") / 100.0
        else:
            rssi = r.number("PeakRSSI", required=False)
        dop = r.number("ImpinjRFDopplerFrequency", required=False)
        if dop >= 32768:
            dop -= 65536
        cols["t"].append(t)
        cols["ant"].append(ant)
        cols["ch"].append(ch)
        cols["ph"].append(ph)
        cols["rssi"].append(rssi)
        cols["dop"].append(dop / 16.0)
        row_list.append(row)
    if not epc:
        raise BundleError("no tag reports", file=file, row=1)
    if used_last_seen:
        notes.append(f"{used_last_seen} report(s) without FirstSeenTimestampUTC: "
                     "LastSeenTimestampUTC used")
    t_us = np.array(cols["t"], dtype=np.float64)
    t0 = float(t_us.min()) if t0_us is None else float(t0_us)
    ch = np.array(cols["ch"], dtype=np.int64)
    rssi_a = np.array(cols["rssi"])
    dop_a = np.array(cols["dop"])
    notes.insert(0, f"imported {len(epc)} sllurp tag report(s)")
    return assemble(
        file=file, source="sllurp", rows=np.array(row_list), antenna_column="AntennaID",
        time_column="FirstSeenTimestampUTC", time_s=(t_us - t0) / 1e6, epc=epc,
        antenna=np.array(cols["ant"], dtype=np.int64), frequency_hz=hop[ch - 1],
        phase_rad=np.array(cols["ph"]) * (TWO_PI / 4096.0),
        rssi_dbm=None if np.isnan(rssi_a).all() else rssi_a, channel=ch,
        doppler_hz=None if np.isnan(dop_a).all() else dop_a,
        survey=survey, poses=poses, notes=notes)


def import_sllurp_reports(
    reports: Iterable[dict],
    *,
    hop_table_hz: Sequence[float],
    t0_us: float | None = None,
    survey: Survey | None = None,
    poses: Poses | None = None,
) -> Bundle:
    """Build a bundle from sllurp tag-report dicts.

    Parameters
    ----------
    reports : iterable of dict
        One per read (see the module docstring for the keys).
    hop_table_hz : sequence of float, shape (n_channels,)
        The reader's hop table in hertz; ``ChannelIndex`` k means ``hop_table_hz[k - 1]``.
    t0_us : float, optional
        The survey's start (µs, the reader's clock); default the earliest report.
    survey : Survey, optional
        Antenna geometry; default every port at the origin, boresight +y.
    poses : Poses, optional
        Odometry in seconds since ``t0_us``; default a single still pose.

    Returns
    -------
    Bundle

    Raises
    ------
    BundleError
        ``row`` is the 1-based report number (``report 3`` is ``reports[2]``), ``column``
        the key at fault.
    """
    return _import(reports, None, file="<sllurp reports>", hop_table_hz=hop_table_hz,
                   t0_us=t0_us, survey=survey, poses=poses, notes=[])


def read_sllurp_jsonl(path: str | Path) -> list[dict]:
    """Read a JSON-lines file of sllurp reports (bytes as hex strings).

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    list of dict
        The reports, in file order (a ``hop_table_hz`` line is not among them).

    Raises
    ------
    BundleError
        A line that is not JSON (naming the line and character) or not an object.
    """
    return _read_jsonl(path)[0]


def _read_jsonl(path: str | Path) -> tuple[list[dict], list[int], list[float] | None]:
    """(reports, the 1-based line of each, the hop table from the file or None)."""
    p = Path(path)
    file = str(p)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise BundleError("file not found", file=file) from None
    reports: list[dict] = []
    lines: list[int] = []
    hop: list[float] | None = None
    stripped = text.lstrip()
    if stripped.startswith("["):
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as e:
            raise BundleError(f"malformed JSON: {e.msg}", file=file, row=e.lineno,
                              column=f"char {e.colno}") from None
        items = [(k + 1, d) for k, d in enumerate(doc)]
    else:
        items = []
        for n, line in enumerate(text.splitlines(), start=1):
            s = line.strip()
            if not s or s.startswith("#"):
                continue
            try:
                items.append((n, json.loads(s)))
            except json.JSONDecodeError as e:
                raise BundleError(f"malformed JSON: {e.msg}", file=file, row=n,
                                  column=f"char {e.colno}") from None
    for n, d in items:
        if not isinstance(d, dict):
            raise BundleError(f"expected a JSON object per line, got {type(d).__name__}",
                              file=file, row=n)
        if "hop_table_hz" in d and not any(k in d for k in ("EPC", "EPC-96", "EPCData")):
            hop = d["hop_table_hz"]
            if not isinstance(hop, list):
                raise BundleError("hop_table_hz must be a list of hertz", file=file, row=n,
                                  column="hop_table_hz")
            continue
        reports.append(d)
        lines.append(n)
    return reports, lines, hop


def import_sllurp_jsonl(path: str | Path, *, hop_table_hz: Sequence[float] | None = None,
                        t0_us: float | None = None, survey: Survey | None = None,
                        poses: Poses | None = None) -> Bundle:
    """:func:`import_sllurp_reports` on a JSON-lines file; errors name the file's line.

    ``hop_table_hz`` overrides a hop table found in the file; one of the two is needed.
    """
    reports, lines, hop_in_file = _read_jsonl(path)
    hop = hop_table_hz if hop_table_hz is not None else hop_in_file
    if hop is None:
        raise BundleError("sllurp reports need the reader's hop table (hop_table_hz) to turn "
                          "ChannelIndex into a frequency", file=str(path),
                          column="hop_table_hz")
    notes = [f"{Path(path).name}: read {len(reports)} report line(s)"]
    return _import(reports, lines, file=str(path), hop_table_hz=hop, t0_us=t0_us,
                   survey=survey, poses=poses, notes=notes)

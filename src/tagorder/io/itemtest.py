"""Import Impinj ItemTest CSV exports as a survey bundle.

An ItemTest export starts with comment lines beginning with ``//`` (reader settings),
then a header ``Timestamp, EPC, TID, Antenna, RSSI, Frequency, Hostname, PhaseAngle,
DopplerFrequency`` (some versions put the header itself in the last ``//`` line; both are
read), then one row per read.

Conversions
-----------
- ``Timestamp``: an ISO-like date-time (``2016-03-14T10:22:33.123456-05:00``, any number
  of fractional digits, ``Z`` or an offset, or none) or a number of microseconds; becomes
  seconds since the earliest read.
- ``Frequency``: MHz -> Hz (a column already in hertz, median above 1e8, is kept, noted).
- ``PhaseAngle``: radians in [0, 2π]; 2π itself becomes 0 and values in [-2π, 0) are
  wrapped into [0, 2π) (both noted); anything else is an error (degrees?).
- Decimals may be quoted and use a comma as decimal separator (``"922,375"``); a
  semicolon- or tab-delimited file is detected from the header.
- ``EPC``: spaces and dashes removed, upper-cased, must be hexadecimal.

Motion is unknown: the bundle gets a single still pose unless ``poses`` is given, and,
unless ``survey`` is given, every antenna port found at offset [0, 0, 0] with boresight
[0, 1, 0]. Both defaults are recorded in ``Bundle.notes``.
"""

from __future__ import annotations

import csv
import math
import re
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np

from tagorder.errors import BundleError
from tagorder.io._assemble import assemble
from tagorder.model.survey import Bundle, Poses, Survey

__all__ = ["import_itemtest", "looks_like_itemtest"]

_ALIASES = {
    "timestamp": "Timestamp", "time": "Timestamp",
    "epc": "EPC",
    "tid": "TID",
    "antenna": "Antenna", "antennaport": "Antenna", "antennaid": "Antenna",
    "rssi": "RSSI", "peakrssi": "RSSI", "peakrssiindbm": "RSSI",
    "frequency": "Frequency", "channelinmhz": "Frequency", "frequencymhz": "Frequency",
    "hostname": "Hostname",
    "phaseangle": "PhaseAngle", "phaseangleinradians": "PhaseAngle", "phase": "PhaseAngle",
    "dopplerfrequency": "DopplerFrequency", "rfdopplerfrequency": "DopplerFrequency",
    "doppler": "DopplerFrequency",
}
_REQUIRED = ("Timestamp", "EPC", "Antenna", "Frequency", "PhaseAngle")
_INT = re.compile(r"[+-]?\d+")
_HEX = re.compile(r"[0-9A-F]+")
_TZ_SPACE = re.compile(r"\s+(Z|[+-]\d{2}:?\d{2})$")
_EPOCH_UTC = datetime(1970, 1, 1, tzinfo=UTC)
_EPOCH = datetime(1970, 1, 1)
_US = timedelta(microseconds=1)
TWO_PI = 2.0 * math.pi


def _norm(name: str) -> str:
    return re.sub(r"[^a-z0-9]", "", name.lower())


def _delimiter(line: str) -> str:
    counts = {d: line.count(d) for d in (",", ";", "\t")}
    return max(counts, key=lambda d: counts[d])


def _fields(line: str, delim: str) -> list[str]:
    return [f.strip() for f in next(csv.reader([line], delimiter=delim, skipinitialspace=True))]


def _read_text(path: Path, notes: list[str]) -> str:
    try:
        return path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise BundleError("file not found", file=str(path)) from None
    except UnicodeDecodeError:
        notes.append(f"{path.name}: not UTF-8; read as Windows-1252")
        return path.read_text(encoding="cp1252", errors="replace")


def looks_like_itemtest(head: str) -> bool:
    """Whether the start of a text file looks like an ItemTest export."""
    for line in head.splitlines():
        s = line.strip()
        if not s:
            continue
        if s.startswith("//"):
            return True
        names = {_norm(f) for f in re.split(r"[,;\t]", s)}
        return "epc" in names and ("phaseangle" in names or "timestamp" in names)
    return False


def _find_header(lines: list[str], file: str) -> tuple[list[str], int, str, int]:
    """(canonical names, header line number, delimiter, index of the first data line)."""
    last_comment: tuple[int, str] | None = None
    i = 0
    while i < len(lines):
        s = lines[i].strip()
        if not s:
            i += 1
        elif s.startswith("//"):
            last_comment = (i, s[2:])
            i += 1
        else:
            break
    candidates = []
    if i < len(lines):
        candidates.append((i, lines[i], i + 1))
    if last_comment is not None:
        candidates.append((last_comment[0], last_comment[1], i))
    for idx, text, data_start in candidates:
        delim = _delimiter(text)
        names = _fields(text, delim)
        if "epc" in {_norm(n) for n in names}:
            return [_ALIASES.get(_norm(n), n) for n in names], idx + 1, delim, data_start
    if i >= len(lines):
        raise BundleError("no header row and no reads", file=file, row=max(1, i))
    raise BundleError("no header row found (expected Timestamp, EPC, TID, Antenna, RSSI, "
                      "Frequency, Hostname, PhaseAngle, DopplerFrequency)",
                      file=file, row=i + 1, column=None)


def _numbers(values: list[str], rows: list[int], column: str, file: str, *,
             optional: bool) -> np.ndarray:
    """Floats from text, accepting a comma as decimal separator; '' is NaN if optional."""
    out = np.empty(len(values))
    for k, s in enumerate(values):
        if not s:
            if optional:
                out[k] = np.nan
                continue
            raise BundleError("missing value", file=file, row=rows[k], column=column)
        t = s.replace(",", ".") if ("," in s and "." not in s) else s
        try:
            out[k] = float(t)
        except ValueError:
            raise BundleError(f"not a number: {s!r}", file=file, row=rows[k],
                              column=column) from None
    return out


def _timestamps_us(values: list[str], rows: list[int], file: str) -> np.ndarray:
    """Microseconds (int64) from ISO date-times or numbers of microseconds."""
    if all(_INT.fullmatch(v) for v in values):
        return np.array([int(v) for v in values], dtype=np.int64)
    out = np.empty(len(values), dtype=np.int64)
    aware: bool | None = None
    for k, v in enumerate(values):
        try:
            num = float(v.replace(",", ".")) if v[:1].isdigit() and "-" not in v[1:] else None
        except ValueError:
            num = None
        if num is not None and math.isfinite(num):
            if aware:
                raise BundleError("mixes numbers and date-times", file=file, row=rows[k],
                                  column="Timestamp")
            out[k] = round(num)
            continue
        s = _TZ_SPACE.sub(r"\1", v.strip())
        try:
            dt = datetime.fromisoformat(s)
        except ValueError:
            raise BundleError(f"not a date-time or a number of microseconds: {v!r}",
                              file=file, row=rows[k], column="Timestamp") from None
        is_aware = dt.tzinfo is not None
        if aware is None:
            aware = is_aware
        elif aware != is_aware:
            raise BundleError("mixes date-times with and without a time zone", file=file,
                              row=rows[k], column="Timestamp")
        out[k] = (dt - (_EPOCH_UTC if is_aware else _EPOCH)) // _US
    return out


def import_itemtest(csv_path: str | Path, *, survey: Survey | None = None,
                    poses: Poses | None = None) -> Bundle:
    """Read an Impinj ItemTest CSV export.

    Parameters
    ----------
    csv_path : str or Path
    survey : Survey, optional
        The antenna geometry; default: every port found at the origin, boresight +y.
        When given, every read's port must be one of its antennas.
    poses : Poses, optional
        Odometry on the reads' clock (seconds since the earliest read); default a single
        still pose (motion unknown).

    Returns
    -------
    Bundle
        Reads sorted by time; ``notes`` says what was assumed or repaired.

    Raises
    ------
    BundleError
        Naming the file, the line and the ItemTest column at fault.
    """
    path = Path(csv_path)
    file = str(path)
    notes: list[str] = []
    lines = _read_text(path, notes).splitlines()
    header, header_line, delim, data_start = _find_header(lines, file)
    for name in _REQUIRED:
        if name not in header:
            raise BundleError(f"missing required column '{name}' (header: {', '.join(header)})",
                              file=file, row=header_line, column=name)
    wanted = [n for n in ("Timestamp", "EPC", "Antenna", "RSSI", "Frequency", "Hostname",
                          "PhaseAngle", "DopplerFrequency") if n in header]
    pos = {n: header.index(n) for n in wanted}
    cols: dict[str, list[str]] = {n: [] for n in wanted}
    rows: list[int] = []
    reader = csv.reader(lines[data_start:], delimiter=delim, skipinitialspace=True)
    n_fields = len(header)
    for row in reader:
        line = data_start + reader.line_num
        if not row or (len(row) == 1 and not row[0].strip()) or row[0].lstrip().startswith("//"):
            continue
        if len(row) < n_fields or any(f.strip() for f in row[n_fields:]):
            missing = header[len(row)] if len(row) < n_fields else None
            raise BundleError(
                f"row has {len(row)} fields, the header has {n_fields}"
                + (" (a decimal comma outside quotes?)" if len(row) > n_fields else ""),
                file=file, row=line, column=missing)
        rows.append(line)
        for n in wanted:
            cols[n].append(row[pos[n]].strip())
    if not rows:
        raise BundleError("no reads after the header", file=file, row=header_line + 1)

    us = _timestamps_us(cols["Timestamp"], rows, file)
    time_s = (us - us.min()) / 1e6
    epc = []
    for k, v in enumerate(cols["EPC"]):
        e = v.replace(" ", "").replace("-", "").upper()
        if not _HEX.fullmatch(e):
            raise BundleError(f"EPC {v!r} is not hexadecimal", file=file, row=rows[k],
                              column="EPC")
        epc.append(e)
    ant = _numbers(cols["Antenna"], rows, "Antenna", file, optional=False)
    bad = np.flatnonzero((np.floor(ant) != ant) | (ant < 0))
    if len(bad):
        raise BundleError(f"antenna port must be a non-negative integer, got "
                          f"{cols['Antenna'][bad[0]]!r}", file=file, row=rows[bad[0]],
                          column="Antenna")
    freq = _numbers(cols["Frequency"], rows, "Frequency", file, optional=False)
    bad = np.flatnonzero(~(freq > 0))
    if len(bad):
        raise BundleError(f"frequency must be positive, got {cols['Frequency'][bad[0]]!r}",
                          file=file, row=rows[bad[0]], column="Frequency")
    if np.median(freq) > 1e8:
        notes.append(f"{path.name}: Frequency looks like hertz already; not scaled")
    else:
        freq = freq * 1e6
    phase = _numbers(cols["PhaseAngle"], rows, "PhaseAngle", file, optional=False)
    bad = np.flatnonzero(~((phase >= -TWO_PI) & (phase <= TWO_PI)))
    if len(bad):
        raise BundleError(f"phase {phase[bad[0]]:g} is outside [0, 2π] radians (degrees?)",
                          file=file, row=rows[bad[0]], column="PhaseAngle")
    fix = (phase < 0) | (phase >= TWO_PI)
    if fix.any():
        phase = np.mod(phase, TWO_PI)
        phase[phase >= TWO_PI] = 0.0
        notes.append(f"{path.name}: {int(fix.sum())} phase(s) wrapped into [0, 2π)")
    rssi = (_numbers(cols["RSSI"], rows, "RSSI", file, optional=True)
            if "RSSI" in cols else None)
    doppler = (_numbers(cols["DopplerFrequency"], rows, "DopplerFrequency", file, optional=True)
               if "DopplerFrequency" in cols else None)
    if "Hostname" in cols:
        hosts = sorted(set(cols["Hostname"]) - {""})
        if len(hosts) > 1:
            notes.append(f"{path.name}: reads from {len(hosts)} readers ({', '.join(hosts)}); "
                         "their antenna ports are not told apart")
    notes.insert(0, f"{path.name}: imported from an Impinj ItemTest CSV ({len(rows)} reads)")
    return assemble(file=file, source="itemtest", rows=np.array(rows), antenna_column="Antenna",
                    time_column="Timestamp", time_s=time_s, epc=epc,
                    antenna=ant.astype(np.int64), frequency_hz=freq, phase_rad=phase,
                    rssi_dbm=rssi, channel=None, doppler_hz=doppler, survey=survey,
                    poses=poses, notes=notes)

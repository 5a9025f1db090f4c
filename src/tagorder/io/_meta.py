"""``survey.json`` and ``truth.json``: parse with checks, and serialise (survey-format.md)."""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from tagorder.io._json import JsonErrors, JsonPath, load_json
from tagorder.model.survey import (
    SURVEY_FORMAT,
    Antenna,
    SearchRegion,
    SpeedCalibration,
    Survey,
    Truth,
)

KNOWN_SURVEY_KEYS = ("format", "frequencies_hz", "antennas", "speed_calibration",
                     "search_region", "shelf")
DEFAULT_BORESIGHT = (0.0, 1.0, 0.0)
HEX = re.compile(r"[0-9A-F]+")


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _finite(v: Any) -> bool:
    return _is_number(v) and math.isfinite(v)


def _vec3(obj: Any, path: JsonPath, err: JsonErrors, what: str) -> np.ndarray:
    if not (isinstance(obj, list) and len(obj) == 3 and all(_finite(v) for v in obj)):
        raise err(f"{what} must be a list of 3 finite numbers, got {obj!r}", path)
    return np.array(obj, dtype=np.float64)


def _positive(obj: dict, key: str, path: JsonPath, err: JsonErrors) -> float:
    if key not in obj:
        raise err(f"missing '{key}'", (*path, key))
    v = obj[key]
    if not (_finite(v) and v > 0):
        raise err(f"'{key}' must be a positive number, got {v!r}", (*path, key))
    return float(v)


# ---------------------------------------------------------------------------- survey
def parse_survey(obj: Any, err: JsonErrors, notes: list[str]) -> Survey:
    """A :class:`Survey` from the parsed ``survey.json``; raises ``err(...)`` on bad input."""
    if not isinstance(obj, dict):
        raise err("survey.json must hold a JSON object", ())
    if "format" not in obj:
        raise err(f"missing 'format' (expected \"{SURVEY_FORMAT}\")", ("format",))
    if obj["format"] != SURVEY_FORMAT:
        raise err(f"format is {obj['format']!r}, expected \"{SURVEY_FORMAT}\"", ("format",))

    if "antennas" not in obj:
        raise err("missing 'antennas'", ("antennas",))
    ants = obj["antennas"]
    if not isinstance(ants, dict) or not ants:
        raise err("'antennas' must be a non-empty object keyed by port", ("antennas",))
    antennas: dict[int, Antenna] = {}
    for key, a in ants.items():
        path: JsonPath = ("antennas", key)
        try:
            port = int(str(key).strip())
        except ValueError:
            raise err(f"antenna port {key!r} is not an integer", path) from None
        if port in antennas:
            raise err(f"antenna port {port} is given twice", path)
        if not isinstance(a, dict):
            raise err(f"antenna {key} must be an object with 'offset_m' and 'boresight'", path)
        if "offset_m" not in a:
            raise err(f"antenna {key} has no 'offset_m'", (*path, "offset_m"))
        offset = _vec3(a["offset_m"], (*path, "offset_m"), err, "offset_m")
        if "boresight" in a:
            bore = _vec3(a["boresight"], (*path, "boresight"), err, "boresight")
            norm = float(np.linalg.norm(bore))
            if norm == 0:
                raise err("boresight must not be the zero vector", (*path, "boresight"))
            if abs(norm - 1) > 1e-6:
                notes.append(f"survey.json: antenna {key} boresight normalised (norm {norm:g})")
                bore = bore / norm
        else:
            bore = np.array(DEFAULT_BORESIGHT)
            notes.append(f"survey.json: antenna {key} has no boresight; assumed [0, 1, 0]")
        antennas[port] = Antenna(offset_m=offset, boresight=bore)

    freqs = None
    if obj.get("frequencies_hz") is not None:
        f = obj["frequencies_hz"]
        if not (isinstance(f, list) and all(_finite(v) and v > 0 for v in f)):
            raise err("'frequencies_hz' must be a list of positive numbers", ("frequencies_hz",))
        freqs = np.array(f, dtype=np.float64)

    cal = None
    if obj.get("speed_calibration") is not None:
        c = obj["speed_calibration"]
        p: JsonPath = ("speed_calibration",)
        if not isinstance(c, dict):
            raise err("'speed_calibration' must be an object", p)
        cal = SpeedCalibration(
            commanded_m_s=_positive(c, "commanded_m_s", p, err),
            duration_s=_positive(c, "duration_s", p, err),
            measured_distance_m=_positive(c, "measured_distance_m", p, err),
        )

    region = None
    if obj.get("search_region") is not None:
        r = obj["search_region"]
        if not isinstance(r, dict):
            raise err("'search_region' must be an object", ("search_region",))
        axes: dict[str, tuple[float, float] | None] = {}
        for ax in ("x_m", "y_m", "z_m"):
            v = r.get(ax)
            if v is None:
                axes[ax] = None
                continue
            if not (isinstance(v, list) and len(v) == 2 and all(_finite(u) for u in v)
                    and v[0] <= v[1]):
                raise err(f"search_region.{ax} must be [lo, hi] with lo <= hi, got {v!r}",
                          ("search_region", ax))
            axes[ax] = (float(v[0]), float(v[1]))
        region = SearchRegion(**axes)

    shelf_y = None
    if obj.get("shelf") is not None:
        s = obj["shelf"]
        if not isinstance(s, dict):
            raise err("'shelf' must be an object like {\"y_m\": 1.0}", ("shelf",))
        if s.get("y_m") is not None:
            if not _finite(s["y_m"]):
                raise err(f"shelf.y_m must be a number, got {s['y_m']!r}", ("shelf", "y_m"))
            shelf_y = float(s["y_m"])
        if set(s) - {"y_m"}:
            notes.append(f"survey.json: shelf keys {sorted(set(s) - {'y_m'})} are not kept")

    extra = {k: v for k, v in obj.items() if k not in KNOWN_SURVEY_KEYS}
    return Survey(antennas=antennas, frequencies_hz=freqs, speed_calibration=cal,
                  search_region=region, shelf_y_m=shelf_y, extra=extra)


def load_survey(path: str | Path, notes: list[str] | None = None) -> Survey:
    """Read and check ``survey.json``.

    Parameters
    ----------
    path : str or Path
        The ``survey.json`` file.
    notes : list of str, optional
        Recoveries (e.g. a missing boresight assumed) are appended here.

    Raises
    ------
    BundleError
        Missing file, malformed JSON (with its line), wrong or missing ``format``, bad
        antennas, ... naming the line and the JSON key.
    """
    p = Path(path)
    obj, text = load_json(p)
    return parse_survey(obj, JsonErrors(str(p), text), [] if notes is None else notes)


def _plain(v: Any) -> Any:
    """numpy scalars/arrays inside ``Survey.extra`` as plain JSON values."""
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, dict):
        return {str(k): _plain(u) for k, u in v.items()}
    if isinstance(v, list | tuple):
        return [_plain(u) for u in v]
    return v


def survey_to_json(survey: Survey) -> dict[str, Any]:
    """``survey.json`` contents: ``format`` and ``antennas`` always, optional keys only when
    set, then ``Survey.extra`` unchanged (extra keys never override the known ones)."""
    out: dict[str, Any] = {"format": SURVEY_FORMAT}
    if survey.frequencies_hz is not None:
        out["frequencies_hz"] = [float(f) for f in np.asarray(survey.frequencies_hz)]
    out["antennas"] = {
        str(port): {"offset_m": [float(v) for v in a.offset_m],
                    "boresight": [float(v) for v in a.boresight]}
        for port, a in sorted(survey.antennas.items())
    }
    if survey.speed_calibration is not None:
        c = survey.speed_calibration
        out["speed_calibration"] = {"commanded_m_s": float(c.commanded_m_s),
                                    "duration_s": float(c.duration_s),
                                    "measured_distance_m": float(c.measured_distance_m)}
    if survey.search_region is not None:
        r = survey.search_region
        out["search_region"] = {ax: [float(v[0]), float(v[1])]
                                for ax, v in (("x_m", r.x_m), ("y_m", r.y_m), ("z_m", r.z_m))
                                if v is not None}
    if survey.shelf_y_m is not None:
        out["shelf"] = {"y_m": float(survey.shelf_y_m)}
    for k, v in survey.extra.items():
        if k not in KNOWN_SURVEY_KEYS:
            out[k] = _plain(v)
    return out


# ---------------------------------------------------------------------------- truth
def _epc(v: Any, path: JsonPath, err: JsonErrors) -> str:
    if not isinstance(v, str):
        raise err(f"EPC must be a hex string, got {v!r}", path)
    s = v.strip().upper()
    if not HEX.fullmatch(s):
        raise err(f"EPC {v!r} is not hexadecimal", path)
    return s


def parse_truth(obj: Any, err: JsonErrors) -> Truth:
    """A :class:`Truth` from parsed ``truth.json``: ``{"tags": [...], "misplaced": [...]}``."""
    if not isinstance(obj, dict):
        raise err("truth.json must hold a JSON object", ())
    tags = obj.get("tags")
    if not isinstance(tags, list):
        raise err("missing 'tags' (a list of {epc, x_m, y_m, z_m, rank})", ("tags",))
    epcs: list[str] = []
    xyz = np.full((len(tags), 3), np.nan)
    ranks = np.zeros(len(tags), dtype=np.int64)
    seen_epc: dict[str, int] = {}
    seen_rank: dict[int, int] = {}
    for i, t in enumerate(tags):
        p: JsonPath = ("tags", i)
        if not isinstance(t, dict):
            raise err("each tag must be an object {epc, x_m, y_m, z_m, rank}", p)
        if "epc" not in t:
            raise err("tag has no 'epc'", (*p, "epc"))
        e = _epc(t["epc"], (*p, "epc"), err)
        if e in seen_epc:
            raise err(f"EPC {e} appears twice (also tags[{seen_epc[e]}])", (*p, "epc"))
        seen_epc[e] = i
        epcs.append(e)
        for k, key in enumerate(("x_m", "y_m", "z_m")):
            v = t.get(key)
            if v is None:
                continue
            if not _finite(v):
                raise err(f"'{key}' must be a number or null, got {v!r}", (*p, key))
            xyz[i, k] = float(v)
        r = t.get("rank")
        if not (isinstance(r, int) and not isinstance(r, bool) and r >= 0):
            raise err(f"'rank' must be a non-negative integer, got {r!r}", (*p, "rank"))
        if r in seen_rank:
            raise err(f"rank {r} appears twice (also tags[{seen_rank[r]}])", (*p, "rank"))
        seen_rank[r] = i
        ranks[i] = r
    mis = obj.get("misplaced", [])
    if mis is None:
        mis = []
    if not isinstance(mis, list):
        raise err("'misplaced' must be a list of EPCs", ("misplaced",))
    misplaced = [_epc(v, ("misplaced", k), err) for k, v in enumerate(mis)]
    return Truth(epc=np.array(epcs, dtype=str), xyz_m=xyz, rank=ranks, misplaced=misplaced)


def load_truth(path: str | Path) -> Truth:
    """Read and check ``truth.json`` (evaluation only)."""
    p = Path(path)
    obj, text = load_json(p)
    return parse_truth(obj, JsonErrors(str(p), text))


def truth_to_json(truth: Truth) -> dict[str, Any]:
    """``truth.json`` contents; NaN coordinates are written as ``null``."""
    def num(v: float) -> float | None:
        return float(v) if math.isfinite(v) else None

    tags = [{"epc": str(e), "x_m": num(p[0]), "y_m": num(p[1]), "z_m": num(p[2]),
             "rank": int(r)}
            for e, p, r in zip(truth.epc, np.asarray(truth.xyz_m), truth.rank, strict=True)]
    return {"tags": tags, "misplaced": [str(e) for e in truth.misplaced]}

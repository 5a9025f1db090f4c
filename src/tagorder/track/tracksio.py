"""The ``tagorder-tracks/1`` format (docs/tracks-format.md): write, read and check."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from tagorder.errors import BundleError
from tagorder.track.known import TagTrack, Tracks

FORMAT = "tagorder-tracks/1"


def _finite(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def to_json(tracks: Tracks) -> dict:
    """The JSON object of ``tracks`` (non-finite numbers become null)."""
    tags = []
    for t in tracks.tags:
        tags.append({
            "epc": t.epc, "t0_s": round(float(t.t0_s), 6),
            "start_m": [round(float(v), 6) for v in t.start_m],
            "start_sigma_m": [_finite(round(float(v), 6)) for v in t.start_sigma_m],
            "n_reads": int(t.n_reads),
            "time_s": [round(float(v), 6) for v in t.time_s],
            "x_m": [round(float(v), 6) for v in t.xyz_m[:, 0]],
            "y_m": [round(float(v), 6) for v in t.xyz_m[:, 1]],
            "z_m": [round(float(v), 6) for v in t.xyz_m[:, 2]],
            "sigma_m": [_finite(round(float(v), 6)) for v in t.sigma_m],
            "info": {k: _finite(float(v)) for k, v in t.info.items()},
        })
    return {"format": FORMAT, "method": tracks.method, "track": tracks.track,
            "frame": "world", "tags": tags, "unplaced": dict(tracks.unplaced),
            "notes": list(tracks.notes)}


def write_tracks(tracks: Tracks, path: str | Path) -> Path:
    """Write ``tracks`` as ``tagorder-tracks/1`` JSON; returns the path."""
    p = Path(path)
    p.write_text(json.dumps(to_json(tracks), indent=1) + "\n")
    return p


def _need(obj: dict, key: str, kind: type | tuple, file: str, where: str):
    if not isinstance(obj, dict) or key not in obj:
        raise BundleError(f"missing key {key!r}", file=file, column=f"{where}{key}")
    v = obj[key]
    if not isinstance(v, kind) or isinstance(v, bool):
        raise BundleError(f"expected {kind}, got {type(v).__name__}", file=file,
                          column=f"{where}{key}")
    return v


def _array(obj: dict, key: str, file: str, where: str, *, nullable: bool = False
           ) -> np.ndarray:
    v = _need(obj, key, list, file, where)
    out = np.empty(len(v))
    for i, x in enumerate(v):
        if x is None and nullable:
            out[i] = np.inf
        elif isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x):
            out[i] = x
        else:
            raise BundleError(f"element {i} is {x!r}, not a finite number", file=file,
                              column=f"{where}{key}")
    return out


def read_tracks(path: str | Path) -> Tracks:
    """Read and check a ``tagorder-tracks/1`` file.

    Raises
    ------
    BundleError
        Naming the file and the key (``tags[3].x_m``) at fault: not JSON, another
        format, a missing key, a non-finite number, arrays of different lengths, times
        not increasing.
    """
    p = Path(path)
    f = str(p)
    try:
        doc = json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise BundleError(f"not JSON ({exc.msg})", file=f, row=exc.lineno) from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise BundleError(f"format is {got!r}, expected {FORMAT!r}", file=f, column="format")
    method = _need(doc, "method", str, f, "")
    track = _need(doc, "track", dict, f, "")
    raw = _need(doc, "tags", list, f, "")
    tags = []
    for i, t in enumerate(raw):
        w = f"tags[{i}]."
        epc = _need(t, "epc", str, f, w)
        times = _array(t, "time_s", f, w)
        cols = [_array(t, k, f, w) for k in ("x_m", "y_m", "z_m")]
        sig = _array(t, "sigma_m", f, w, nullable=True)
        for k, a in zip(("x_m", "y_m", "z_m", "sigma_m"), (*cols, sig), strict=True):
            if len(a) != len(times):
                raise BundleError(f"has {len(a)} values, time_s has {len(times)}", file=f,
                                  column=w + k)
        if len(times) == 0 or np.any(np.diff(times) <= 0):
            raise BundleError("must be non-empty and strictly increasing", file=f,
                              column=w + "time_s")
        start = _array(t, "start_m", f, w)
        ssig = _array(t, "start_sigma_m", f, w, nullable=True)
        if len(start) != 3 or len(ssig) != 3:
            raise BundleError("start_m and start_sigma_m need 3 values", file=f,
                              column=w + "start_m")
        tags.append(TagTrack(
            epc=epc, t0_s=float(_need(t, "t0_s", int | float, f, w)), start_m=start,
            start_sigma_m=ssig, time_s=times, xyz_m=np.stack(cols, axis=1), sigma_m=sig,
            n_reads=int(_need(t, "n_reads", int, f, w)),
            info={k: (np.inf if v is None else v) for k, v in t.get("info", {}).items()}))
    unplaced = doc.get("unplaced", {})
    if not isinstance(unplaced, dict):
        raise BundleError("expected an object EPC -> reason", file=f, column="unplaced")
    return Tracks(method=method, track=track, tags=tags, unplaced=dict(unplaced),
                  notes=list(doc.get("notes", [])))


def plot_tracks(tracks: Tracks, path: str | Path, *, antennas_m: np.ndarray | None = None
                ) -> Path:
    """Top view (x, y) of every trajectory, its start marked, antennas as triangles."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 5))
    for t in tracks.tags:
        (line,) = ax.plot(t.xyz_m[:, 0], t.xyz_m[:, 1], lw=1)
        ax.plot(t.start_m[0], t.start_m[1], "o", color=line.get_color(), ms=4)
        ax.annotate(t.epc[-4:], (t.start_m[0], t.start_m[1]), fontsize=7)
    if antennas_m is not None and len(antennas_m):
        ax.plot(antennas_m[:, 0], antennas_m[:, 1], "k^", ms=8, label="antennas")
        ax.legend(loc="best", fontsize=8)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"{len(tracks.tags)} trajectories ({tracks.method}, "
                 f"{tracks.track.get('kind', '?')} track); dots: first read")
    fig.tight_layout()
    p = Path(path)
    fig.savefig(p, dpi=120)
    plt.close(fig)
    return p

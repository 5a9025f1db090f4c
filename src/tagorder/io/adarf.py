"""Importer for the public AdaRF recordings (GitHub dapowan/AdaRF, Proc. ACM IMWUT 2019).

Layout of a checkout (read from the checkout itself; nothing of it is in this package):

- ``dataset/<N>/<train|test>/<YYMMDD>-<II>-<P>-<F>/<i>.csv``: one CSV per aperture point
  ``i = 0 … P-1``, columns ``epc, antennaIndex, frequency, time, RSSI, phase,
  dopplerShift, velocity, x, y, z, angle`` (``time``, ``velocity``, ``angle`` and the
  ``y`` value 1.63 are documented as invalid). The reader stops at each point.
- ``dataset/config.txt``: one line per group of experiments, ``A I:X Y P F [S]`` (date
  ``A``, index range ``I``, tag row centre ``X`` and range ``Y`` in cm, points ``P``,
  channels ``F``, optional separation ``S`` in cm).
- ``codes/config.py``: per dataset split the EPCs in their order along +x, the separation
  (0 when it varies per experiment and ``S`` gives it) and the year prefix of the folders.
  It is parsed with :mod:`ast`, never executed.

Ground truth (the repository's README, "Reconstruct tag location"): the listed tags lie at
``y = Y`` on one line, ``x = X + S·(i − (n − 1)/2)``, ``z = 0``. Truth is written only
where it follows unambiguously:

- a split whose config has several lines of tags (``line``: D5) has tags of different lines
  at the same x, so no order along x: refused;
- a recording in which an EPC the config does not list is read about as often as the
  listed ones (≥ ``stray_ratio`` of their median reads, i.e. a tag in the beam at every
  point, not a stray tag elsewhere in the room) means the config's tag list is not the row
  that was measured (D3 test, D4 train): refused.

Stray EPCs are kept in ``reads.csv`` as a reader would report them; ``catalog.csv`` lists
the config's tags in their order, so the pipeline ignores the strays and the catalogue diff
can be scored (truth: nothing misplaced).

Geometry written to the bundle: antenna port ``antennaIndex`` at the robot's origin,
boresight +y; one pose per point at ``(x, 0, 0)`` from the CSV's ``x`` column; the reads
of point ``i`` are spread over ``[i, i + 0.5)`` s in file order (the recording has no
valid time). Search region: x over the aperture ± 0.1 m, y from 0.3 to 1.2 m, z = 0 (the
recordings are 2-D).
"""

from __future__ import annotations

import ast
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv

from tagorder.errors import BundleError
from tagorder.model.reads import Reads
from tagorder.model.survey import (
    Antenna,
    Bundle,
    Catalog,
    Poses,
    SearchRegion,
    Survey,
    Truth,
)

ACCEPTANCE_SPLIT = ("4", "test")
"""``dataset/4/test`` is kept for acceptance: converting a whole checkout skips it."""

_FOLDER = re.compile(r"(\d{6})-(\d{2})-(\d+)-(\d+)")
_REQUIRED = ("epc", "antennaIndex", "frequency", "phase", "x")
TWO_PI = 2.0 * np.pi


@dataclass(frozen=True)
class SplitConfig:
    """One ``CONFIG_D<N>_<SPLIT>`` entry of ``codes/config.py``."""

    epcs: list[str]
    separation_cm: float
    year: str
    lines: list[int] | None = None


@dataclass(frozen=True)
class ExperimentConfig:
    """One experiment's line of ``dataset/config.txt``."""

    x_center_cm: float
    y_cm: float
    points: int
    channels: int
    separation_cm: float | None
    line: int


@dataclass
class AdarfCheckout:
    """A checkout of the AdaRF repository: its configs, parsed."""

    root: Path
    splits: dict[tuple[str, str], SplitConfig]
    experiments: dict[str, ExperimentConfig] = field(default_factory=dict)

    @classmethod
    def open(cls, root: str | Path) -> AdarfCheckout:
        root = Path(root)
        cfg_py = root / "codes" / "config.py"
        cfg_txt = root / "dataset" / "config.txt"
        for p in (cfg_py, cfg_txt):
            if not p.is_file():
                raise BundleError("not an AdaRF checkout (missing codes/config.py or "
                                  "dataset/config.txt)", file=str(p))
        return cls(root, parse_config_py(cfg_py), parse_config_txt(cfg_txt))

    def split_of(self, folder: Path) -> tuple[str, str]:
        """``(N, split)`` of an experiment folder ``dataset/N/split/name``."""
        try:
            rel = folder.resolve().relative_to((self.root / "dataset").resolve())
        except ValueError as exc:
            raise BundleError("experiment folder is not under the checkout's dataset/",
                              file=str(folder)) from exc
        if len(rel.parts) != 3:
            raise BundleError("expected dataset/<N>/<train|test>/<experiment>",
                              file=str(folder))
        return rel.parts[0], rel.parts[1]

    def experiment_dirs(self, n: str, split: str) -> list[Path]:
        d = self.root / "dataset" / n / split
        return sorted(p for p in d.iterdir() if p.is_dir() and _FOLDER.fullmatch(p.name))


# ---------------------------------------------------------------------------- configs
def parse_config_py(path: Path) -> dict[tuple[str, str], SplitConfig]:
    """The ``CONFIG_D<N>_<TRAIN|TEST>`` dicts of ``codes/config.py`` (by :mod:`ast`: list
    literals of byte strings, names bound to them, dict literals)."""
    text = path.read_text(encoding="utf-8", errors="replace")
    try:
        tree = ast.parse(text, filename=str(path))
    except SyntaxError as exc:
        raise BundleError(f"cannot parse: {exc.msg}", file=str(path), row=exc.lineno) from exc
    env: dict[str, object] = {}

    def value(node: ast.AST) -> object:
        if isinstance(node, ast.Name):
            if node.id not in env:
                raise BundleError(f"name {node.id!r} used before it is bound", file=str(path),
                                  row=node.lineno)
            return env[node.id]
        if isinstance(node, ast.List | ast.Tuple):
            return [value(e) for e in node.elts]
        if isinstance(node, ast.Dict):
            return {value(k): value(v) for k, v in zip(node.keys, node.values, strict=True)
                    if k is not None}
        if isinstance(node, ast.Constant):
            return node.value.decode() if isinstance(node.value, bytes) else node.value
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
            v = value(node.operand)
            if isinstance(v, int | float):
                return -v
        raise BundleError("unsupported expression in a config value", file=str(path),
                          row=getattr(node, "lineno", None))

    out: dict[tuple[str, str], SplitConfig] = {}
    for node in tree.body:
        if not (isinstance(node, ast.Assign) and len(node.targets) == 1
                and isinstance(node.targets[0], ast.Name)):
            continue
        name = node.targets[0].id
        try:
            env[name] = value(node.value)
        except BundleError:
            continue  # e.g. numpy calls: not needed
        m = re.fullmatch(r"CONFIG_D(\d+)_(TRAIN|TEST)", name)
        if m and isinstance(env[name], dict):
            d = env[name]
            try:
                epcs = [str(e).upper() for e in d["EPC"]]  # type: ignore[index]
                sep = float(d["separation"])  # type: ignore[index]
                year = str(d["year"])  # type: ignore[index]
            except (KeyError, TypeError, ValueError) as exc:
                raise BundleError(f"{name} lacks EPC, separation or year ({exc})",
                                  file=str(path), row=node.lineno) from exc
            lines = d.get("line")  # type: ignore[union-attr]
            out[(m.group(1), m.group(2).lower())] = SplitConfig(
                epcs, sep, year, [int(v) for v in lines] if lines else None)
    if not out:
        raise BundleError("no CONFIG_D<N>_<TRAIN|TEST> dicts found", file=str(path))
    return out


def parse_config_txt(path: Path) -> dict[str, ExperimentConfig]:
    """Map experiment folder names (without the year) ``MMDD-II-P-F`` to their config."""
    out: dict[str, ExperimentConfig] = {}
    lines = path.read_text(encoding="utf-8-sig", errors="replace").splitlines()
    for i, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        m = re.fullmatch(r"\s*(\d{4})\s+(\d+)-(\d+):(\S+)\s+(\S+)\s+(\d+)\s+(\d+)(?:\s+(\S+))?\s*",
                         line)
        if not m:
            raise BundleError("expected 'MMDD I-J:X Y P F [S]'", file=str(path), row=i)
        try:
            x, y = float(m.group(4)), float(m.group(5))
            s = float(m.group(8)) if m.group(8) else None
        except ValueError as exc:
            raise BundleError(f"not a number: {exc}", file=str(path), row=i) from exc
        for j in range(int(m.group(2)), int(m.group(3)) + 1):
            key = f"{m.group(1)}-{j:02d}-{m.group(6)}-{m.group(7)}"
            out[key] = ExperimentConfig(x, y, int(m.group(6)), int(m.group(7)), s, i)
    return out


# ---------------------------------------------------------------------------- reading
def _read_point(path: Path) -> pa.Table:
    """One aperture point's CSV, checked; the EPC column is read as text."""
    try:
        t = pacsv.read_csv(path, read_options=pacsv.ReadOptions(use_threads=False),
                           convert_options=pacsv.ConvertOptions(
            column_types={"epc": pa.string()}, strings_can_be_null=False))
    except (pa.ArrowInvalid, OSError) as exc:
        msg = str(exc)
        m = re.search(r"[Rr]ow #?(\d+)", msg)
        raise BundleError(f"unreadable CSV: {msg.splitlines()[0]}", file=str(path),
                          row=int(m.group(1)) + 1 if m else None) from exc
    names = [n.lstrip("\ufeff").strip() for n in t.column_names]
    t = t.rename_columns(names)
    for c in _REQUIRED:
        if c not in names:
            raise BundleError(f"missing column '{c}' (header: {', '.join(names)})",
                              file=str(path), row=1, column=c)
    return t


def _numeric(t: pa.Table, name: str, path: Path) -> np.ndarray:
    """A numeric column as float64; a cell that is not a number names its row."""
    col = t.column(name)
    if pa.types.is_null(col.type):  # every cell blank: NaN (the checks name row 2)
        return np.full(len(col), np.nan)
    if pa.types.is_integer(col.type) or pa.types.is_floating(col.type):
        return col.to_numpy(zero_copy_only=False).astype(np.float64)
    for i, v in enumerate(col.to_pylist()):
        try:
            float(v)
        except (TypeError, ValueError):
            raise BundleError(f"not a number: {v!r}", file=str(path), row=i + 2,
                              column=name) from None
    return np.asarray(col.to_pylist(), dtype=np.float64)


def _check(bad: np.ndarray, path: Path, column: str, message: str, values: np.ndarray) -> None:
    idx = np.flatnonzero(bad)
    if len(idx):
        i = int(idx[0])
        raise BundleError(f"{message}, got {values[i]!r}", file=str(path), row=i + 2,
                          column=column)


@dataclass
class _Point:
    epc: np.ndarray
    antenna: np.ndarray
    freq_hz: np.ndarray
    phase_rad: np.ndarray
    rssi_dbm: np.ndarray | None
    doppler_hz: np.ndarray | None
    x_m: float


def _load_point(path: Path) -> _Point:
    t = _read_point(path)
    col = pc.utf8_trim_whitespace(t.column("epc"))
    ok = np.asarray(pc.match_substring_regex(col, r"^[0-9A-Fa-f]+$"), dtype=bool)
    _check(~ok, path, "epc", "EPC is not hexadecimal",
           np.asarray(t.column("epc").to_pylist(), dtype=object) if not ok.all() else ok)
    epc = np.asarray(pc.utf8_upper(col).to_numpy(zero_copy_only=False)).astype(str)
    ant = _numeric(t, "antennaIndex", path)
    _check(~np.isfinite(ant) | (ant < 0) | (np.floor(ant) != ant), path, "antennaIndex",
           "antenna index must be a non-negative integer", ant)
    freq = _numeric(t, "frequency", path)
    _check(~(freq > 1e8) | ~np.isfinite(freq), path, "frequency",
           "frequency must be in hertz (> 1e8)", freq)
    phase = _numeric(t, "phase", path)
    _check(~np.isfinite(phase) | (phase < 0) | (phase > TWO_PI + 1e-9), path, "phase",
           "phase must be a finite angle in [0, 2π] radians", phase)
    phase = np.mod(phase, TWO_PI)
    x = _numeric(t, "x", path)
    _check(~np.isfinite(x), path, "x", "x must be finite", x)
    if len(x) and np.ptp(x) > 1e-3:
        i = int(np.argmax(np.abs(x - np.median(x))))
        raise BundleError(f"x differs within one aperture point ({x[i]:g} vs median "
                          f"{np.median(x):g} m)", file=str(path), row=i + 2, column="x")
    rssi = _numeric(t, "RSSI", path) if "RSSI" in t.column_names else None
    dop = _numeric(t, "dopplerShift", path) if "dopplerShift" in t.column_names else None
    return _Point(epc, ant.astype(np.int32), freq, phase, rssi,
                  dop, float(np.median(x)) if len(x) else float("nan"))


def _points(folder: Path) -> Iterator[tuple[int, Path]]:
    files = {}
    for p in folder.glob("*.csv"):
        if p.stem.isdigit():
            files[int(p.stem)] = p
    if not files:
        raise BundleError("no aperture-point CSVs (0.csv, 1.csv, …)", file=str(folder))
    missing = sorted(set(range(max(files) + 1)) - set(files))
    if missing:
        raise BundleError(f"aperture point file {missing[0]}.csv is missing",
                          file=str(folder / f"{missing[0]}.csv"))
    for i in sorted(files):
        yield i, files[i]


# ---------------------------------------------------------------------------- truth
def derive_truth(split: SplitConfig, exp: ExperimentConfig, reads: Reads, *,
                 stray_ratio: float = 0.8) -> tuple[Truth | None, str]:
    """The tags' true positions, or None with the reason it is ambiguous."""
    if split.lines:
        return None, (f"tags stand on {len(split.lines)} lines at shared x positions: no "
                      "unambiguous order along x")
    sep = exp.separation_cm if exp.separation_cm is not None else split.separation_cm
    if not sep > 0:
        return None, "no tag separation in config.txt or config.py"
    counts = np.bincount(reads.epc_index, minlength=len(reads.epcs))
    count_of = {str(e): int(c) for e, c in zip(reads.epcs, counts, strict=True)}
    listed = [count_of.get(e, 0) for e in split.epcs]
    if min(listed) == 0:
        gone = [e for e in split.epcs if count_of.get(e, 0) == 0]
        return None, f"listed tag(s) never read: {', '.join(gone)}"
    med = float(np.median(listed))
    strong = sorted(e for e, c in count_of.items()
                    if e not in split.epcs and c >= stray_ratio * med)
    if strong:
        return None, (f"EPC(s) {', '.join(strong)} not in the config's tag list were read as "
                      f"often as the listed tags (≥ {stray_ratio:.0%} of their median "
                      f"{med:.0f} reads): the list is not the measured row")
    n = len(split.epcs)
    x = (exp.x_center_cm + sep * (np.arange(n) - (n - 1) / 2.0)) / 100.0
    xyz = np.stack([x, np.full(n, exp.y_cm / 100.0), np.zeros(n)], axis=1)
    return Truth(np.array(split.epcs), xyz, np.arange(n), []), ""


# ---------------------------------------------------------------------------- import
def import_adarf_experiment(folder: str | Path, checkout: AdarfCheckout | None = None, *,
                            stray_ratio: float = 0.8) -> Bundle:
    """One experiment folder as a bundle (with ``truth`` and ``catalog`` where the truth
    is unambiguous; ``notes`` says why not otherwise).

    Parameters
    ----------
    folder : path
        ``<checkout>/dataset/<N>/<split>/<YYMMDD-II-P-F>``.
    checkout : AdarfCheckout, optional
        Parsed configs (found by walking up from ``folder`` when not given).
    stray_ratio : float
        An unlisted EPC read at least this fraction of the listed tags' median reads makes
        the truth ambiguous.
    """
    folder = Path(folder)
    if checkout is None:
        checkout = AdarfCheckout.open(folder.resolve().parents[3])
    n, split_name = checkout.split_of(folder)
    m = _FOLDER.fullmatch(folder.name)
    if not m:
        raise BundleError("experiment folder name is not YYMMDD-II-P-F", file=str(folder))
    notes = [f"imported from the AdaRF recording {n}/{split_name}/{folder.name}"]
    parts: list[_Point] = []
    for i, p in _points(folder):
        pt = _load_point(p)
        parts.append(pt)
        if i != len(parts) - 1:  # pragma: no cover  (_points yields 0..P-1)
            raise AssertionError
    n_pts = len(parts)
    cnt = np.array([len(p.epc) for p in parts])
    t = np.concatenate([i + 0.5 * np.arange(c) / max(c, 1) for i, c in enumerate(cnt)])

    def cat(name: str) -> np.ndarray | None:
        vals = [getattr(p, name) for p in parts]
        return None if any(v is None for v in vals) else np.concatenate(vals)

    reads = Reads.from_columns(time_s=t, epc=np.concatenate([p.epc for p in parts]),
                               antenna=cat("antenna"), frequency_hz=cat("freq_hz"),
                               phase_rad=cat("phase_rad"), rssi_dbm=cat("rssi_dbm"),
                               doppler_hz=cat("doppler_hz"))
    xs = np.array([p.x_m for p in parts])
    fin = np.isfinite(xs)
    if not fin.any():
        raise BundleError("no aperture point has any reads", file=str(folder))
    for i in np.flatnonzero(~fin):
        notes.append(f"{i}.csv has no reads; its position interpolated from its neighbours")
    xs = np.interp(np.arange(n_pts), np.flatnonzero(fin), xs[fin])
    pose_t = np.repeat(np.arange(n_pts, dtype=np.float64), 2) + np.tile([0.0, 0.9], n_pts)
    poses = Poses(pose_t, np.repeat(xs, 2), np.zeros(2 * n_pts), np.zeros(2 * n_pts),
                  np.zeros(2 * n_pts))
    ports = np.unique(reads.antenna)
    survey = Survey(
        antennas={int(a): Antenna(np.zeros(3), np.array([0.0, 1.0, 0.0])) for a in ports},
        frequencies_hz=np.unique(reads.frequency_hz),
        search_region=SearchRegion(x_m=(float(xs.min()) - 0.1, float(xs.max()) + 0.1),
                                   y_m=(0.3, 1.2), z_m=(0.0, 0.0)),
        extra={"import": {"source": "adarf", "file": f"{n}/{split_name}/{folder.name}",
                          "notes": notes}},
    )
    truth = catalog = None
    split = checkout.splits.get((n, split_name))
    key = f"{m.group(1)[2:]}-{m.group(2)}-{m.group(3)}-{m.group(4)}"
    exp = checkout.experiments.get(key)
    if split is None:
        notes.append(f"no CONFIG_D{n}_{split_name.upper()} in codes/config.py: no truth")
    elif exp is None:
        notes.append(f"no line for {key} in dataset/config.txt: no truth")
    elif m.group(1)[:2] != split.year:
        notes.append(f"folder year {m.group(1)[:2]} is not the split's {split.year}: no truth")
    else:
        truth, why = derive_truth(split, exp, reads, stray_ratio=stray_ratio)
        if truth is None:
            notes.append(f"truth not derived: {why}")
        else:
            k = len(split.epcs)
            catalog = Catalog(np.array(split.epcs), np.array(["row"] * k), np.arange(k),
                              np.array([f"tag {e[-4:]}" for e in split.epcs]))
    return Bundle(survey=survey, reads=reads, poses=poses, catalog=catalog, truth=truth,
                  notes=notes)


def adarf_experiments(source: str | Path, *, include_acceptance: bool = False
                      ) -> tuple[AdarfCheckout, list[Path]]:
    """The experiment folders under ``source``: a checkout root (every split but
    ``dataset/4/test`` unless ``include_acceptance``), a split folder or one experiment."""
    src = Path(source).resolve()
    for root in (src, *src.parents):
        if (root / "codes" / "config.py").is_file() and (root / "dataset").is_dir():
            break
    else:
        raise BundleError("not inside an AdaRF checkout (no codes/config.py above it)",
                          file=str(source))
    co = AdarfCheckout.open(root)
    if src == root or src == root / "dataset":
        dirs = []
        for n, split in sorted(co.splits):
            if (n, split) == ACCEPTANCE_SPLIT and not include_acceptance:
                continue
            if (root / "dataset" / n / split).is_dir():
                dirs.extend(co.experiment_dirs(n, split))
        return co, dirs
    rel = src.relative_to(root / "dataset").parts
    if len(rel) == 2:
        return co, co.experiment_dirs(*rel)
    if len(rel) == 3:
        return co, [src]
    raise BundleError("expected a checkout, dataset/<N>/<split> or an experiment folder",
                      file=str(source))


def convert_adarf(source: str | Path, out: str | Path, *, include_acceptance: bool = False,
                  every: int = 1, progress=None) -> dict[str, dict[str, int]]:
    """Convert AdaRF experiments to bundles ``OUT/D<N>-<split>/<experiment>/`` (Parquet
    reads). Experiments already converted are kept (a rerun resumes).

    Parameters
    ----------
    every : int
        Convert every ``every``-th experiment of each split (D1's 250 training runs are
        large); 1 converts all.
    progress : callable, optional
        Called with ``(done, total, name)`` after each experiment.

    Returns
    -------
    dict
        Per set: experiments converted, with truth, without truth.
    """
    from tagorder.io.bundle import write_bundle

    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    co, dirs = adarf_experiments(source, include_acceptance=include_acceptance)
    by_split: dict[tuple[str, str], list[Path]] = {}
    for d in dirs:
        by_split.setdefault(co.split_of(d), []).append(d)
    todo = [d for ds in by_split.values() for d in ds[::every]]
    summary: dict[str, dict[str, int]] = {}
    out = Path(out)
    for k, d in enumerate(todo):
        n, split = co.split_of(d)
        name = f"D{n}-{split}"
        s = summary.setdefault(name, {"experiments": 0, "with_truth": 0, "without_truth": 0})
        target = out / name / d.name
        if not target.is_dir():
            b = import_adarf_experiment(d, co)
            part = target.with_name(target.name + ".part")
            write_bundle(b, part, reads_format="parquet")
            part.rename(target)  # whole bundles only: an interrupted run resumes cleanly
        s["experiments"] += 1
        s["with_truth" if (target / "truth.json").is_file() else "without_truth"] += 1
        if progress is not None:
            progress(k + 1, len(todo), f"{name}/{d.name}")
    return summary

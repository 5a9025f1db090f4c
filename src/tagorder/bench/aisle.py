"""A large synthetic aisle survey written straight to a Parquet bundle (vectorised numpy).

The physical simulator (:mod:`tagorder.sim`) models inventory rounds, so a 10 000-tag aisle
gets ~100 reads per tag (about 1 M reads). The scale benchmarks want more reads than a real
reader would give (≥ 5 M), fast, so this module writes a valid ``tagorder-survey/1``
bundle directly: books on four shelf levels along an aisle, a robot at 5 cm/s with two
antennas, 16 hopping channels, phases from the direct path with per-tag, per-channel and
per-antenna offsets and thermal noise. It is a load generator, not a physics model.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from tagorder import C_M_S
from tagorder.io import write_bundle
from tagorder.model import Antenna, Bundle, Catalog, Poses, Reads, SearchRegion, Survey, Truth

CHINA_PLAN_HZ = 920.625e6 + 0.25e6 * np.arange(16)
LEVELS_Z_M = (0.25, 0.60, 0.95, 1.30)
PORT_Z_M = {1: 0.45, 2: 1.10}


def aisle_layout(n_tags: int, *, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tag positions (n, 3), shelf level (n,) and position on the level (n,)."""
    rng = np.random.default_rng(seed)
    level = np.arange(n_tags) % len(LEVELS_Z_M)
    xyz = np.empty((n_tags, 3))
    pos = np.empty(n_tags, dtype=np.int64)
    for lv in range(len(LEVELS_Z_M)):
        m = np.flatnonzero(level == lv)
        x = 0.5 + np.cumsum(rng.uniform(0.01, 0.06, len(m)))
        xyz[m, 0] = x
        xyz[m, 1] = 1.0 + rng.normal(0.0, 0.003, len(m))
        xyz[m, 2] = LEVELS_Z_M[lv] + rng.normal(0.0, 0.01, len(m))
        pos[m] = np.arange(len(m))
    return xyz, level, pos


def write_aisle_bundle(path: str | Path, n_tags: int, *, reads_per_tag: int = 500,
                       seed: int = 0, speed_m_s: float = 0.05, beam_half_m: float = 0.7,
                       row_group_rows: int = 262_144, phase_noise_rad: float = 0.1,
                       order: str = "time") -> Path:
    """Write an aisle bundle of ``n_tags`` books with ``reads_per_tag`` reads each.

    Parameters
    ----------
    path : str or Path
        Bundle directory (created).
    n_tags, reads_per_tag : int
    seed : int
    speed_m_s : float
        Robot speed along +x.
    beam_half_m : float
        A tag is read while the robot is within this distance of it along x.
    row_group_rows : int
        Parquet row-group size.
    phase_noise_rad : float
        Thermal phase noise σ.
    order : {'time', 'epc'}
        Row order of ``reads.parquet``: by time (as a reader records) or grouped by EPC.

    Returns
    -------
    Path
        The bundle directory, with ``survey.json``, ``reads.parquet``, ``poses.csv``,
        ``catalog.csv`` (one shelf per level) and ``truth.json``.
    """
    root = Path(path)
    rng = np.random.default_rng(seed + 1)
    xyz, level, pos = aisle_layout(n_tags, seed=seed)
    epcs = np.array([f"E2801160{i:016X}" for i in range(n_tags)])
    x_end = float(xyz[:, 0].max()) + beam_half_m + 0.5
    duration = x_end / speed_m_s
    t_pose = np.arange(0.0, duration + 1.0, 1.0)
    poses = Poses(t_pose, speed_m_s * t_pose, np.zeros_like(t_pose), np.zeros_like(t_pose),
                  np.zeros_like(t_pose))
    survey = Survey(
        antennas={p: Antenna(np.array([0.0, 0.0, z]), np.array([0.0, 1.0, 0.0]))
                  for p, z in PORT_Z_M.items()},
        frequencies_hz=CHINA_PLAN_HZ.copy(),
        search_region=SearchRegion(y_m=(0.8, 1.2), z_m=(0.1, 1.45)),
        shelf_y_m=1.0,
        extra={"generator": {"name": "tagorder.bench.aisle", "seed": seed,
                             "n_tags": n_tags, "reads_per_tag": reads_per_tag}},
    )
    shelf = np.array([f"level-{lv}" for lv in level])
    catalog = Catalog(epc=epcs, shelf=shelf, position=pos, label=epcs.copy())
    rank = np.empty(n_tags, dtype=np.int64)
    rank[np.lexsort((np.arange(n_tags), xyz[:, 0]))] = np.arange(n_tags)
    truth = Truth(epc=epcs, xyz_m=xyz, rank=rank, misplaced=[])
    stub = Reads.from_columns(time_s=np.zeros(1), epc=epcs[:1], antenna=np.ones(1),
                              frequency_hz=CHINA_PLAN_HZ[:1], phase_rad=np.zeros(1))
    write_bundle(Bundle(survey, stub, poses, catalog, truth), root, reads_format="parquet")

    # reads: per tag, uniform times over its visibility window
    n = n_tags * reads_per_tag
    tag = np.repeat(np.arange(n_tags, dtype=np.int32), reads_per_tag)
    t0 = np.clip((xyz[:, 0] - beam_half_m) / speed_m_s, 0.0, duration)
    t1 = np.clip((xyz[:, 0] + beam_half_m) / speed_m_s, 0.0, duration)
    t = t0[tag] + rng.uniform(0.0, 1.0, n) * (t1 - t0)[tag]
    hop = rng.permutation(16)
    ch = hop[(t / 0.2).astype(np.int64) % 16]
    port = np.where(rng.uniform(size=n) < 0.5, 1, 2).astype(np.int32)
    f = CHINA_PLAN_HZ[ch]
    ax = speed_m_s * t
    az = np.where(port == 1, PORT_Z_M[1], PORT_Z_M[2])
    d = np.sqrt((xyz[tag, 0] - ax) ** 2 + xyz[tag, 1] ** 2 + (xyz[tag, 2] - az) ** 2)
    off_tag = rng.uniform(0.0, 2 * math.pi, n_tags)
    off_ch = rng.normal(0.0, 0.1, (n_tags, 16))
    off_port = np.array([0.0, 0.7, 2.1])
    ph = (4 * math.pi * f * d / C_M_S + off_tag[tag] + off_ch[tag, ch] + off_port[port]
          + rng.normal(0.0, phase_noise_rad, n))
    ph = np.mod(ph, 2 * math.pi)
    ph[ph >= 2 * math.pi] = 0.0
    rssi = np.round(-45.0 - 20.0 * np.log10(d) + rng.normal(0.0, 0.5, n), 1)
    order_idx = np.argsort(t, kind="stable") if order == "time" else np.lexsort((t, tag))
    table = pa.table({
        "time_s": pa.array(t[order_idx]),
        "epc": pa.DictionaryArray.from_arrays(pa.array(tag[order_idx]), pa.array(epcs)),
        "antenna": pa.array(port[order_idx]),
        "frequency_hz": pa.array(f[order_idx]),
        "phase_rad": pa.array(ph[order_idx]),
        "rssi_dbm": pa.array(rssi[order_idx]),
        "channel": pa.array(ch[order_idx].astype(np.int32)),
    })
    pq.write_table(table, root / "reads.parquet", row_group_size=row_group_rows)
    return root

"""Where the tags are: shelf rows (with misplaced books), a circular track, stray tags, EPCs
and call-number labels."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tagorder.sim.scene import Scene

_HEX = np.array(list("0123456789ABCDEF"))
_CLASSES = ("PR6063", "QA76.73", "QA76.9", "QA76.95", "QC174.5", "TK5103", "TK5105.5")


@dataclass(frozen=True, eq=False)
class Layout:
    """The tags of a scene, in the survey frame at t = 0.

    Rows are the shelf tags in catalogue order (level by level), then the stray tags.

    Attributes
    ----------
    xyz_m : ndarray, shape (n, 3)
        True position (survey frame, t = 0).
    epc : ndarray, shape (n,), str
        24 upper-case hex characters.
    level : ndarray, shape (n,), int
        Shelf level (-1 for strays).
    shelf : ndarray, shape (n,), str
        Catalogue shelf name ('A', 'B', ... bottom to top; '' for strays).
    position : ndarray, shape (n,), int
        Catalogue position within the shelf (-1 for strays).
    label : ndarray, shape (n,), str
        Call-number label.
    misplaced : ndarray, shape (n,), bool
        Books physically moved away from their catalogue place.
    stray : ndarray, shape (n,), bool
        Tags not in the catalogue or the truth.
    coupling : ndarray, shape (n,), float
        ``1 - d / shadow_distance_m`` clipped to [0, 1], ``d`` the nearest other tag (0 when
        shadowing is off).
    """

    xyz_m: np.ndarray
    epc: np.ndarray
    level: np.ndarray
    shelf: np.ndarray
    position: np.ndarray
    label: np.ndarray
    misplaced: np.ndarray
    stray: np.ndarray
    coupling: np.ndarray

    def __len__(self) -> int:
        return len(self.epc)

    @property
    def shelf_tags(self) -> np.ndarray:
        """Indices of the catalogued (non-stray) tags."""
        return np.flatnonzero(~self.stray)


def make_epcs(n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` distinct 24-character EPCs: most ``E280...``, some with leading zeros, some
    all digits (to exercise string handling: an EPC must never be read as a number).

    Returns
    -------
    ndarray, shape (n,), str
    """
    kinds = rng.permutation(np.resize(np.array([0, 0, 0, 0, 0, 1, 2]), n))
    if n >= 3:  # at least one of each kind
        kinds[:3] = [0, 1, 2]
        kinds = rng.permutation(kinds)
    chars = rng.integers(0, 16, (n, 24))
    digits = kinds == 2
    chars[digits] = rng.integers(0, 10, (int(digits.sum()), 24))
    chars[digits & (rng.random(n) < 0.5), 0] = 0  # some all-digit EPCs with a leading 0
    chars[kinds == 1, :4] = 0
    chars[kinds == 0, :4] = [14, 2, 8, 0]  # "E280"
    out = np.ascontiguousarray(_HEX[chars]).view("<U24")[:, 0]
    while True:  # redraw the (astronomically rare) duplicates
        _, first = np.unique(out, return_index=True)
        dup = np.setdiff1d(np.arange(n), first)
        if len(dup) == 0:
            return out.copy()
        fresh = _HEX[rng.integers(0, 16, (len(dup), 20))]
        out[dup] = np.char.add("E280", np.ascontiguousarray(fresh).view("<U20")[:, 0])


def make_labels(n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` library call numbers in catalogue (shelf) order, e.g. ``'QA76.9 .B12 2011'``."""
    cls = np.sort(rng.integers(0, len(_CLASSES), n))
    labels = []
    for c in range(len(_CLASSES)):
        m = int(np.sum(cls == c))
        if m == 0:
            continue
        codes = np.sort(rng.choice(26 * 90, size=m, replace=False))
        for code in codes:
            letter = chr(ord("A") + int(code) // 90)
            digits = 10 + int(code) % 90
            year = int(rng.integers(1985, 2024))
            labels.append(f"{_CLASSES[c]} .{letter}{digits} {year}")
    return np.array(labels)


def misplace(n: int, n_moved: int, lo: int, hi: int,
             rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Move ``n_moved`` of ``n`` books ``lo``..``hi`` positions from their catalogue place.

    Returns
    -------
    physical : ndarray, shape (n,), int
        Catalogue positions in physical order along +x.
    moved : ndarray, shape (n_moved,), int
        Catalogue positions of the moved books. Among the books that were not moved plus
        one moved book, that book's place differs from its catalogue place by lo..hi; the
        books that were not moved keep their catalogue order.
    """
    if n_moved == 0:
        return np.arange(n), np.zeros(0, dtype=int)
    for _ in range(200):
        moved = rng.choice(n, size=n_moved, replace=False)
        phys = list(range(n))
        ok = True
        for b in moved:
            i = phys.index(int(b))
            phys.pop(i)
            k = int(rng.integers(lo, hi + 1))
            sign = 1 if rng.random() < 0.5 else -1
            j = i + sign * k
            if not 0 <= j <= len(phys):
                j = i - sign * k
            if not 0 <= j <= len(phys):
                ok = False
                break
            phys.insert(j, int(b))
        if ok and _displacements_ok(phys, moved, lo, hi):
            return np.array(phys), np.sort(moved)
    raise ValueError(f"could not move {n_moved} of {n} books {lo}-{hi} positions")


def _displacements_ok(phys: list[int], moved: np.ndarray, lo: int, hi: int) -> bool:
    moved_set = {int(b) for b in moved}
    for b in moved_set:
        keep = [c for c in phys if c not in moved_set or c == b]
        cat = sorted(keep)
        d = abs(keep.index(b) - cat.index(b))
        if not lo <= d <= hi:
            return False
    return True


def build_layout(scene: Scene, rng: np.random.Generator) -> Layout:
    """Place the tags of ``scene``: a shelf row per level (or a circular track)."""
    if scene.motion == "turntable":
        xyz, level, position, moved_mask = _track(scene, rng)
    else:
        xyz, level, position, moved_mask = _rows(scene, rng)
    n_shelf = len(xyz)
    shelf = np.array([chr(ord("A") + int(lv)) for lv in level])
    labels = np.empty(n_shelf, dtype=object)
    for lv in np.unique(level):
        m = np.flatnonzero(level == lv)
        lab = make_labels(len(m), rng)
        labels[m[np.argsort(position[m])]] = lab
    n_stray = scene.n_stray_tags
    stray_xyz = _strays(scene, xyz, n_stray, rng)
    epc = make_epcs(n_shelf + n_stray, rng)
    all_xyz = np.vstack([xyz, stray_xyz]) if n_stray else xyz
    coupling = _coupling(scene, all_xyz)
    return Layout(
        xyz_m=all_xyz,
        epc=epc,
        level=np.concatenate([level, np.full(n_stray, -1)]),
        shelf=np.concatenate([shelf, np.full(n_stray, "")]).astype(str),
        position=np.concatenate([position, np.full(n_stray, -1)]),
        label=np.concatenate([labels.astype(str), np.full(n_stray, "")]).astype(str),
        misplaced=np.concatenate([moved_mask, np.zeros(n_stray, dtype=bool)]),
        stray=np.concatenate([np.zeros(n_shelf, dtype=bool), np.ones(n_stray, dtype=bool)]),
        coupling=coupling,
    )


def _rows(scene: Scene, rng: np.random.Generator):
    levels = scene.levels_z_m
    counts = np.full(len(levels), scene.n_tags // len(levels))
    counts[: scene.n_tags % len(levels)] += 1
    moved_per_level = np.zeros(len(levels), dtype=int)
    for k in range(scene.n_misplaced):
        moved_per_level[k % len(levels)] += 1
    xyz, level, position, moved = [], [], [], []
    for lv, (z0, n) in enumerate(zip(levels, counts, strict=True)):
        phys, mv = misplace(int(n), int(moved_per_level[lv]), scene.misplace_min_positions,
                            scene.misplace_max_positions, rng)
        gaps = rng.uniform(scene.spacing_min_m, scene.spacing_max_m, max(int(n) - 1, 0))
        start = scene.path_margin_m + (rng.uniform(0.0, scene.spacing_max_m) if lv else 0.0)
        x_phys = start + np.concatenate([[0.0], np.cumsum(gaps)])
        x = np.empty(n)
        x[phys] = x_phys  # catalogue position -> x
        y = scene.shelf_distance_m + rng.normal(0.0, scene.tag_y_jitter_m, n)
        z = z0 + rng.uniform(-scene.tag_height_jitter_m, scene.tag_height_jitter_m, n)
        xyz.append(np.stack([x, y, z], axis=1))
        level.append(np.full(n, lv))
        position.append(np.arange(n))
        m = np.zeros(n, dtype=bool)
        m[mv] = True
        moved.append(m)
    return (np.vstack(xyz), np.concatenate(level), np.concatenate(position),
            np.concatenate(moved))


def _track(scene: Scene, rng: np.random.Generator):
    """Tags on a circular track (Tagoram §7.1), angles at least ~spacing_min apart."""
    n = scene.n_tags
    r = scene.track_radius_m
    gaps = rng.uniform(scene.spacing_min_m, scene.spacing_max_m, n)
    arc = np.concatenate([[0.0], np.cumsum(gaps[:-1])])
    total = np.sum(gaps)
    if total > 2 * np.pi * r:
        raise ValueError(f"{n} tags {scene.spacing_min_m}-{scene.spacing_max_m} m apart do "
                         f"not fit on a track of radius {r} m")
    ang = rng.uniform(0, 2 * np.pi) + arc / r
    c = np.asarray(scene.track_centre_m)
    z = scene.tag_height_m + rng.uniform(-scene.tag_height_jitter_m,
                                         scene.tag_height_jitter_m, n)
    rr = r + rng.normal(0.0, scene.tag_y_jitter_m, n)
    xyz = np.stack([c[0] + rr * np.cos(ang), c[1] + rr * np.sin(ang), z], axis=1)
    position = np.arange(n)
    return xyz, np.zeros(n, dtype=int), position, np.zeros(n, dtype=bool)


def _strays(scene: Scene, xyz: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Stray tags on a cart just beyond either end of the shelf."""
    if n == 0:
        return np.zeros((0, 3))
    side = rng.choice([-1.0, 1.0], n)
    x_lo, x_hi = xyz[:, 0].min(), xyz[:, 0].max()
    x = np.where(side < 0, x_lo - rng.uniform(0.3, 0.8, n), x_hi + rng.uniform(0.3, 0.8, n))
    y = scene.shelf_distance_m - rng.uniform(0.0, 0.4, n)
    z = rng.uniform(0.2, 0.9, n)
    return np.stack([x, y, z], axis=1)


def _coupling(scene: Scene, xyz: np.ndarray) -> np.ndarray:
    n = len(xyz)
    if not scene.shadowing or n < 2 or scene.shadow_distance_m <= 0:
        return np.zeros(n)
    order = np.argsort(xyz[:, 0], kind="stable")
    xs = xyz[order]
    nearest = np.full(n, np.inf)
    # neighbours within a few places along x are enough (tags sorted by x)
    for k in range(1, min(8, n)):
        d = np.linalg.norm(xs[k:] - xs[:-k], axis=1)
        nearest[k:] = np.minimum(nearest[k:], d)
        nearest[:-k] = np.minimum(nearest[:-k], d)
    out = np.empty(n)
    out[order] = np.clip(1.0 - nearest / scene.shadow_distance_m, 0.0, 1.0)
    return out

"""STPP's Y ordering: V-zone profile comparison against a pivot (§3.2.1–3.2.2).

The farther a tag is from the antenna's path, the lower its radial velocity and the
shallower its V-zone (Fig. 10). Each tag's V-zone is cut into ``k`` equal segments and
represented by their mean phases ``S(P) = {s_P,1 … s_P,k}``; two tags are compared by

``O(P, Q) = Σ_i ⌈(s_P,i − s_Q,i) / s_P,i⌉``  and  ``G(P, Q) = Σ_i |s_P,i − s_Q,i|``.

Readings chosen where the extracted text is garbled or cannot hold as printed:

* **what s is.** The paper compares raw phase means, which is only meaningful when every
  tag has the same offset μ (eq. 1). Offsets differ per tag (uniform on [0, 2π) in
  practice), so ``s_P,i`` here is the mean *rise above the fitted bottom* of the unwrapped
  V-zone, which is offset-free. With that reading a slower phase change (a farther tag)
  gives *smaller* ``s`` (the paper's sentence has the sign the other way round for its raw
  phases).
* **O.** ``⌈(s_P,i − s_Q,i)/s_P,i⌉`` is 1 when ``s_P,i > s_Q,i`` (both positive) and ≤ 0
  otherwise; the text says O "will be close to k" or "close to 0", so the ceiling is read
  as the indicator ``1[·]`` of one tag's segment being above the other's. We count the
  segments where P rises *less* than Q: O ≈ k means P changes more slowly, i.e. P is
  farther than Q.
* **segments.** "Split each profile into equal number of segments": the V-zones are cut on
  a common window ``[x* − L, x* + L]`` around each tag's bottom, in path coordinate (time ×
  speed when nothing moves), so that segment ``i`` of every tag covers the same stretch of
  the antenna's path. Segments with no reads are skipped and O, G are rescaled to ``k``.
* **pivot.** §3.2.2 picks the pivot at random; we pick the tag with the most reads in its
  window (deterministic, and the best measured profile). Every other tag Q is placed at
  ``−G(P, Q)`` (nearer than the pivot) when ``O(P, Q) > n/2``, else ``+G(P, Q)``: M − 1
  comparisons, and G gives the relative distance as the paper says.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tagorder.localize.stpp.profile import Profile


def coarse_rise(profile: Profile, centre: float, half: float, k: int, *,
                scale: float | None = None) -> tuple[np.ndarray, int]:
    """Mean rise above the bottom in ``k`` equal segments of ``[centre − half,
    centre + half]`` along the path (``time_s · scale`` when ``scale`` is given).

    Returns the ``k`` means (NaN where a segment has no read) and the number of reads.
    """
    s = profile.path_m if scale is None else profile.time_s * scale
    m = np.flatnonzero(np.abs(s - centre) <= half)
    out = np.full(k, np.nan)
    if len(m) < 5:
        return out, len(m)
    ss = s[m] - centre
    order = np.argsort(ss, kind="stable")
    m, ss = m[order], ss[order]
    tt = np.argsort(profile.time_s[m], kind="stable")  # unwrap in time order
    u = np.empty(len(m))
    u[tt] = np.unwrap(profile.phase_rad[m][tt])
    A = np.stack((ss * ss, ss, np.ones_like(ss)), axis=1)
    coef, *_ = np.linalg.lstsq(A, u, rcond=None)
    a, b, c = coef
    bottom = c - b * b / (4 * a) if a > 0 else float(np.min(u))
    rise = u - bottom
    edges = np.linspace(-half, half, k + 1)
    seg = np.clip(np.searchsorted(edges, ss, side="right") - 1, 0, k - 1)
    cnt = np.bincount(seg, minlength=k)
    tot = np.bincount(seg, weights=rise, minlength=k)
    ok = cnt > 0
    out[ok] = tot[ok] / cnt[ok]
    return out, len(m)


def compare(sp: np.ndarray, sq: np.ndarray) -> tuple[float, float, int]:
    """``O(P, Q)`` (segments where P rises less than Q) and ``G(P, Q)`` over the segments
    both have, both rescaled to ``k`` segments, and how many segments that was."""
    ok = np.isfinite(sp) & np.isfinite(sq)
    n = int(ok.sum())
    if n == 0:
        return float("nan"), float("nan"), 0
    k = len(sp)
    o = float(np.sum(sp[ok] < sq[ok])) * k / n
    g = float(np.sum(np.abs(sp[ok] - sq[ok]))) * k / n
    return o, g, n


def y_order(
    profiles: dict[str, list[Profile]],
    nadirs: dict[str, dict[int, dict[str, float]]],
    refs: dict[int, Any],
    *,
    segments: int,
    moving: bool,
) -> dict[str, tuple[int, float]]:
    """Y rank (0 = nearest the antenna's path) and key (signed G to the pivot) per tag.

    Uses one antenna, the one with the most reads: distances to different antennas' paths
    are not comparable.
    """
    count: dict[int, int] = {}
    for plist in profiles.values():
        for p in plist:
            count[p.antenna] = count.get(p.antenna, 0) + len(p)
    if not count:
        return {}
    ant = max(count, key=lambda a: count[a])
    ref = refs[ant]
    half = float(ref.half_path_m)
    scale = None if moving else float(ref.speed_m_s)
    coarse: dict[str, tuple[np.ndarray, int]] = {}
    for epc, plist in profiles.items():
        r = nadirs.get(epc, {}).get(ant)
        prof = next((p for p in plist if p.antenna == ant), None)
        if r is None or prof is None:
            continue
        centre = r["path_m"] if moving else r["time_s"] * float(ref.speed_m_s)
        s, n = coarse_rise(prof, centre, half, segments, scale=scale)
        if np.isfinite(s).sum() >= 2:
            coarse[epc] = (s, n)
    if not coarse:
        return {}
    pivot = max(coarse, key=lambda e: (np.isfinite(coarse[e][0]).sum(), coarse[e][1], e))
    sp = coarse[pivot][0]
    keys: dict[str, float] = {pivot: 0.0}
    for epc, (sq, _) in coarse.items():
        if epc == pivot:
            continue
        o, g, n = compare(sp, sq)
        if n == 0:
            continue
        half_k = segments / 2.0
        if o > half_k:
            sign = -1.0  # P rises less: P is farther, Q nearer
        elif o < half_k:
            sign = 1.0
        else:
            ok = np.isfinite(sp) & np.isfinite(sq)
            sign = 1.0 if float(np.sum(sp[ok] - sq[ok])) >= 0 else -1.0
        keys[epc] = sign * g
    ordered = sorted(keys, key=lambda e: (keys[e], e))
    return {e: (i, float(keys[e])) for i, e in enumerate(ordered)}

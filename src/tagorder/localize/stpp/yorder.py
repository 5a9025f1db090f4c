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

import numba as nb
import numpy as np

from tagorder.localize.stpp.profile import Profile, quadfit, unwrap_nb


@nb.njit(cache=True)
def _coarse_rise_nb(s: np.ndarray, th: np.ndarray, centre: float, half: float, k: int):
    n = s.shape[0]
    idx = np.empty(n, dtype=np.int64)
    m = 0
    for i in range(n):  # time order
        if abs(s[i] - centre) <= half:
            idx[m] = i
            m += 1
    out = np.full(k, np.nan)
    if m < 5:
        return out, m
    ss = np.empty(m)
    ph = np.empty(m)
    for j in range(m):
        ss[j] = s[idx[j]] - centre
        ph[j] = th[idx[j]]
    u = unwrap_nb(ph)
    a, b, c, _ = quadfit(ss, u)
    if a > 0:
        bottom = c - b * b / (4 * a)
    else:
        bottom = u.min()
    tot = np.zeros(k)
    cnt = np.zeros(k)
    width = 2.0 * half / k
    for j in range(m):
        g = int((ss[j] + half) / width)
        if g < 0:
            g = 0
        if g > k - 1:
            g = k - 1
        tot[g] += u[j] - bottom
        cnt[g] += 1.0
    for g in range(k):
        if cnt[g] > 0:
            out[g] = tot[g] / cnt[g]
    return out, m


def coarse_rise(profile: Profile, centre: float, half: float, k: int, *,
                scale: float | None = None) -> tuple[np.ndarray, int]:
    """Mean rise above the bottom in ``k`` equal segments of ``[centre − half,
    centre + half]`` along the path (``time_s · scale`` when ``scale`` is given).

    The reads in the window are unwrapped in time order and a quadratic in path coordinate
    gives the bottom value the rise is measured from. Returns the ``k`` means (NaN where a
    segment has no read) and the number of reads in the window.
    """
    s = profile.path_m if scale is None else profile.time_s * scale
    out, m = _coarse_rise_nb(np.ascontiguousarray(s, dtype=np.float64),
                             np.ascontiguousarray(profile.phase_rad, dtype=np.float64),
                             float(centre), float(half), int(k))
    return out, int(m)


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

"""Baggage order at a TrackPoint (Tagoram §8, STPP §5.2's baggage case): the order in
which tags on a belt pass, and their spacing, from their trajectories on a linear track.

On a linear track every tag moves with the same velocity V, so the along-belt coordinate
s = f(t)·V̂ at one common time orders them; the tag furthest along V̂ passes first.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tagorder.errors import TagorderError
from tagorder.track.known import Tracks


@dataclass(frozen=True)
class PassOrder:
    """Tags in the order they pass the TrackPoint.

    Attributes
    ----------
    epc : ndarray, shape (n,)
        First to pass first.
    along_m : ndarray, shape (n,)
        Along-belt coordinate (along V̂) at ``time_s``, metres, decreasing.
    spacing_m : ndarray, shape (n − 1,)
        Gap along the belt between consecutive tags, metres.
    time_s : float
        The common time (the first tag's first read).
    """

    epc: np.ndarray
    along_m: np.ndarray
    spacing_m: np.ndarray
    time_s: float


def pass_order(tracks: Tracks) -> PassOrder:
    """The pass order of a linear-track result (:func:`tagorder.track.track_known`).

    Raises
    ------
    TagorderError
        The tracks are not on a linear track, or there are none.
    """
    if tracks.track.get("kind") != "linear":
        raise TagorderError(f"pass order needs a linear track, got {tracks.track.get('kind')!r}")
    if not tracks.tags:
        raise TagorderError("no tracked tags")
    v = np.asarray(tracks.track["velocity_m_s"], dtype=np.float64)
    u = v / np.linalg.norm(v)
    t_ref = min(t.t0_s for t in tracks.tags)
    # positions at t_ref from each start: f(t_ref) = f(t0) + V (t_ref − t0)
    s = np.array([float((t.start_m + v * (t_ref - t.t0_s)) @ u) for t in tracks.tags])
    order = np.argsort(-s, kind="stable")
    epc = np.array([tracks.tags[i].epc for i in order])
    along = s[order]
    return PassOrder(epc=epc, along_m=along, spacing_m=-np.diff(along), time_s=t_ref)

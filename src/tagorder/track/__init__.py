"""Tracking moving tags (Tagoram): known tracks (§4), unknown tracks (§5).

- :mod:`~tagorder.track.tracks`: track functions and their virtual antennas (eq. 4, 6);
- :mod:`~tagorder.track.known`: initial position by a hologram, trajectory by the track;
- :mod:`~tagorder.track.unknown`: radial speeds, Gauss–Newton velocities, chain, DAH
  selection (eq. 12–16) and tagorder's Kalman/RTS smoother;
- :mod:`~tagorder.track.tracksio`: the ``tagorder-tracks/1`` format and a plot;
- :mod:`~tagorder.track.order`: baggage order at a TrackPoint.
"""

_EXPORTS = {"TagTrack": "known", "Tracks": "known", "track_known": "known",
            "CircularTrack": "tracks", "LinearTrack": "tracks", "make_track": "tracks"}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    """Import the submodules on first use, so that ``import tagorder.track`` (which the
    CLI does to register ``tagorder track``) costs nothing on other commands' path."""
    if name in _EXPORTS:
        import importlib

        return getattr(importlib.import_module(f"tagorder.track.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'tagorder.track' has no attribute {name!r}")

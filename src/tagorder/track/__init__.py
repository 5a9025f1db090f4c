"""Tracking moving tags (Tagoram): known tracks (§4), unknown tracks (§5).

- :mod:`~tagorder.track.tracks`: track functions and their virtual antennas (eq. 4, 6);
- :mod:`~tagorder.track.known`: initial position by a hologram, trajectory by the track;
- :mod:`~tagorder.track.unknown`: radial speeds, Gauss–Newton velocities, chain, DAH
  selection (eq. 12–16) and tagorder's Kalman/RTS smoother;
- :mod:`~tagorder.track.tracksio`: the ``tagorder-tracks/1`` format and a plot;
- :mod:`~tagorder.track.order`: baggage order at a TrackPoint.
"""

from tagorder.track.known import TagTrack, Tracks, track_known
from tagorder.track.tracks import CircularTrack, LinearTrack, make_track

__all__ = ["CircularTrack", "LinearTrack", "TagTrack", "Tracks", "make_track",
           "track_known"]

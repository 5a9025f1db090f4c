"""STPP (Shangguan et al., NSDI 2015): relative tag ordering by phase profiling.

See :mod:`tagorder.localize.stpp.core` for the method and the paper's equations.
"""

from tagorder.localize.stpp.channels import channel_offsets, pi_flip_fraction, stitch_channels
from tagorder.localize.stpp.core import STPP, Reference, VZone, build_reference, detect_vzone
from tagorder.localize.stpp.profile import Profile, fit_nadir, phase_profiles
from tagorder.localize.stpp.yorder import coarse_rise, compare, y_order

__all__ = ["STPP", "Profile", "Reference", "VZone", "build_reference", "channel_offsets",
           "coarse_rise", "compare", "detect_vzone", "fit_nadir", "phase_profiles",
           "pi_flip_fraction", "stitch_channels", "y_order"]

"""The one shared hologram engine: grids, steering phases, compiled kernels, peak search.

Every hologram method (Tagoram NH/AH/DAH, MobiTagbot, tagorder's default) builds a
:class:`~tagorder.localize.hologram.engine.Problem` and asks the engine for images over a
:class:`~tagorder.localize.hologram.grid.Grid`.
"""

from tagorder.localize.hologram.engine import Combine, Problem, image, image_reference
from tagorder.localize.hologram.grid import Grid
from tagorder.localize.hologram.peak import Peak, find_peak, search

__all__ = ["Combine", "Grid", "Peak", "Problem", "find_peak", "image", "image_reference",
           "search"]

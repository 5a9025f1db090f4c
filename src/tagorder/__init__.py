"""tagorder: the spatial order of RFID-tagged items from UHF phase readings.

The package implements MobiTagbot, STPP and Tagoram as named, comparable methods
(see :mod:`tagorder.localize`) and a default method of its own.
"""

__version__ = "0.1.0"

C_M_S = 299_792_458.0
"""Speed of light in vacuum, m/s."""

DEFAULT_METHOD = "default"
"""The registry name of tagorder's own method, used wherever none is named."""

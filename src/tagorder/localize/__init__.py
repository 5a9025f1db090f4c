"""Localizers: one module per method, one small shared interface, one registry.

``get_method(name, **options)`` builds a method by name; the CLI, the service and the
benchmarks never name a class.
"""

from tagorder.localize.base import Context, Localizer, NotLocatable
from tagorder.localize.registry import available_methods, get_method, method_class

__all__ = ["Context", "Localizer", "NotLocatable", "available_methods", "get_method",
           "method_class"]

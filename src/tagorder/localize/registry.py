"""Method registry: name -> class, imported lazily so a method's heavy dependencies load
only when it is used."""

from __future__ import annotations

import importlib
import importlib.util
from typing import Any

from tagorder.localize.base import Localizer

_METHODS: dict[str, str] = {
    # name: "module:Class"
    "default": "tagorder.localize.default:DefaultLocalizer",
    "tagorder-grouped": "tagorder.localize.grouped:GroupedLocalizer",
    "mobitagbot-mf": "tagorder.localize.mobitagbot:MobiTagbotMF",
    "mobitagbot": "tagorder.localize.mobitagbot:MobiTagbot",
    "tagoram-nh": "tagorder.localize.tagoram:TagoramNH",
    "tagoram-ah": "tagorder.localize.tagoram:TagoramAH",
    "tagoram-dah": "tagorder.localize.tagoram:TagoramDAH",
    "adarf-l1": "tagorder.localize.adarf:AdaRFL1",
    "adarf-l2": "tagorder.localize.adarf:AdaRFL2",
    "stpp": "tagorder.localize.stpp:STPP",
    "grssi": "tagorder.localize.rssi:GRSSI",
    "otrack": "tagorder.localize.rssi:OTrack",
}


def _importable(spec: str) -> bool:
    mod = spec.split(":")[0]
    return importlib.util.find_spec(mod) is not None


def available_methods() -> list[str]:
    """Names of the methods whose modules are present."""
    return [name for name, spec in _METHODS.items() if _importable(spec)]


def method_class(name: str) -> type[Localizer]:
    """The class registered under ``name``."""
    key = name.lower()
    if key not in _METHODS or not _importable(_METHODS[key]):
        raise KeyError(f"unknown method {name!r}; available: {', '.join(available_methods())}")
    mod_name, cls_name = _METHODS[key].split(":")
    cls = getattr(importlib.import_module(mod_name), cls_name)
    return cls


def get_method(name: str, **options: Any) -> Localizer:
    """Build the method ``name`` with keyword ``options``."""
    return method_class(name)(**options)

"""What a localizer returns and what ``tagorder locate`` writes (``tagorder-result/1``)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

RESULT_FORMAT = "tagorder-result/1"


@dataclass
class TagEstimate:
    """One tag's estimate.

    Attributes
    ----------
    epc : str
    x_m, y_m, z_m : float or None
        Position in the survey frame; None for methods that only order (STPP).
    order_key : float
        The value the tag is ranked by along +x (``x_m`` for locating methods, e.g.
        the path coordinate of the V-zone nadir for STPP).
    confidence : float
        In [0, 1]: how sure the method is of this tag's place.
    rank : int or None
        0-based place along +x, filled by :mod:`tagorder.order`.
    info : dict
        Method-specific diagnostics (not written unless JSON-serialisable).
    """

    epc: str
    x_m: float | None
    y_m: float | None
    z_m: float | None
    order_key: float
    confidence: float = 1.0
    rank: int | None = None
    info: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        def num(v: float | None) -> float | None:
            if v is None or not math.isfinite(v):
                return None
            return round(float(v), 6)

        return {
            "epc": self.epc,
            "x_m": num(self.x_m),
            "y_m": num(self.y_m),
            "z_m": num(self.z_m),
            "rank": self.rank,
            "confidence": round(float(self.confidence), 4),
        }


@dataclass
class Misplacement:
    """A book a clerk must move: where it is and where the catalogue says it belongs.

    Attributes
    ----------
    epc : str
    label : str
        The catalogue's label (title, call number).
    found_rank : int
        Its measured 0-based place along the shelf.
    found_x_m : float or None
        Its measured position along the shelf.
    found_between : (str or None, str or None)
        The EPCs of the books it stands between (left, right) as measured.
    expected_position : int
        Its catalogue position.
    belongs_between : (str or None, str or None)
        The catalogue neighbours it must go between (left, right).
    probability : float or None
        P(it is really out of place) where the method gives calibrated σ's.
    """

    epc: str
    label: str
    found_rank: int
    found_x_m: float | None
    found_between: tuple[str | None, str | None]
    expected_position: int
    belongs_between: tuple[str | None, str | None]
    probability: float | None = None

    def to_json(self) -> dict[str, Any]:
        return {
            "epc": self.epc,
            "label": self.label,
            "found_rank": self.found_rank,
            "found_x_m": None if self.found_x_m is None else round(float(self.found_x_m), 4),
            "found_between": list(self.found_between),
            "expected_position": self.expected_position,
            "belongs_between": list(self.belongs_between),
            **({} if self.probability is None
               else {"p_out_of_place": round(float(self.probability), 4)}),
        }


@dataclass
class Result:
    """A method's answer for a whole survey."""

    method: str
    tags: list[TagEstimate]
    misplaced: list[str] | None = None
    misplacements: list[Misplacement] = field(default_factory=list)
    unplaced: list[str] = field(default_factory=list)
    """EPCs the method could not place (e.g. too few reads), with the reason in ``notes``."""
    notes: dict[str, str] = field(default_factory=dict)
    uncertain: list[str] = field(default_factory=list)
    """Catalogue diff: items out of order but not surely out of place (the reason in
    ``uncertain_reason``)."""
    uncertain_reason: dict[str, str] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)
    """Catalogue items the survey did not place."""
    ignored: list[str] = field(default_factory=list)
    """EPCs read but unknown to the catalogue (stray tags), left out."""

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "format": RESULT_FORMAT,
            "method": self.method,
            "tags": [t.to_json() for t in sorted(self.tags, key=lambda t: t.rank or 0)],
        }
        if self.misplaced is not None:
            out["misplaced"] = list(self.misplaced)
            out["misplaced_detail"] = [m.to_json() for m in self.misplacements]
        if self.unplaced:
            out["unplaced"] = [{"epc": e, "reason": self.notes.get(e, "")} for e in self.unplaced]
        for key in ("uncertain", "missing", "ignored"):
            if getattr(self, key):
                out[key] = list(getattr(self, key))
        if self.uncertain_reason:
            out["uncertain_detail"] = [{"epc": e, "reason": self.uncertain_reason.get(e, "")}
                                       for e in self.uncertain]
        return out

    def by_epc(self) -> dict[str, TagEstimate]:
        return {t.epc: t for t in self.tags}

"""Survey metadata, poses, catalogue and truth (survey-format.md, ``tagorder-survey/1``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tagorder.model.reads import Reads

SURVEY_FORMAT = "tagorder-survey/1"


@dataclass(frozen=True)
class Antenna:
    """One reader antenna port on the robot.

    Attributes
    ----------
    offset_m : ndarray, shape (3,)
        Phase centre in the body frame (x forward, y left, z up), metres.
    boresight : ndarray, shape (3,)
        Unit vector in the body frame.
    """

    offset_m: np.ndarray
    boresight: np.ndarray


@dataclass(frozen=True)
class SpeedCalibration:
    """MobiTagbot §5.2: commanded ``commanded_m_s`` for ``duration_s``, really moved
    ``measured_distance_m``."""

    commanded_m_s: float
    duration_s: float
    measured_distance_m: float

    @property
    def scale(self) -> float:
        """Factor applied to odometry displacements: measured / (commanded · duration)."""
        return self.measured_distance_m / (self.commanded_m_s * self.duration_s)


@dataclass(frozen=True)
class SearchRegion:
    """Where tags can be: ``(lo, hi)`` per axis in metres; lo == hi means known."""

    x_m: tuple[float, float] | None = None
    y_m: tuple[float, float] | None = None
    z_m: tuple[float, float] | None = None


@dataclass
class Survey:
    """The contents of ``survey.json``.

    Unknown keys are kept in ``extra`` and written back unchanged.
    """

    antennas: dict[int, Antenna]
    frequencies_hz: np.ndarray | None = None
    speed_calibration: SpeedCalibration | None = None
    search_region: SearchRegion | None = None
    shelf_y_m: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class Poses:
    """The robot base's odometry, arrays of shape (n_poses,), sorted by time."""

    time_s: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    z_m: np.ndarray
    heading_rad: np.ndarray

    def __len__(self) -> int:
        return len(self.time_s)

    @classmethod
    def still(cls, x_m: float = 0.0, y_m: float = 0.0, z_m: float = 0.0,
              heading_rad: float = 0.0) -> Poses:
        """A single pose: nothing moves."""
        return cls(*(np.array([v], dtype=np.float64)
                     for v in (0.0, x_m, y_m, z_m, heading_rad)))


@dataclass(frozen=True, eq=False)
class Catalog:
    """``catalog.csv``: the order the catalogue expects, per shelf."""

    epc: np.ndarray
    shelf: np.ndarray
    position: np.ndarray
    label: np.ndarray

    def __len__(self) -> int:
        return len(self.epc)

    def expected_order(self, shelf: str | None = None) -> list[str]:
        """EPCs of one shelf (the first if None) in catalogue order."""
        if shelf is None:
            shelves = self.shelves()
            if not shelves:
                return []
            shelf = shelves[0]
        m = self.shelf == shelf
        order = np.argsort(self.position[m], kind="stable")
        return [str(e) for e in self.epc[m][order]]

    def shelves(self) -> list[str]:
        """The shelves, in the order they first appear."""
        return list(dict.fromkeys(str(s) for s in self.shelf.tolist()))

    def label_of(self) -> dict[str, str]:
        return {str(e): str(lbl) for e, lbl in zip(self.epc, self.label, strict=True)}


@dataclass(frozen=True, eq=False)
class Truth:
    """``truth.json`` (evaluation only; no localizer may read it)."""

    epc: np.ndarray
    xyz_m: np.ndarray
    rank: np.ndarray
    misplaced: list[str]

    def position_of(self) -> dict[str, np.ndarray]:
        return {str(e): p for e, p in zip(self.epc, self.xyz_m, strict=True)}

    def rank_of(self) -> dict[str, int]:
        return {str(e): int(r) for e, r in zip(self.epc, self.rank, strict=True)}


@dataclass
class Bundle:
    """A survey bundle in memory (a directory on disk)."""

    survey: Survey
    reads: Reads
    poses: Poses
    catalog: Catalog | None = None
    truth: Truth | None = None
    path: Path | None = None
    notes: list[str] = field(default_factory=list)
    """Recoveries applied while loading (e.g. duplicate rows dropped), for the user to see."""

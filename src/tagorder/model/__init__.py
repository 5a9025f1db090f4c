"""Plain data: columnar reads, poses, survey metadata, catalogue, truth, results."""

from tagorder.model.reads import Reads, TagReads
from tagorder.model.result import Misplacement, Result, TagEstimate
from tagorder.model.survey import (
    Antenna,
    Bundle,
    Catalog,
    Poses,
    SearchRegion,
    SpeedCalibration,
    Survey,
    Truth,
)

__all__ = [
    "Antenna",
    "Bundle",
    "Catalog",
    "Misplacement",
    "Poses",
    "Reads",
    "Result",
    "SearchRegion",
    "SpeedCalibration",
    "Survey",
    "TagEstimate",
    "TagReads",
    "Truth",
]

"""Ranks along +x and the catalogue diff (misplaced items)."""

from tagorder.order.misplaced import MisplacedReport, find_misplaced, misplaced_report
from tagorder.order.rank import assign_ranks

__all__ = ["MisplacedReport", "assign_ranks", "find_misplaced", "misplaced_report"]

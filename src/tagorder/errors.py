"""Errors that name where bad input is."""

from __future__ import annotations


class TagorderError(Exception):
    """Base class of every error tagorder raises on purpose."""


class BundleError(TagorderError, ValueError):
    """A survey bundle (or an imported file) that cannot be read as it is.

    Parameters
    ----------
    message : str
        What is wrong.
    file : str, optional
        The file at fault.
    row : int, optional
        1-based line number in the file (the header is line 1 of a CSV).
    column : str, optional
        The column (or JSON key) at fault.
    """

    def __init__(
        self,
        message: str,
        *,
        file: str | None = None,
        row: int | None = None,
        column: str | None = None,
    ) -> None:
        self.message = message
        self.file = file
        self.row = row
        self.column = column
        where = []
        if file is not None:
            where.append(str(file))
        if row is not None:
            where.append(f"row {row}")
        if column is not None:
            where.append(f"column '{column}'")
        prefix = (", ".join(where) + ": ") if where else ""
        super().__init__(prefix + message)

"""JSON helpers for error messages: where (which line) a value of a JSON document starts.

Python's :mod:`json` reports the line of a *syntax* error but not where a valid value
sits. These helpers are only used on error paths, to name the line of a bad value.
"""

from __future__ import annotations

import bisect
import json
import re
from pathlib import Path
from typing import Any

from tagorder.errors import BundleError

JsonPath = tuple[str | int, ...]

_WS = " \t\r\n"


class _Locator:
    """A small recursive-descent walk over a *valid* JSON text recording value lines."""

    def __init__(self, text: str) -> None:
        self.s = text
        self.i = 0
        self.newlines = [m.start() for m in re.finditer("\n", text)]
        self.lines: dict[JsonPath, int] = {}

    def line(self, i: int) -> int:
        return bisect.bisect_left(self.newlines, i) + 1

    def ws(self) -> None:
        s, n = self.s, len(self.s)
        while self.i < n and s[self.i] in _WS:
            self.i += 1

    def value(self, path: JsonPath) -> None:
        self.ws()
        self.lines[path] = self.line(self.i)
        c = self.s[self.i]
        if c == "{":
            self.i += 1
            self.ws()
            if self.s[self.i] == "}":
                self.i += 1
                return
            while True:
                self.ws()
                key_line = self.line(self.i)
                key, self.i = json.decoder.scanstring(self.s, self.i + 1)
                self.ws()
                self.i += 1  # ':'
                self.value((*path, key))
                self.lines[(*path, key)] = key_line
                self.ws()
                c = self.s[self.i]
                self.i += 1
                if c == "}":
                    return
        elif c == "[":
            self.i += 1
            self.ws()
            if self.s[self.i] == "]":
                self.i += 1
                return
            k = 0
            while True:
                self.value((*path, k))
                k += 1
                self.ws()
                c = self.s[self.i]
                self.i += 1
                if c == "]":
                    return
        elif c == '"':
            _, self.i = json.decoder.scanstring(self.s, self.i + 1)
        else:
            n = len(self.s)
            while self.i < n and self.s[self.i] not in ",]}" + _WS:
                self.i += 1


def value_lines(text: str) -> dict[JsonPath, int]:
    """Map the path of every value in a valid JSON text to its 1-based line.

    Parameters
    ----------
    text : str
        A JSON document that :func:`json.loads` accepts.

    Returns
    -------
    dict
        ``{(): 1, ("antennas",): 3, ("antennas", "1", "offset_m"): 4, ...}``; object
        members map to the line of their key, list items to the line they start on.
    """
    loc = _Locator(text)
    try:
        loc.value(())
    except (IndexError, ValueError):  # pragma: no cover - text was valid JSON
        pass
    return loc.lines


def line_of(text: str, path: JsonPath) -> int:
    """The line of ``path`` in ``text``, or of its nearest enclosing value that exists."""
    lines = value_lines(text)
    p = tuple(path)
    while p and p not in lines:
        p = p[:-1]
    return lines.get(p, 1)


def path_str(path: JsonPath) -> str:
    """``("tags", 3, "rank")`` -> ``"tags[3].rank"``."""
    out = ""
    for part in path:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def load_json(path: Path, *, label: str | None = None) -> tuple[Any, str]:
    """Read and parse a JSON file; syntax errors become :class:`BundleError` with the line.

    Returns
    -------
    (object, text)
        The parsed document and its text (for :func:`line_of` on later errors).
    """
    file = label or str(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise BundleError("file not found", file=file) from None
    except UnicodeDecodeError as e:
        line = path.read_bytes()[: e.start].count(b"\n") + 1
        raise BundleError(f"not UTF-8 text ({e.reason})", file=file, row=line) from None
    if not text.strip():
        raise BundleError("empty file", file=file, row=1)
    try:
        return json.loads(text), text
    except json.JSONDecodeError as e:
        raise BundleError(
            f"malformed JSON: {e.msg} (line {e.lineno}, character {e.colno})",
            file=file, row=e.lineno, column=f"char {e.colno}",
        ) from None


class JsonErrors:
    """Raise :class:`BundleError` for a value of one JSON document, naming its line."""

    def __init__(self, file: str, text: str) -> None:
        self.file = file
        self.text = text

    def __call__(self, message: str, path: JsonPath) -> BundleError:
        return BundleError(message, file=self.file, row=line_of(self.text, path),
                           column=path_str(path) or None)

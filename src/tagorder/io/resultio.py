"""Write and read ``tagorder-result/1`` files (the output of ``tagorder locate``).

Writing uses :meth:`tagorder.model.Result.to_json`; reading returns the plain dict after
checking it (format, tags, unique EPCs and ranks), so consumers (the service, the
benchmarks) can trust its shape. Errors are :class:`~tagorder.errors.BundleError` naming
the file, the line and the JSON key.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from tagorder.io._json import JsonErrors, load_json
from tagorder.model.result import RESULT_FORMAT, Result

__all__ = ["RESULT_FORMAT", "read_result", "result_text", "validate_result", "write_result"]


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def validate_result(obj: Any, *, file: str = "<result>", text: str | None = None) -> dict:
    """Check a ``tagorder-result/1`` document.

    Parameters
    ----------
    obj : Any
        The parsed JSON.
    file : str
        Name used in error messages.
    text : str, optional
        The JSON text, so errors can name the line (else they name line 1).

    Returns
    -------
    dict
        ``obj`` itself.

    Raises
    ------
    BundleError
        Wrong ``format``, missing ``method``/``tags``, a tag without an EPC, a position
        that is neither a number nor null, a rank that is not a non-negative integer, an
        EPC or rank given twice, a malformed ``misplaced`` list.
    """
    if text is None:
        text = json.dumps(obj) if _serialisable(obj) else "{}"
    err = JsonErrors(file, text)
    if not isinstance(obj, dict):
        raise err("a result must be a JSON object", ())
    if obj.get("format") != RESULT_FORMAT:
        got = obj.get("format")
        raise err(f"format is {got!r}, expected \"{RESULT_FORMAT}\"", ("format",))
    if not isinstance(obj.get("method"), str) or not obj["method"]:
        raise err("'method' must be a non-empty string", ("method",))
    tags = obj.get("tags")
    if not isinstance(tags, list):
        raise err("'tags' must be a list", ("tags",))
    seen_epc: dict[str, int] = {}
    seen_rank: dict[int, int] = {}
    for i, t in enumerate(tags):
        if not isinstance(t, dict):
            raise err("each tag must be an object", ("tags", i))
        epc = t.get("epc")
        if not isinstance(epc, str) or not epc:
            raise err(f"'epc' must be a non-empty string, got {epc!r}", ("tags", i, "epc"))
        if epc.upper() in seen_epc:
            raise err(f"EPC {epc} appears twice (also tags[{seen_epc[epc.upper()]}])",
                      ("tags", i, "epc"))
        seen_epc[epc.upper()] = i
        for key in ("x_m", "y_m", "z_m"):
            v = t.get(key)
            if v is not None and not (_is_number(v) and math.isfinite(v)):
                raise err(f"'{key}' must be a number or null, got {v!r}", ("tags", i, key))
        r = t.get("rank")
        if not (isinstance(r, int) and not isinstance(r, bool) and r >= 0):
            raise err(f"'rank' must be a non-negative integer, got {r!r}", ("tags", i, "rank"))
        if r in seen_rank:
            raise err(f"rank {r} appears twice (also tags[{seen_rank[r]}])",
                      ("tags", i, "rank"))
        seen_rank[r] = i
        c = t.get("confidence")
        if c is not None and not (_is_number(c) and 0 <= c <= 1):
            raise err(f"'confidence' must be in [0, 1], got {c!r}", ("tags", i, "confidence"))
    if "misplaced" in obj:
        mis = obj["misplaced"]
        if not isinstance(mis, list):
            raise err("'misplaced' must be a list of EPCs", ("misplaced",))
        seen: set[str] = set()
        for k, e in enumerate(mis):
            if not isinstance(e, str) or not e:
                raise err(f"misplaced EPCs must be strings, got {e!r}", ("misplaced", k))
            if e.upper() in seen:
                raise err(f"EPC {e} is listed twice", ("misplaced", k))
            seen.add(e.upper())
    return obj


def _serialisable(obj: Any) -> bool:
    try:
        json.dumps(obj)
    except (TypeError, ValueError):
        return False
    return True


def read_result(path: str | Path) -> dict[str, Any]:
    """Read and check a result file.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    dict
        The document as plain JSON values.
    """
    p = Path(path)
    obj, text = load_json(p)
    return validate_result(obj, file=str(p), text=text)


def result_text(doc: Mapping[str, Any]) -> str:
    """The JSON text of a result document: the top level indented, each item of a list
    (a tag, an EPC) on a line of its own, as ``survey-format.md`` shows a tag. The same
    document as ``json.dumps(doc, indent=2)``, written ~4 times faster for large surveys
    (one call of json's C encoder per item, not its Python encoder for the whole).

    Raises
    ------
    ValueError
        A NaN or infinite number anywhere (JSON has none).
    """
    one = json.JSONEncoder(allow_nan=False).encode  # one encoder for every item

    def block(v: Any) -> str:
        if isinstance(v, list) and v:
            items = ",\n".join(["    " + one(x) for x in v])
            return "[\n" + items + "\n  ]"
        return json.dumps(v, indent=2, allow_nan=False).replace("\n", "\n  ")

    if not all(isinstance(k, str) for k in doc):  # json's own conversion of such keys
        return json.dumps(doc, indent=2, allow_nan=False) + "\n"
    body = ",\n".join(f"  {json.dumps(k)}: {block(v)}" for k, v in doc.items())
    return "{\n" + body + "\n}\n" if doc else "{}\n"


def write_result(result: Result | Mapping[str, Any], path: str | Path) -> Path:
    """Write a result as ``tagorder-result/1`` JSON.

    The document is checked before anything is written, and written to a temporary file
    renamed into place, so a failure leaves no partial file.

    Parameters
    ----------
    result : Result or mapping
        A :class:`~tagorder.model.Result` (serialised with ``to_json()``) or an already
        serialised document.
    path : str or Path

    Returns
    -------
    Path
    """
    p = Path(path)
    doc = result.to_json() if isinstance(result, Result) else dict(result)
    text = result_text(doc)
    validate_result(doc, file=str(p), text=text)
    tmp = p.with_name(f".{p.name}.tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, p)
    finally:
        if tmp.exists():
            tmp.unlink()
    return p

"""The ``python -m tagorder.bench.<name> [OUT_DIR]`` entries' argument check (the CLI,
``tagorder bench <name>``, is the documented way in)."""

from __future__ import annotations

import sys
from pathlib import Path


def out_dir_or_usage(args: list[str], name: str, flags: str = "") -> Path | int:
    """The results folder from ``args`` (``bench/results`` when none is given), or an exit
    code after printing a usage line: 0 for ``-h``/``--help``, 2 for any other option or
    a second folder (an option is never taken for a folder name)."""
    if any(a.startswith("-") for a in args) or len(args) > 1:
        print(f"usage: python -m tagorder.bench.{name} [OUT_DIR]{flags}  "
              f"(or: tagorder bench {name} --help)", file=sys.stderr)
        return 0 if any(a in ("-h", "--help") for a in args) else 2
    return Path(args[0]) if args else Path("bench/results")

"""What every ``skylane`` command shares: the parser class, the common flags, argparse types
made of :mod:`companion.checks`, and :func:`emit` (human lines, then ``--json``).

The simulator's commands use these too (through :mod:`companion.cli`, which re-exports them).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable, Sequence
from pathlib import Path

from companion import checks
from companion.errors import FieldError, UserError


class Parser(argparse.ArgumentParser):
    """argparse that reports a usage error as one line (and exit 2), like every other error."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UserError(f"{self.prog}: {message}")


def emit(result: dict, as_json: bool, lines: Sequence[str] = ()) -> None:
    """Print human lines, then (with ``--json``) one JSON object as the last line of stdout."""
    for line in lines:
        print(line)
    if as_json:
        print(json.dumps(result, sort_keys=False))


def add_json_flag(p: argparse.ArgumentParser) -> None:
    """The ``--json`` flag every inspecting/benchmarking command has."""
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")


def add_terrain_flag(p: argparse.ArgumentParser, positional: bool = False) -> None:
    """``--terrain PATH`` (or positional PATH) and ``--seed`` for the default city."""
    helptext = "mesh (PLY/OBJ/STL/GLB), OSM (.osm.pbf/.osm) or GeoJSON; default: generated city"
    if positional:
        p.add_argument("terrain", nargs="?", type=Path, default=None, help=helptext)
    else:
        p.add_argument("--terrain", type=Path, default=None, help=helptext)
    p.add_argument("--seed", type=int, default=0, help="seed of the default city (default 0)")


def add_progress_flags(p: argparse.ArgumentParser) -> None:
    """``--progress KIND`` and ``--quiet``: live progress on stderr (see companion.progress)."""
    from companion.progress import KINDS

    p.add_argument("--progress", choices=KINDS, default="auto",
                   help="progress on stderr: live panel on a terminal, plain lines otherwise "
                        "(auto), or plain / jsonl (for a parent process) / none")
    p.add_argument("--quiet", action="store_true", help="no progress (same as --progress none)")


def arg(check: Callable, parse: Callable[[str], object] = float, *bounds) -> Callable:
    """An argparse ``type=`` made of a :mod:`companion.checks` check: the text parsed (``int``
    or ``float``), then ``check(field, value, *bounds)``; a bad value is an
    ``ArgumentTypeError`` with the check's problem (argparse names the flag: exit 2, one
    line)."""

    def convert(text: str):
        try:
            value = parse(text)
        except ValueError:
            what = "an integer" if parse is int else "a number"
            raise argparse.ArgumentTypeError(f"not {what}: {text!r}") from None
        try:
            return check("", value, *bounds)
        except FieldError as exc:
            raise argparse.ArgumentTypeError(exc.problem) from None

    convert.__name__ = getattr(check, "__name__", "value")
    return convert


#: argparse type: an integer >= 1.
positive_int = arg(checks.integer, int, 1)

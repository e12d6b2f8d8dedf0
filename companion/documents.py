"""Bounded reading of the documents users hand us (mission YAML, GeoJSON, QGroundControl plans).

A hostile or broken file must cost a bounded amount of time and memory and end in one line:
the file's size is limited before it is read, its nesting depth while it is parsed, and a YAML
document's size *after its aliases are expanded* before it is built ("billion laughs": nine
levels of ten aliases are a few hundred bytes and a billion values, which validation, or an
error message quoting them, would walk one by one). Values quoted in error text go through
:func:`show`, which never renders more than a few dozen characters of any value.
"""

from __future__ import annotations

import json
import os
import reprlib
from pathlib import Path

import yaml

from companion.errors import UserError

#: Largest document read [bytes] (a 100-vehicle mission is ~20 kB; 100k waypoints ~3 MB).
MAX_BYTES = 64 * 2**20
#: Deepest nesting of lists and mappings accepted (a mission needs 5 levels).
MAX_DEPTH = 64
#: Most values a YAML document may hold once its aliases are expanded.
MAX_NODES = 2_000_000


def read_text(path: str | os.PathLike, max_bytes: int | None = None) -> str:
    """The UTF-8 text of ``path``, refused beyond ``max_bytes`` (default MAX_BYTES).

    Raises UserError ``<path>: ...`` (missing, too large, unreadable, not UTF-8)."""
    p = Path(path)
    try:
        size, limit = p.stat().st_size, MAX_BYTES if max_bytes is None else max_bytes
        if size > limit:
            raise UserError(f"{path}: {size:,} bytes, larger than the {limit:,} bytes such a "
                            "file may be")
        return p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise UserError(f"{path}: no such file") from None
    except UnicodeDecodeError as exc:
        raise UserError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    except OSError as exc:
        raise UserError(f"{path}: cannot be read ({exc.strerror or exc})") from None


def load_yaml(text: str, loader: type[yaml.SafeLoader], source: str) -> object:
    """Parse one YAML document with ``loader`` (a SafeLoader subclass), bounded: nesting
    at most MAX_DEPTH, at most MAX_NODES values with aliases expanded, no alias that
    contains itself. yaml.YAMLError passes through (the caller words it)."""
    parser = loader(text)
    try:
        try:
            node = parser.get_single_node()
        except RecursionError:
            raise UserError(f"{source}: nested too deeply (more than {MAX_DEPTH} levels)"
                            ) from None
        if node is None:
            return None
        _check_graph(node, source)
        return parser.construct_document(node)
    finally:
        parser.dispose()


def _children(node: yaml.Node) -> list[yaml.Node]:
    if isinstance(node, yaml.MappingNode):
        return [n for pair in node.value for n in pair]
    if isinstance(node, yaml.SequenceNode):
        return list(node.value)
    return []


def _check_graph(root: yaml.Node, source: str) -> None:
    """Expanded size and depth of a composed YAML graph (aliases are shared nodes), without
    expanding it: each node is visited once, its size is 1 + its children's."""
    done: dict[int, tuple[int, int]] = {}  # id -> (expanded values, depth)
    open_: set[int] = set()  # nodes on the current path: seeing one again is a cycle
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    while stack:
        node, finished = stack.pop()
        key = id(node)
        if finished:
            kids = [done[id(c)] for c in _children(node)]
            size = 1 + sum(k[0] for k in kids)
            depth = 1 + max((k[1] for k in kids), default=0)
            if depth > MAX_DEPTH:
                raise UserError(f"{source}: nested too deeply (more than {MAX_DEPTH} levels, "
                                f"line {node.start_mark.line + 1})")
            if size > MAX_NODES:
                raise UserError(f"{source}: its aliases expand to more than {MAX_NODES:,} "
                                f"values (line {node.start_mark.line + 1}); write the values out")
            done[key] = (size, depth)
            open_.discard(key)
            continue
        if key in done:
            continue
        if key in open_:
            raise UserError(f"{source}: an alias refers to the value that contains it "
                            f"(line {node.start_mark.line + 1})")
        open_.add(key)
        stack.append((node, True))
        stack.extend((c, False) for c in _children(node) if id(c) not in done)


#: Largest footprint file read [bytes]: a whole city's buildings as GeoJSON.
MAX_FOOTPRINT_BYTES = 2**30


def load_json(path: str | os.PathLike, max_bytes: int | None = None) -> object:
    """Parse a JSON file, bounded as :func:`read_text` and in nesting depth.

    Raises UserError ``<path>: ...``."""
    text = read_text(path, max_bytes)
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise UserError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno} column "
                        f"{exc.colno})") from None
    except RecursionError:
        raise UserError(f"{path}: nested too deeply (more than {MAX_DEPTH} levels)") from None
    if _json_depth(doc) > MAX_DEPTH:
        raise UserError(f"{path}: nested too deeply (more than {MAX_DEPTH} levels)")
    return doc


def _json_depth(doc: object) -> int:
    """Nesting depth of parsed JSON (iterative: JSON has no shared values)."""
    deepest, stack = 0, [(doc, 1)]
    while stack:
        value, depth = stack.pop()
        if isinstance(value, (list, dict)):
            deepest = max(deepest, depth)
            if deepest > MAX_DEPTH:
                return deepest
            stack.extend((v, depth + 1) for v in (value.values() if isinstance(value, dict)
                                                  else value))
    return deepest


def _bounded_repr() -> reprlib.Repr:
    r = reprlib.Repr()  # Python 3.11's takes no keywords
    r.maxlevel, r.maxtuple, r.maxlist, r.maxdict, r.maxset = 2, 4, 4, 4, 4
    r.maxstring = r.maxlong = r.maxother = 40
    return r


_REPR = _bounded_repr()


def show(value: object, limit: int = 60) -> str:
    """A value for an error message: at most ``limit`` characters, whatever its size (large
    and deeply shared values are abbreviated before they are rendered, not after)."""
    text = _REPR.repr(value).replace("\n", " ")
    return text if len(text) <= limit else text[: limit - 3] + "..."

"""Reading a mission file: bounded YAML (no duplicate keys), validation, and one-line error
text naming the file, the field path (``vehicles[2].cruise_speed_mps``) and the problem."""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml
from pydantic import (
    ValidationError,
)
from yaml.constructor import ConstructorError

from companion.documents import load_yaml, read_text, show
from companion.errors import UserError
from companion.vehicles import VehicleClass, load_vehicle_classes

if TYPE_CHECKING:
    pass
from companion.mission.qgc_import import expand_plans
from companion.mission.schema import Defaults, Mission, _check_version

# -- loading and messages -------------------------------------------------------------------------


class _UniqueKeyLoader(yaml.SafeLoader):
    """Safe loader that rejects a mapping key given twice (PyYAML silently keeps the last)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        keys = [self.construct_object(k, deep=deep) for k, _ in node.value]
        for j, (key_node, _) in enumerate(node.value):
            if keys[j] in keys[:j]:
                msg = f"duplicate key {keys[j]!r}"
                raise ConstructorError(None, None, msg, key_node.start_mark)
        return super().construct_mapping(node, deep=deep)


def load_mission(path: str | os.PathLike, classes: dict[str, VehicleClass] | None = None
                 ) -> Mission:  # fmt: skip
    """Read and validate a mission file.

    Parameters
    ----------
    path : path-like
        The YAML mission file.
    classes : dict of str to VehicleClass, optional
        Known vehicle classes; the shipped ``companion/data/vehicles.yaml`` if omitted.

    Raises
    ------
    UserError
        ``<path>: <problem>`` for a missing, unreadable or non-YAML file, else as
        :func:`parse_mission`.
    """
    p = Path(path)
    if not p.is_file():
        raise UserError(f"{path}: no such file")
    text = read_text(p)
    try:
        doc = load_yaml(text, _UniqueKeyLoader, str(path))
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}: " if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise UserError(f"{path}: not valid YAML ({where}{problem})") from None
    return parse_mission(expand_plans(doc, p), str(path), classes)


def parse_mission(doc: object, source: str, classes: dict[str, VehicleClass] | None = None
                  ) -> Mission:  # fmt: skip
    """Validate a parsed mission document (a mapping, as ``yaml.safe_load`` gives it).

    Raises
    ------
    UserError
        ``<source>: <field path>: <problem>`` for the first problem, then ``(+N more errors)``:
        a non-mapping top level, unknown version, unknown or missing field, wrong type, NaN/inf,
        a value out of range, an unknown class, a speed outside the class limits, both or
        neither of goal/waypoints, a coordinate that is not 2 numbers, a duplicate id.
    """
    if not isinstance(doc, dict):
        got = "an empty file" if doc is None else f"a {type(doc).__name__}"
        raise UserError(f"{source}: the top level must be a mapping of fields (got {got})")
    if "version" in doc:  # other messages would be misleading for an unknown version
        try:
            _check_version(doc["version"])
        except ValueError as exc:
            raise UserError(f"{source}: version: {exc}") from None
    known = load_vehicle_classes() if classes is None else classes
    try:
        return Mission.model_validate(doc, context={"classes": known})
    except ValidationError as exc:
        errors = _drop_inherited(exc.errors(), doc)
        n = len(errors) - 1
        more = f" (+{n} more error{'s' if n > 1 else ''})" if n else ""
        raise UserError(f"{source}: {_describe(errors[0])}{more}") from None


def _drop_inherited(errors: list[Any], doc: dict) -> list[Any]:
    """Drop vehicle errors that only repeat an error of the ``defaults`` value they inherited."""
    bad = {e["loc"][1] for e in errors if len(e["loc"]) == 2 and e["loc"][0] == "defaults"}
    raw = doc.get("vehicles") if isinstance(doc.get("vehicles"), list) else []

    def inherited(loc: tuple) -> bool:
        own = raw[loc[1]] if len(loc) == 3 and loc[0] == "vehicles" else None
        return isinstance(own, dict) and loc[2] in bad and loc[2] not in own

    return [e for e in errors if not inherited(tuple(e["loc"]))]


def _path(loc: tuple[str | int, ...]) -> str:
    """``("vehicles", 2, "start")`` -> ``"vehicles[2].start"``."""
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else f".{part}" if out else str(part)
    return out




_PROBLEMS = {
    "finite_number": "must be a finite number", "float_type": "must be a number",
    "int_type": "must be an integer", "string_type": "must be a string",
    "string_too_short": "must not be empty", "too_short": "must not be empty",
    "string_pattern_mismatch": "must be letters, digits, '.', '_' or '-', not starting "
                               "with '.'",
    "model_type": "must be a mapping", "dict_type": "must be a mapping",
    "tuple_type": "must be a list", "list_type": "must be a list",
}  # fmt: skip


_BOUNDS = {"greater_than": (">", "gt"), "greater_than_equal": (">=", "ge"),
           "less_than": ("<", "lt"), "less_than_equal": ("<=", "le")}


def _describe(err: Any) -> str:
    """One pydantic error as ``<field path>: <problem>``, on one line."""
    loc, kind, ctx, got = tuple(err["loc"]), err["type"], err.get("ctx") or {}, err.get("input")
    if kind == "located":
        loc, problem = loc + tuple(ctx["sub_loc"]), ctx["message"]
    elif kind == "value_error":
        problem = str(ctx.get("error", err["msg"]))
    elif kind in _BOUNDS:
        op, key = _BOUNDS[kind]
        problem = f"must be {op} {ctx[key]:g} (got {show(got)})"
    elif kind == "string_too_long":
        problem = f"is too long (at most {ctx['max_length']} characters)"
    elif kind == "missing":
        hint = loc[0] == "vehicles" and loc[-1] in Defaults.model_fields
        problem = "required field missing" + (" (give it here or in defaults)" if hint else "")
    elif kind == "extra_forbidden":
        problem = "unknown field"
    else:
        problem = f"{_PROBLEMS.get(kind, err['msg'])} (got {show(got)})"
    return f"{_path(loc) or '<top level>'}: {problem}".replace("\n", " ")



"""Value checks shared by the configurations and the command line.

Each check takes the ``field`` it checks (its name in the configuration: ``band``,
``avoidance.horizon_s``) and the value, returns the value when it is good and raises
:class:`~companion.errors.FieldError` ``(field, problem)`` when it is not. The configurations'
``__post_init__`` call them, and so do the command line's handlers and argparse types
(``companion.cli.arg``): one wording of each problem wherever a value comes from. Only the CLI
turns a field into the flag the user typed (:func:`companion.errors.flag_message`).

Numbers are real numbers (``bool`` is not one) and finite; integers are integral (not ``bool``).
"""

from __future__ import annotations

import math
from collections.abc import Collection, Iterable
from numbers import Integral, Real

from companion.errors import FieldError


def shown(value: object) -> str:
    """``value`` as a message quotes it: an integer or float plainly (``3``, ``0.5``, ``nan``,
    also for numpy scalars), anything else as its repr (``'fast'``, ``None``)."""
    if isinstance(value, Integral) and not isinstance(value, bool):
        return str(int(value))
    if isinstance(value, Real) and not isinstance(value, bool):
        return repr(float(value))
    return repr(value)


def check(ok: bool, field: str, problem: str) -> None:
    """A relation between fields (or any other condition): FieldError(field, problem) unless
    ``ok``."""
    if not ok:
        raise FieldError(field, problem)


def number(field: str, value):
    """A finite real number."""
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(value):
        raise FieldError(field, f"must be a finite number, got {shown(value)}")
    return value


def _real(value) -> bool:
    return isinstance(value, Real) and not isinstance(value, bool) and math.isfinite(value)


def _unit(unit: str) -> str:
    return f" {unit}" if unit else ""


def positive(field: str, value, unit: str = ""):
    """A finite number > 0 (``unit`` names its unit in the message)."""
    if not (_real(value) and value > 0):
        raise FieldError(field, f"must be > 0{_unit(unit)}, got {shown(value)}")
    return value


def non_negative(field: str, value, unit: str = ""):
    """A finite number >= 0."""
    if not (_real(value) and value >= 0):
        raise FieldError(field, f"must be >= 0{_unit(unit)}, got {shown(value)}")
    return value


def in_range(field: str, value, lo: float, hi: float, unit: str = "", *,
             open_lo: bool = False, open_hi: bool = False):
    """A finite number in [lo, hi] (``open_lo``/``open_hi``: the bound itself excluded,
    written ``(lo`` / ``hi)``)."""
    ok = _real(value) and (lo < value if open_lo else lo <= value) and \
        (value < hi if open_hi else value <= hi)
    if not ok:
        interval = f"{'(' if open_lo else '['}{lo:g}, {hi:g}{')' if open_hi else ']'}"
        raise FieldError(field, f"must be in {interval}{_unit(unit)}, got {shown(value)}")
    return value


def probability(field: str, value):
    """A number in [0, 1]."""
    if not (_real(value) and 0 <= value <= 1):
        raise FieldError(field, f"must be a probability in [0, 1], got {shown(value)}")
    return value


def integer(field: str, value, lo: int | None = None, hi: int | None = None):
    """An integer, at least ``lo`` and at most ``hi`` where given."""
    ok = isinstance(value, Integral) and not isinstance(value, bool) and \
        (lo is None or value >= lo) and (hi is None or value <= hi)
    if not ok:
        bounds = "" if lo is None and hi is None else \
            f" >= {lo}" if hi is None else f" <= {hi}" if lo is None else f" in [{lo}, {hi}]"
        raise FieldError(field, f"must be an integer{bounds}, got {shown(value)}")
    return value


def seed(field: str, value):
    """A random seed: an integer in [0, 2^63) (numpy's generators take any, the databases and
    JSON summaries keep 63 bits)."""
    if not (isinstance(value, Integral) and not isinstance(value, bool) and
            0 <= value < 2**63):
        raise FieldError(field, f"must be an integer in [0, 2^63), got {shown(value)}")
    return value


def one_of(field: str, value, choices: Collection):
    """One of ``choices``."""
    if value not in choices:
        raise FieldError(field, f"must be one of {', '.join(map(repr, choices))}, got "
                                f"{shown(value)}")
    return value


def some_of(field: str, values: Iterable, choices: Collection, *, empty: bool = False):
    """A collection of ``choices`` (at least one unless ``empty``)."""
    values = tuple(values)
    if any(v not in choices for v in values) or not (values or empty):
        raise FieldError(field, f"choose from {', '.join(choices)}; got {list(values)}")
    return values

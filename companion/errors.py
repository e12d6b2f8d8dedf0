"""User-facing errors: bad files, bad fields, bad values.

The CLI turns a :class:`UserError` into one line on stderr and exit code 2; library callers
can catch it like any ``ValueError``.
"""

from __future__ import annotations

import re
from collections.abc import Mapping


class UserError(ValueError):
    """An input problem the user can fix; ``str(err)`` names the file/field and the problem."""


class FieldError(UserError):
    """A bad value of a named setting: ``field`` is its name in the configuration (``band``,
    ``min_separation``), ``problem`` what is wrong; ``str(err)`` is "field: problem". Library
    code names the field; only the CLI turns it into the flag the user typed
    (:func:`flag_message`), so the same error reads right however the code was called."""

    def __init__(self, field: str, problem: str) -> None:
        self.field, self.problem = field, problem
        super().__init__(f"{field}: {problem}")


def flag_message(err: UserError, flags: Mapping[str, str] | None = None) -> str:
    """The one line the CLI prints for ``err``: a :class:`FieldError` names its flag, the one
    ``flags`` maps its field to (a configuration field a flag sets under another name:
    ``avoidance.threads`` → ``threads``), else the field itself when it is a plain name
    (``min_separation`` → ``--min-separation``). A field no flag sets, a configuration path
    (``avoidance.horizon_s``) or a parameter (``SIM_WIND_SPD``), is printed as it is."""
    if isinstance(err, FieldError):
        name = (flags or {}).get(err.field, err.field)
        if re.fullmatch(r"[a-z][a-z0-9_]*", name):
            return f"--{name.replace('_', '-')}: {err.problem}"
    return str(err)

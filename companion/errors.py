"""User-facing errors: bad files, bad fields, bad values.

The CLI turns a :class:`UserError` into one line on stderr and exit code 2; library callers
can catch it like any ``ValueError``.
"""

from __future__ import annotations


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


def flag_message(err: UserError) -> str:
    """The one line the CLI prints for ``err``: a :class:`FieldError` names its flag
    (``min_separation`` → ``--min-separation``)."""
    if isinstance(err, FieldError):
        return f"--{err.field.replace('_', '-')}: {err.problem}"
    return str(err)

"""User-facing errors: bad files, bad fields, bad values.

The CLI turns a :class:`UserError` into one line on stderr and exit code 2; library callers
can catch it like any ``ValueError``.
"""

from __future__ import annotations


class UserError(ValueError):
    """An input problem the user can fix; ``str(err)`` names the file/field and the problem."""

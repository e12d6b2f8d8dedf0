"""Output files are written atomically: to a temporary file beside the target, then renamed."""

from __future__ import annotations

import os


def publish(tmp: str | os.PathLike, final: str | os.PathLike) -> None:
    """Give the finished temporary file the permissions a plain ``open()`` would (mkstemp
    makes it 0600) and rename it over ``final`` in one step."""
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(tmp, 0o666 & ~mask)
    os.replace(tmp, final)


class ClosedOnExit:
    """``with``: ``close()`` on success, ``abort()`` (no output left) on an exception; for
    writers whose output appears whole or not at all."""

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

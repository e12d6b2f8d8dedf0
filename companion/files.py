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

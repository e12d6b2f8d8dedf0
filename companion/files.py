"""Output files are written atomically: to a temporary file beside the target, then renamed
(:func:`atomic_path`, the one way every output of the project is written)."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path


def publish(tmp: str | os.PathLike, final: str | os.PathLike) -> None:
    """Give the finished temporary file the permissions a plain ``open()`` would (mkstemp
    makes it 0600) and rename it over ``final`` in one step."""
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(tmp, 0o666 & ~mask)
    os.replace(tmp, final)


@contextlib.contextmanager
def atomic_path(final: str | os.PathLike, suffix: str = ".tmp") -> Iterator[Path]:
    """``with atomic_path(p) as tmp:`` write ``tmp`` (a new empty file beside ``p``, named
    ``.<name>.<random><suffix>``; give the suffix a writer needs, e.g. ".png" for matplotlib);
    on success it becomes ``p`` (:func:`publish`: a plain file's permissions, one rename),
    on an exception it is removed and ``p`` is untouched."""
    p = Path(final)
    fd, tmp = tempfile.mkstemp(dir=p.parent, prefix=f".{p.name}.", suffix=suffix)
    os.close(fd)
    try:
        yield Path(tmp)
        publish(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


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

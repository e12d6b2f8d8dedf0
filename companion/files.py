"""Output files are written atomically: to a temporary file beside the target, then renamed
(:func:`atomic_path`, or :class:`PendingFile` for a writer that keeps it open: the one way
every output of the project is written)."""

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


class PendingFile:
    """A new empty file beside ``final`` (named ``.<name>.<random><suffix>``) that becomes
    ``final`` on :meth:`commit` (:func:`publish`: a plain file's permissions, one rename) or
    disappears on :meth:`discard`, leaving ``final`` untouched: for writers that hold their
    output open for a while (a recording); others use :func:`atomic_path`."""

    def __init__(self, final: str | os.PathLike, suffix: str = ".tmp") -> None:
        self.path = Path(final)
        fd, tmp = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.name}.",
                                   suffix=suffix)
        os.close(fd)
        self.tmp = Path(tmp)

    def commit(self) -> None:
        publish(self.tmp, self.path)

    def discard(self) -> None:
        self.tmp.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_path(final: str | os.PathLike, suffix: str = ".tmp") -> Iterator[Path]:
    """``with atomic_path(p) as tmp:`` write ``tmp`` (a :class:`PendingFile` beside ``p``;
    give the suffix a writer needs, e.g. ".png" for matplotlib); on success it becomes ``p``,
    on an exception it is removed and ``p`` is untouched."""
    pending = PendingFile(final, suffix)
    try:
        yield pending.tmp
        pending.commit()
    except BaseException:
        pending.discard()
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

"""Helper threads for the autonomy's compute: its kernels (prediction, terrain sweeps,
conflict tests) are numba ``nogil`` functions, so a second thread runs them while the first
does the same or runs Python. Owned by whoever creates them (an :class:`Autonomy`), closed by
it; nothing here is global."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from itertools import pairwise

import numpy as np

#: Fewer rows than this are not split: a hand-over costs tens of microseconds, and at 100
#: UAVs two threads were slower than one (226x against 274x real time).
MIN_ROWS = 256


class HelperThreads:
    """``count`` threads beside the caller's own (count >= 1)."""

    def __init__(self, count: int) -> None:
        self.count = int(count)
        self._pool = ThreadPoolExecutor(self.count, thread_name_prefix="skylane-helper")

    def split_rows(self, fn, n: int, rows: tuple, rest: tuple = ()):
        """``fn(*row_args, *rest)`` as one call over all n rows would give it: the rows
        (the first axis of every array of ``rows``) are cut into count + 1 contiguous
        chunks, the first run here, the others on the threads, and each output (an array
        or a tuple of arrays, rows first) joined back in order."""
        if n < MIN_ROWS:
            return fn(*rows, *rest)
        cuts = np.linspace(0, n, self.count + 2).round().astype(int)
        chunks = [tuple(np.ascontiguousarray(a[lo:hi]) for a in rows)
                  for lo, hi in pairwise(cuts)]
        ahead = [self._pool.submit(fn, *c, *rest) for c in chunks[1:]]
        outs = [fn(*chunks[0], *rest), *(f.result() for f in ahead)]
        if isinstance(outs[0], tuple):
            return tuple(np.concatenate(parts) for parts in zip(*outs, strict=True))
        return np.concatenate(outs)

    def close(self) -> None:
        """Stop the threads once their work is done (idempotent)."""
        self._pool.shutdown(wait=True)

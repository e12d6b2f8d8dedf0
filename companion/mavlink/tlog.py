""".tlog writer: the one telemetry log format of the project (companion and simulator).

A tlog is a sequence of records, each an 8-byte big-endian Unix time [us] followed by one raw
MAVLink frame, exactly as pymavlink's ``mavutil.mavfile.recv_msg`` writes its ``logfile`` and
as MAVProxy / Mission Planner write theirs (the two low bits of the time are cleared as
pymavlink does). Readers (``mavutil.mavlink_connection(path)``) find frames by their magic
byte and stop at a truncated tail.

Crash safety: records are collected whole in memory and appended to the file (opened for
append, unbuffered) in one ``write`` of whole records, at most ``flush_s`` of wall time or
``flush_bytes`` apart, and on :meth:`TlogWriter.close`. A killed process therefore loses at
most the last ``flush_s`` and never leaves a record half written by a split buffer.
"""

from __future__ import annotations

import os
import struct
import time


class TlogWriter:
    """Append-only .tlog at ``path`` (created, or appended to if it exists)."""

    def __init__(self, path: str | os.PathLike, flush_s: float = 0.5,
                 flush_bytes: int = 1 << 16) -> None:
        self.path = path
        self._created = not os.path.exists(path)
        self._file = open(path, "ab", buffering=0)
        self._pending = bytearray()
        self.flush_s = flush_s  # wall time between appends [s]
        self.flush_bytes = flush_bytes
        self._next_flush = time.monotonic() + flush_s
        self.records = 0

    def record(self, frame: bytes, unix_s: float | None = None) -> None:
        """One record: ``frame`` (raw MAVLink bytes) stamped ``unix_s`` (default: now)."""
        if self._file is None:
            return  # closed: a frame sent on the way out is not an error
        usec = int((time.time() if unix_s is None else unix_s) * 1e6) & ~3
        self._pending += struct.pack(">Q", usec)
        self._pending += frame
        self.records += 1
        if len(self._pending) >= self.flush_bytes or time.monotonic() >= self._next_flush:
            self.flush()

    def flush(self) -> None:
        """Append every pending record to the file in one write."""
        if self._file is None or not self._pending:
            return
        data, self._pending = bytes(self._pending), bytearray()
        view = memoryview(data)
        while view:  # a regular file takes it whole; loop for the odd short write
            view = view[self._file.write(view):]
        self._next_flush = time.monotonic() + self.flush_s

    def close(self) -> None:
        if self._file is None:
            return
        self.flush()
        self._file.close()
        self._file = None

    def abort(self) -> None:
        """Close; remove the file if this writer created it and recorded nothing (a run
        that never reached a vehicle leaves no empty log behind)."""
        self.close()
        if self._created and self.records == 0:
            try:
                os.unlink(self.path)
            except OSError:
                pass


__all__ = ["TlogWriter"]

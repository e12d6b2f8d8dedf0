"""A :class:`~companion.telemetry.rerun_view.FleetView` in its own process.

Building Arrow arrays and feeding Rerun's encoder cost the flying process about 17 % of a
250-UAV simulation step. :class:`ViewProcess` has the view's methods, but here it only copies
each tick into a block of arrays and reduces each avoidance cycle to what is drawn; batches of
calls cross a socket pair to a fresh interpreter that owns the real view, so the encoding runs
on another core. The calls reach the view in order, so the recording is the one an in-process
view would write.

Failure behaviour: a bad path or URL is a :class:`UserError` before the child starts; an
error in the child is raised by the next call here; if this process dies, the child sees the
socket close and removes its partial recording (no half-written ``.rrd``).
"""

from __future__ import annotations

import contextlib
import os
import queue
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np

from companion.errors import UserError
from companion.files import ClosedOnExit
from companion.telemetry.scene import autonomy_cycle_rows, cycle_rows

#: A batch is shipped after this many ticks or calls (few large writes cost the caller less
#: than many small ones), or when a live viewer has waited LIVE_LATENCY_S.
SHIP_TICKS = 512
BATCH_CALLS = 256
LIVE_LATENCY_S = 0.2
#: Socket send buffer asked for [bytes], room for a batch so the write need not wait for the
#: child (the kernel may give less).
SEND_BUFFER = 8 << 20
_START_TIMEOUT_S = 120.0


class ViewProcess(ClosedOnExit):
    """The :class:`FleetView` interface, served by a child process.

    Parameters
    ----------
    ids : sequence of str, (N,)
        Vehicle names (row order of every per-tick array).
    record, spawn, connect, recording_id
        The sinks, as for :func:`companion.telemetry.rerun_view.open_recording`.
    **options
        :class:`FleetView` constructor options (``every_s``, ``stats_every_s`` ...).
    """

    def __init__(self, ids: Sequence[str], *, record=None, spawn: bool = False,
                 connect: str | None = None, recording_id: str | None = None,
                 **options) -> None:
        from companion.telemetry.rerun_view import check_connect_url, check_record_path

        if record is None and not spawn and connect is None:
            raise UserError("rerun view: choose a recording file, a spawned viewer or a URL")
        self._path = check_record_path(record) if record is not None else None
        if connect is not None:
            check_connect_url(connect, reachable=True)
        self.ids = tuple(ids)
        self.every_s = float(options.get("every_s", 0.0))
        self.stats_every_s = float(options.get("stats_every_s", 1.0))
        stride = options.get("predicted_stride")
        self._stride = None if stride is None else int(stride)
        self._latency = LIVE_LATENCY_S if spawn or connect is not None else np.inf
        self._next_tick = self._next_stats = -np.inf
        self._radius_seen = None
        self._block: _TickBlock | None = None  # ticks since the last other call
        self._calls: list[tuple] = []
        self._ticks = 0  # ticks queued since the last shipment
        self._first = np.inf  # wall time of the oldest queued call
        self._error: str | None = None
        self._done = False
        # a fresh interpreter, not multiprocessing: no re-import of the caller's main module,
        # no inherited threads, and a socket pair whose far end closes when we die
        ours, theirs = socket.socketpair()
        with contextlib.suppress(OSError):
            ours.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER)
        root = str(Path(__file__).resolve().parents[2])  # where this package is imported from
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(
            [root, *filter(None, [os.environ.get("PYTHONPATH")])])}
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "companion.telemetry.view_process", str(theirs.fileno())],
            pass_fds=[theirs.fileno()], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL, env=env)
        theirs.close()
        self._conn = Connection(ours.detach())
        self._conn.send((self.ids, dict(record=record, spawn=spawn, connect=connect,
                                        recording_id=recording_id), options))
        self._reply("ready", _START_TIMEOUT_S)

    @classmethod
    def open(cls, ids: Sequence[str], **kwargs) -> ViewProcess:
        """The same as the constructor (the name :meth:`FleetView.open` has)."""
        return cls(ids, **kwargs)

    @property
    def path(self) -> Path | None:
        """Where the recording goes (None when not recording to a file)."""
        return self._path

    # -- rates, answered here (the child applies the same rule to the same times) -----------

    def due(self, t: float) -> bool:
        """Whether a tick at time t [s] would be logged (the ``every_s`` rate)."""
        return t >= self._next_tick - 1e-9

    def stats_due(self, t: float) -> bool:
        """Whether counters at time t [s] would be kept (the ``stats_every_s`` rate)."""
        return t >= self._next_stats - 1e-9

    # -- the view's logging methods: copy, queue --------------------------------------------

    def log_fleet(self, t: float, positions: np.ndarray, heading: np.ndarray,
                  status: np.ndarray, radius: np.ndarray | None = None) -> bool:
        """:meth:`FleetView.log_fleet` (arrays copied: callers reuse their buffers)."""
        if not self.due(t):
            return False
        self._next_tick = t + self.every_s
        if radius is not None:
            if radius is self._radius_seen:
                radius = None  # the view logs radii only when they change
            else:
                self._radius_seen = radius
                radius = np.array(radius)
        self._ticks += 1
        block = self._block  # not None: queued, not yet shipped, nothing queued after it
        if block is not None and not block.full:
            block.add(t, positions, heading, status, radius)
            if self._ticks >= SHIP_TICKS or (self._latency < np.inf and
                                             time.monotonic() - self._first > self._latency):
                self._ship_calls()
            return True
        block = _TickBlock(len(self.ids))
        block.add(t, positions, heading, status, radius)
        self._queue("_ticks", block)  # may ship it at once
        if self._calls:
            self._block = block  # later ticks are added to it in place
        return True

    def log_stats(self, t: float, values: Mapping[str, float]) -> bool:
        """:meth:`FleetView.log_stats`."""
        if not self.stats_due(t):
            return False
        self._next_stats = t + self.stats_every_s
        self._queue("log_stats", t, dict(values))
        return True

    def log_cycle(self, t: float, **arrays) -> None:
        """:meth:`FleetView.log_cycle`, reduced here to what is drawn (a few percent of the
        trajectories' bytes cross to the child)."""
        self._queue("log_cycle_rows", cycle_rows(self.ids, t, stride=self._stride, **arrays))

    def log_autonomy_cycle(self, record) -> None:
        """:meth:`FleetView.log_autonomy_cycle`, reduced here like :meth:`log_cycle`."""
        self._queue("log_cycle_rows", autonomy_cycle_rows(self.ids, record, self._stride))
        for t, kind, vehicles, text in record.events:
            self.log_event(t, kind, text, vehicles)

    def log_event(self, t: float, kind: str, text: str, vehicles: Sequence[int] = (),
                  position: np.ndarray | None = None) -> None:
        """:meth:`FleetView.log_event`."""
        self._queue("log_event", t, kind, text, tuple(int(i) for i in vehicles),
                    _copy(position))

    def log_terrain(self, vertices: np.ndarray, faces: np.ndarray, **kw) -> None:
        """:meth:`FleetView.log_terrain`."""
        self._queue("log_terrain", np.array(vertices), np.array(faces), **kw)

    def log_routes(self, waypoints: np.ndarray, n_waypoints: np.ndarray) -> None:
        """:meth:`FleetView.log_routes`."""
        self._queue("log_routes", np.array(waypoints), np.array(n_waypoints))

    def log_planner_map(self, altitude: float, obstacles, roadmap_edges, footprints=None
                        ) -> None:
        """:meth:`FleetView.log_planner_map`."""
        self._queue("log_planner_map", float(altitude), [np.array(r) for r in obstacles],
                    np.array(roadmap_edges),
                    None if footprints is None else [np.array(r) for r in footprints])

    # -- shipping, closing ------------------------------------------------------------------

    def flush(self) -> None:
        """Everything queued so far reaches the view and is sent to its sinks (returns when
        the child has done so)."""
        self._queue("flush")
        self._ship_calls()
        self._await("flushed")

    def close(self) -> Path | None:
        """Send everything, close the view (its ``.rrd`` moved into place) and end the child.
        Returns the recording's path (None without one)."""
        if self._done:
            return self._path
        try:
            self._check()
            self._ship_calls()
            self._send([("close", (), {})])
            self._await("closed")
        except BaseException:
            self.abort()
            raise
        self._end()
        return self._path

    def abort(self) -> None:
        """End the child without producing a recording (its temporary file removed)."""
        if self._done:
            return
        self._calls, self._block = [], None
        try:
            self._conn.send([("abort", (), {})])
            if self._conn.poll(30):
                self._conn.recv()
        except (OSError, EOFError):
            pass  # the child is gone; its own EOF handling removed the partial file
        self._end()

    def _queue(self, name: str, *args, **kwargs) -> None:
        self._check()
        self._block = None  # later ticks go after this call
        if not self._calls:
            self._first = time.monotonic()
        self._calls.append((name, args, kwargs))
        if len(self._calls) >= BATCH_CALLS or self._ticks >= SHIP_TICKS or \
                time.monotonic() - self._first > self._latency:
            self._ship_calls()

    def _ship_calls(self) -> None:
        if self._calls:
            batch, self._calls, self._block, self._ticks = self._calls, [], None, 0
            self._send([c if c[0] != "_ticks" else ("_ticks", c[1][0].arrays(), {})
                        for c in batch])

    def _send(self, batch: list) -> None:
        """Pickle and write (the child's reader thread drains the socket at once, so this
        costs a copy, not a wait); pick up an error the child has reported meanwhile."""
        try:
            self._conn.send(batch)
        except OSError as exc:
            self._error = self._error or f"rerun view process: lost ({exc})"
            raise UserError(self._error) from None
        if self._conn.poll():
            kind, message = self._recv()
            if kind == "error":
                self._error = message

    def _await(self, expected: str) -> None:
        while True:
            kind, message = self._recv()
            if kind == expected:
                return
            if kind == "error":
                self._error = message
                raise UserError(message)

    def _recv(self) -> tuple[str, object]:
        try:
            return self._conn.recv()
        except (OSError, EOFError):
            return "error", "rerun view process: ended unexpectedly"

    def _check(self) -> None:
        if self._error is not None:
            raise UserError(self._error)
        if self._done:
            raise UserError("rerun view: already closed")

    def _reply(self, expected: str, timeout: float) -> None:
        if not self._conn.poll(timeout):
            self._end()
            raise UserError("rerun view process: no answer")
        kind, message = self._recv()
        if kind != expected:
            self._end()
            raise UserError(message)

    def _end(self) -> None:
        self._done = True
        self._conn.close()
        try:
            self._proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()


class _TickBlock:
    """Consecutive ticks of the fleet in preallocated arrays (one pickle per block, not per
    tick): times (B,), positions (B, N, 3) float32, headings (B, N) float32, status (B, N),
    and the radii given at some of them."""

    SIZE = 64

    def __init__(self, n: int) -> None:
        self.t = np.empty(self.SIZE)
        self.pos = np.empty((self.SIZE, n, 3), np.float32)
        self.head = np.empty((self.SIZE, n), np.float32)
        self.status = np.empty((self.SIZE, n), np.uint8)  # scene status codes
        self.radius: dict[int, np.ndarray] = {}
        self.k = 0

    @property
    def full(self) -> bool:
        return self.k == self.SIZE

    def add(self, t, positions, heading, status, radius) -> None:
        k = self.k
        self.t[k] = t
        self.pos[k] = positions
        self.head[k] = heading
        self.status[k] = status
        if radius is not None:
            self.radius[k] = radius
        self.k = k + 1

    def arrays(self) -> tuple:
        k = self.k
        return self.t[:k], self.pos[:k], self.head[:k], self.status[:k], self.radius


def _copy(value):
    return np.array(value) if isinstance(value, np.ndarray) else value


def _serve(conn, ids: tuple[str, ...], sinks: dict, options: dict) -> None:
    """The child: open the view, apply the batches of calls in order, close or abort.

    A reader thread empties the socket into a bounded queue as batches arrive, so the parent's
    writes do not wait for the view (and wait only when the view falls far behind)."""
    from companion.telemetry.rerun_view import FleetView

    try:
        view = FleetView.open(ids, **sinks, **options)
    except Exception as exc:  # reported to the parent, which raises it
        conn.send(("error", _first_line(exc)))
        return
    conn.send(("ready", None))
    inbox: queue.Queue = queue.Queue(maxsize=256)

    def read() -> None:
        try:
            while True:
                inbox.put(conn.recv())
        except (EOFError, OSError):
            inbox.put(None)  # the parent closed its end (or died)

    threading.Thread(target=read, name="skylane-view-reader", daemon=True).start()
    try:
        while (batch := inbox.get()) is not None:
            for name, args, kwargs in batch:
                if name == "close":
                    view.close()
                    conn.send(("closed", None))
                    return
                if name == "abort":
                    view.abort()
                    conn.send(("aborted", None))
                    return
                if name == "_ticks":
                    t, pos, head, status, radius = args
                    for k in range(len(t)):
                        view.log_fleet(float(t[k]), pos[k], head[k], status[k], radius.get(k))
                elif name == "flush":
                    view.flush()
                    conn.send(("flushed", None))
                else:
                    getattr(view, name)(*args, **kwargs)
        view.abort()  # the parent died: no half-written recording
    except Exception as exc:  # reported to the parent, which raises it
        view.abort()
        with contextlib.suppress(OSError):
            conn.send(("error", f"rerun view: {_first_line(exc)}"))


def _first_line(exc: BaseException) -> str:
    text = str(exc)
    return text.splitlines()[0] if text else repr(exc)


if __name__ == "__main__":  # the child: python -m companion.telemetry.view_process FD
    os.nice(5)  # the flight comes first when the cores are busy; the view catches up
    _channel = Connection(int(sys.argv[1]))
    try:
        _ids, _sinks, _options = _channel.recv()
    except EOFError:
        sys.exit(0)
    _serve(_channel, _ids, _sinks, _options)

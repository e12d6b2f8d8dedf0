"""Where a Rerun view goes: an explicit recording stream with its sinks (a ``.rrd`` written
atomically, a spawned native viewer, a running viewer's URL), the checks of a recording path
and a viewer URL made before any work, and the default viewer layout.

:class:`companion.telemetry.rerun_view.FleetView` logs into a :class:`Recording`; the names
here are importable from :mod:`companion.telemetry.rerun_view` as well.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import subprocess
import sys
import urllib.parse
from pathlib import Path

import rerun as rr
import rerun.blueprint as rrb

from companion.errors import FieldError, UserError
from companion.files import ClosedOnExit, PendingFile

DEFAULT_PORT = 9876
APPLICATION_ID = "skylane"


def check_record_path(path: str | os.PathLike) -> Path:
    """The output path of a recording, validated before any work.

    Raises
    ------
    UserError
        Not ending in ``.rrd``, a directory, or its directory missing or not writable.
    """
    p = Path(path)
    if p.suffix != ".rrd":
        raise UserError(f"{p}: a recording file must end in .rrd")
    if p.is_dir():
        raise UserError(f"{p}: is a directory")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise UserError(f"{p}: directory {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UserError(f"{p}: directory {parent} is not writable")
    return p


def check_connect_url(url: str, reachable: bool = False, timeout_s: float = 2.0) -> str:
    """A viewer's gRPC URL, e.g. ``rerun+http://127.0.0.1:9876/proxy``; UserError otherwise.

    With ``reachable``, also check that something listens there (a TCP connection).
    """
    parts = urllib.parse.urlsplit(url)
    if parts.scheme not in ("rerun", "rerun+http", "rerun+https") or not parts.hostname:
        raise FieldError("viewer", f"expected a viewer URL like "
                        f"rerun+http://127.0.0.1:{DEFAULT_PORT}/proxy, got {url!r}")
    if reachable:
        port = parts.port or (443 if parts.scheme == "rerun+https" else DEFAULT_PORT)
        try:
            socket.create_connection((parts.hostname, port), timeout=timeout_s).close()
        except OSError as exc:
            raise FieldError("viewer", f"{url}: no Rerun viewer answers there "
                            f"({exc.strerror or exc})") from None
    return url


def _pending(path: str | os.PathLike) -> PendingFile:
    """The recording's file, written beside its target and renamed at the end, so the target
    is either absent, the previous file, or the whole new recording."""
    target = check_record_path(path)
    try:
        return PendingFile(target)
    except OSError as exc:
        raise UserError(f"{target}: cannot write in {target.parent} ({exc.strerror})") from None


class Recording(ClosedOnExit):
    """An explicit recording stream and the ``.rrd`` it is writing, if any.

    ``close`` sends everything, ends the stream and moves the complete file into place;
    ``abort`` ends it and removes the partial file: a half-written ``.rrd`` never appears.
    """

    def __init__(self, stream: rr.RecordingStream, target: PendingFile | None = None,
                 live: bool = True) -> None:
        self.stream = stream
        self.live = live  # someone watches as it happens (a viewer), not only a file
        self._target = target
        self._done = False

    @property
    def path(self) -> Path | None:
        """The final ``.rrd`` path (None when not recording to a file)."""
        return self._target.path if self._target is not None else None

    def close(self) -> Path | None:
        """Flush, disconnect and commit; returns the recording's path (None without one)."""
        if self._done:
            return self.path
        self._done = True
        lost = None
        try:
            self.stream.flush()
        except RuntimeError as exc:  # a viewer went away; the file sink is still whole
            lost = exc
        except BaseException:
            self.abort()
            raise
        try:
            self.stream.disconnect()  # closes the file sink (footer written)
        except BaseException:
            self._discard()
            raise
        if self._target is not None:
            self._target.commit()
        if lost is not None:
            raise UserError(f"rerun viewer: {str(lost).splitlines()[0]}"
                            + (f" (the recording {self.path} is complete)" if self.path else ""))
        return self.path

    def abort(self) -> None:
        """End the stream without producing a recording."""
        if not self._done:
            self._done = True
            with contextlib.suppress(Exception):
                self.stream.disconnect()
            self._discard()

    def _discard(self) -> None:
        if self._target is not None:
            self._target.discard()



def spawn_viewer(path: str | os.PathLike, wait_s: float = 1.0) -> int:
    """Open a ``.rrd`` in a native Rerun viewer (the ``rerun`` binary installed with rerun-sdk),
    detached; returns its pid.

    Raises
    ------
    UserError
        The viewer exited at once (no display, or it could not read the file).
    """
    exe = shutil.which("rerun")
    cmd = [exe] if exe else [sys.executable, "-m", "rerun"]
    proc = subprocess.Popen([*cmd, str(path)], stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        rc = proc.wait(timeout=wait_s)
    except subprocess.TimeoutExpired:
        proc.stderr.close()  # running: leave it to the user
        return proc.pid
    why = proc.stderr.read().decode(errors="replace").strip().splitlines()
    proc.stderr.close()
    raise UserError(f"{path}: the Rerun viewer exited at once (code {rc}"
                    f"{': ' + why[-1][:200] if why else ''})")


def default_blueprint(eye: tuple | None = None, look_at: tuple | None = None
                      ) -> rrb.Blueprint:
    """3D scene on the left; counters and the event log on the right.

    ``eye`` / ``look_at``: initial camera position and target (x, y, z) [m], ENU.
    """
    controls = rrb.EyeControls3D(position=eye, look_target=look_at, eye_up=(0.0, 0.0, 1.0)) \
        if eye is not None else None
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="world", name="fleet", eye_controls=controls),
            rrb.Vertical(rrb.TimeSeriesView(origin="stats", name="counters"),
                         rrb.TextLogView(origin="events", name="events")),
            column_shares=[3, 1]),
        collapse_panels=True)


def open_recording(*, record: str | os.PathLike | None = None, spawn: bool = False,
                   connect: str | None = None, application_id: str = APPLICATION_ID,
                   recording_id: str | None = None, port: int = DEFAULT_PORT,
                   blueprint: rrb.Blueprint | None = None) -> Recording:
    """A recording stream with the requested sinks (any combination, at least one).

    Parameters
    ----------
    record : path of a ``.rrd`` to write (atomically, see :class:`Recording`)
    spawn : start a native viewer (the ``rerun`` binary) on ``port`` and stream to it
    connect : URL of a running viewer, e.g. ``rerun+http://127.0.0.1:9876/proxy``
    recording_id : fixed id (default: a random one)
    blueprint : the viewer layout (default :func:`default_blueprint`)

    Raises
    ------
    UserError
        No sink chosen, or a bad path or URL (checked before anything is written).
    """
    if record is None and not spawn and connect is None:
        raise UserError("rerun view: choose a recording file, a spawned viewer or a URL")
    url = check_connect_url(connect, reachable=True) if connect is not None else None
    target = _pending(record) if record is not None else None
    rec = rr.RecordingStream(application_id, recording_id=recording_id)
    rr.set_log_time_enabled(False, recording=rec)  # only the simulation clock
    rr.set_log_tick_enabled(False, recording=rec)
    sinks: list = []
    if target is not None:
        sinks.append(rr.FileSink(str(target.tmp)))
    if spawn:
        rec.spawn(port=port, connect=False)
        sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{port}/proxy"))
    if url is not None:
        sinks.append(rr.GrpcSink(url))
    rec.set_sinks(*sinks, default_blueprint=blueprint or default_blueprint())
    return Recording(rec, target, live=spawn or url is not None)

"""A Rerun view of a UAV fleet, live (spawned or running viewer) and recorded (``.rrd``).

:class:`FleetView` wraps one explicit :class:`rerun.RecordingStream` (never the global one) and
takes plain numpy arrays, so the in-process simulator (truth) and the MAVLink companion
(estimates) drive it alike. Time is the simulation (or vehicle) clock, timeline ``sim_time``
(a duration in seconds). Frame: local ENU, metres (z up).

Entities
--------
static: ``world/terrain`` (Mesh3D), ``world/routes`` (long-term routes),
``world/planner/<h>m/{obstacles,footprints,roadmap}`` (obstacle map and Voronoi roadmap at
mission altitude h); per tick: ``world/uavs`` (Points3D, radius = exclusion radius, colour =
status class), ``world/headings`` (Arrows3D), ``world/trails`` (LineStrips3D, ring buffer);
per avoidance cycle: ``world/predicted`` (trajectories to t_hor), ``world/replanned``,
``world/conflicts`` (predicted pairs at the predicted time), ``world/terrain_conflicts``;
``events/<kind>`` (TextLog: activation, failure, reorder, arrival, terrain_collision,
loss_of_separation); ``stats/<name>`` (Scalars).

Cost: nothing is sent per tick. Ticks are copied into preallocated arrays; trails, each
cycle's trajectories, events and counters are buffered as rows (prebuilt Arrow arrays, no
Python loop over vehicles); every entity is then sent with one ``send_columns`` call per
``batch_ticks`` rows, or after ``max_latency_s`` of wall time (live viewers). Constant styles
(colours, widths, names) are logged once as static components.
"""

from __future__ import annotations

import contextlib
import functools
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb

from companion.errors import FieldError, UserError
from companion.files import ClosedOnExit, publish
from companion.telemetry import scene
from companion.telemetry.scene import CycleRows, autonomy_cycle_rows, cycle_rows

TIMELINE = "sim_time"
DEFAULT_PORT = 9876
APPLICATION_ID = "skylane"

#: TextLog level of each event kind (unknown kinds are INFO).
EVENT_LEVELS = {"activation": "INFO", "reorder": "INFO", "arrival": "DEBUG",
                "failure": "WARN", "failsafe": "WARN", "terrain_collision": "ERROR",
                "loss_of_separation": "ERROR"}

_PREDICTED_RGB = (150, 190, 255)
_REPLANNED_RGB = (255, 150, 0)
_CONFLICT_RGB = (255, 40, 40)
_ROUTE_RGB = (90, 110, 160)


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


class _AtomicFile:
    """A recording written to a temporary file beside its target and renamed at the end, so
    the target is either absent, the previous file, or the whole new recording."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = check_record_path(path)
        try:
            fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp",
                                       dir=self.path.parent)
        except OSError as exc:
            raise UserError(f"{self.path}: cannot write in {self.path.parent} "
                            f"({exc.strerror})") from None
        os.close(fd)
        self.tmp = Path(tmp)

    def commit(self) -> None:
        publish(self.tmp, self.path)  # a plain file's permissions (mkstemp made it 0600)

    def discard(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            self.tmp.unlink()


class Recording(ClosedOnExit):
    """An explicit recording stream and the ``.rrd`` it is writing, if any.

    ``close`` sends everything, ends the stream and moves the complete file into place;
    ``abort`` ends it and removes the partial file: a half-written ``.rrd`` never appears.
    """

    def __init__(self, stream: rr.RecordingStream, target: _AtomicFile | None = None,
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
    target = _AtomicFile(record) if record is not None else None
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


class _Rows:
    """Buffered rows of one entity: a time, an instance count and components per row, sent
    as one ``send_columns`` call (each row's components are arrays of its instances)."""

    def __init__(self, path: str, archetype, oldest) -> None:
        self.path = path
        self.archetype = archetype
        self.view_oldest = oldest  # told the wall time when the buffer stops being empty
        self.t: list[float] = []
        self.lengths: list[int] = []
        self.parts: dict[str, list] = {}
        self.wall0 = np.inf  # wall time of the oldest buffered row

    def __len__(self) -> int:
        return len(self.t)

    def add(self, t: float, n: int, **components) -> None:
        if not self.t:
            self.wall0 = time.monotonic()
            self.view_oldest(self.wall0)
        self.t.append(t)
        self.lengths.append(n)
        for name, value in components.items():
            self.parts.setdefault(name, []).append(value)

    def send(self, rec: rr.RecordingStream) -> None:
        if not self.t:
            return
        data = {name: _concat(parts) for name, parts in self.parts.items()}
        rec.send_columns(self.path, [rr.TimeColumn(TIMELINE, duration=np.array(self.t))],
                         _columns(self.archetype, _offsets(self.lengths), **data))
        self.t, self.lengths, self.parts, self.wall0 = [], [], {}, np.inf


def _offsets(lengths) -> np.ndarray:
    """(R + 1,) int32 row offsets of R rows of ``lengths`` instances."""
    out = np.zeros(len(lengths) + 1, np.int32)
    np.cumsum(lengths, out=out[1:])
    return out


def _columns(archetype, offsets: np.ndarray, **data) -> list[rr.ComponentColumn]:
    """Component columns of ``archetype`` with rows cut at ``offsets``: each component is
    converted once (``archetype.columns`` would also build unit offsets per instance)."""
    batches = archetype.from_fields(**data)
    return [rr.ComponentColumn(getattr(archetype, f"descriptor_{name}")(),
                               getattr(batches, name), offsets=offsets) for name in data]


def _concat(parts: list):
    if isinstance(parts[0], pa.Array):
        return pa.concat_arrays(parts)
    if isinstance(parts[0], np.ndarray):
        return np.concatenate(parts)
    return [x for p in parts for x in p]


class FleetView(ClosedOnExit):
    """Telemetry of N vehicles (fixed order: ``ids``) into one Rerun recording stream.

    Parameters
    ----------
    recording : Recording or rerun.RecordingStream
        Where it goes (see :meth:`open`); :meth:`close` closes a :class:`Recording`.
    ids : sequence of str, (N,)
        Vehicle names; every per-tick array has one row per vehicle in this order.
    every_s : float
        Minimum simulated time between logged ticks [s] (0 = every call of
        :meth:`log_fleet`); :meth:`due` tells a caller whether to prepare a tick.
    batch_ticks : int
        Rows buffered per entity before they are sent (1 = send at once).
    max_latency_s : float or None
        Wall time after which buffered rows are sent anyway [s]; None: 0.5 s when a viewer
        watches live, never (only full batches, then at the end) when only writing a file.
    trail_points, trail_every_s : int, float
        Trail ring buffer: samples kept and sampling period [s] (trail = points x period).
    stats_every_s : float
        Minimum simulated time between two samples of the counters [s].
    predicted_stride : int or None
        Keep every n-th predicted sample (None: one a second, whatever the prediction step).
    arrow_m : float
        Heading arrow length [m].
    show_labels : bool or None
        Draw vehicle names next to the points (None: only for fleets of 20 or fewer).
    """

    def __init__(self, recording: Recording | rr.RecordingStream, ids: Sequence[str], *,
                 every_s: float = 0.0,
                 batch_ticks: int = 100, max_latency_s: float | None = None,
                 trail_points: int = 15,
                 trail_every_s: float = 1.0, stats_every_s: float = 1.0,
                 predicted_stride: int | None = None, arrow_m: float = 12.0,
                 show_labels: bool | None = None) -> None:
        if batch_ticks < 1 or trail_points < 2 or (predicted_stride is not None and
                                                   predicted_stride < 1):
            raise ValueError("FleetView: batch_ticks >= 1, trail_points >= 2, "
                             "predicted_stride >= 1")
        if not isinstance(recording, Recording):
            recording = Recording(recording)  # a bare stream: assume someone watches
        self.recording = recording
        self.rec = recording.stream
        self.ids = tuple(ids)
        n = len(self.ids)
        self.every_s = float(every_s)
        self.batch_ticks = int(batch_ticks)
        self.max_latency_s = float(max_latency_s) if max_latency_s is not None else (
            0.5 if recording.live else np.inf)
        self.trail_every_s = float(trail_every_s)
        self.stats_every_s = float(stats_every_s)
        self.predicted_stride = None if predicted_stride is None else int(predicted_stride)
        self.arrow_m = float(arrow_m)
        self._next_tick = self._next_trail = self._next_stats = -np.inf
        self._trail = scene.TrailBuffer(n, trail_points)
        self._t = np.zeros(self.batch_ticks)
        self._pos = np.zeros((self.batch_ticks, n, 3), np.float32)
        self._head = np.zeros((self.batch_ticks, n), np.float32)  # compass heading [rad]
        self._cls = np.zeros((self.batch_ticks, n), np.uint16)
        self._k = 0
        self._wall0 = np.inf
        self._radius: np.ndarray | None = None
        self._radius_seen: np.ndarray | None = None
        self._oldest = np.inf  # wall time of the oldest buffered row of any entity
        self._rows: dict[str, _Rows] = {
            path: _Rows(path, kind, self._note_oldest) for path, kind in (
                ("world/trails", rr.LineStrips3D), ("world/predicted", rr.LineStrips3D),
                ("world/replanned", rr.LineStrips3D), ("world/conflicts", rr.LineStrips3D),
                ("world/terrain_conflicts", rr.Points3D))}
        self._shown = dict.fromkeys(("world/conflicts", "world/replanned",
                                     "world/terrain_conflicts"), False)
        self._markers: list[np.ndarray] = []
        self._log_legend(show_labels if show_labels is not None else n <= 20)
        self._log_styles()

    @classmethod
    def open(cls, ids: Sequence[str], *, record: str | os.PathLike | None = None,
             spawn: bool = False, connect: str | None = None,
             recording_id: str | None = None, blueprint: rrb.Blueprint | None = None,
             **options) -> FleetView:
        """A view writing to a ``.rrd`` (atomically) and/or a spawned or running viewer
        (see :func:`open_recording`); ``options`` go to the constructor.

        Raises :class:`UserError` for a bad path or URL before anything is written.
        """
        return cls(open_recording(record=record, spawn=spawn, connect=connect,
                                  recording_id=recording_id, blueprint=blueprint), ids,
                   **options)

    @property
    def path(self) -> Path | None:
        """Where the recording goes (None when not recording to a file)."""
        return self.recording.path

    # -- static scene ------------------------------------------------------------------------

    def _log_legend(self, show_labels: bool) -> None:
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.rec.log("world", rr.AnnotationContext([
            rr.AnnotationInfo(id=i, label=name, color=tuple(int(c) for c in rgb))
            for i, (name, rgb) in enumerate(zip(scene.STATUS_NAMES, scene.STATUS_COLORS,
                                                strict=True))]), static=True)
        self.rec.log("world/uavs", rr.Points3D.from_fields(labels=list(self.ids),
                                                           show_labels=show_labels), static=True)

    def _log_styles(self) -> None:
        """Constant colours and widths, once: the buffered rows then carry geometry only."""
        ui = rr.Radius.ui_points
        for path, archetype in (
                ("world/trails", rr.LineStrips3D.from_fields(radii=ui(1.0), show_labels=False)),
                ("world/headings", rr.Arrows3D.from_fields(show_labels=False)),
                ("world/predicted", rr.LineStrips3D.from_fields(colors=[_PREDICTED_RGB],
                                                                radii=ui(0.75))),
                ("world/replanned", rr.LineStrips3D.from_fields(colors=[_REPLANNED_RGB],
                                                                radii=ui(1.5))),
                ("world/conflicts", rr.LineStrips3D.from_fields(colors=[_CONFLICT_RGB],
                                                                radii=ui(2.5))),
                ("world/terrain_conflicts", rr.Points3D.from_fields(colors=[_CONFLICT_RGB],
                                                                    radii=ui(6.0))),
                ("world/event_markers", rr.Points3D.from_fields(colors=[_CONFLICT_RGB],
                                                                radii=ui(5.0)))):
            self.rec.log(path, archetype, static=True)

    def log_terrain(self, vertices: np.ndarray, faces: np.ndarray, *,
                    flat_shading: bool = True) -> None:
        """The terrain mesh, once (static): (V, 3) vertices [m], (F, 3) triangle indices.

        ``flat_shading`` unwelds the triangles with face normals (boxy buildings read well;
        3 F vertices), else the welded mesh without normals."""
        if flat_shading:
            pos, normals, colors = scene.flat_mesh(vertices, faces)
            mesh = rr.Mesh3D(vertex_positions=pos, vertex_normals=normals, vertex_colors=colors)
        else:
            mesh = rr.Mesh3D(vertex_positions=np.asarray(vertices, np.float32),
                             triangle_indices=np.asarray(faces, np.uint32),
                             albedo_factor=[200, 200, 205])
        self.rec.log("world/terrain", mesh, static=True)

    def log_routes(self, waypoints: np.ndarray, n_waypoints: np.ndarray) -> None:
        """Each vehicle's long-term route (static): (N, W, 3) padded waypoints [m], (N,)."""
        self.rec.log("world/routes", rr.LineStrips3D(
            scene.route_strips(waypoints, n_waypoints), colors=[_ROUTE_RGB],
            radii=rr.Radius.ui_points(1.0), labels=list(self.ids), show_labels=False),
            static=True)

    def log_planner_map(self, altitude: float, obstacles: list[np.ndarray],
                        roadmap_edges: np.ndarray,
                        footprints: list[np.ndarray] | None = None) -> None:
        """One mission altitude's obstacle map and Voronoi roadmap (static), drawn at z = h.

        ``obstacles`` / ``footprints``: rings (k, 2) [m] (inflated / raw building outlines at
        that altitude); ``roadmap_edges``: (E, 2, 2) segments [m].
        """
        base = f"world/planner/{altitude:g}m"
        ui = rr.Radius.ui_points
        self.rec.log(f"{base}/obstacles", rr.LineStrips3D(
            scene.at_altitude(obstacles, altitude), colors=[(120, 120, 120)], radii=ui(1.0)),
            static=True)
        if footprints is not None:
            self.rec.log(f"{base}/footprints", rr.LineStrips3D(
                scene.at_altitude(footprints, altitude), colors=[(60, 60, 60)],
                radii=ui(0.75)), static=True)
        edges = np.asarray(roadmap_edges, np.float32).reshape(-1, 2, 2)
        seg = np.empty((len(edges), 2, 3), np.float32)
        seg[:, :, :2] = edges
        seg[:, :, 2] = altitude
        self.rec.log(f"{base}/roadmap", rr.LineStrips3D.from_fields(
            strips=_strips(*scene.packed(seg)), colors=[(210, 90, 70, 150)], radii=ui(0.6)),
            static=True)

    # -- per tick ----------------------------------------------------------------------------

    def due(self, t: float) -> bool:
        """Whether a tick at time t [s] would be logged (the ``every_s`` rate)."""
        return t >= self._next_tick - 1e-9

    def log_fleet(self, t: float, positions: np.ndarray, heading: np.ndarray,
                  status: np.ndarray, radius: np.ndarray | None = None) -> bool:
        """One tick of the whole fleet (rows in ``ids`` order); False if skipped by the rate.

        Parameters
        ----------
        t : float
            Time [s].
        positions : (N, 3) float
            Positions [m] (vehicles on the ground: where they stand).
        heading : (N,) float
            Compass headings [rad] (clockwise from north).
        status : (N,) int
            Status codes (:data:`companion.telemetry.scene.NOMINAL` ...).
        radius : (N,) float, optional
            Exclusion radii [m]; logged when they change.
        """
        if not self.due(t):
            return False
        self._next_tick = t + self.every_s
        k = self._k
        if k == 0:
            self._wall0 = time.monotonic()
        self._t[k] = t
        self._pos[k] = positions
        self._head[k] = heading
        self._cls[k] = status
        self._k = k + 1
        if radius is not None and radius is not self._radius_seen and (
                self._radius is None or not np.array_equal(radius, self._radius)):
            self._radius_seen = radius  # the same array again next tick: no comparison
            self._radius = np.array(radius, dtype=np.float32)
            self.rec.set_time(TIMELINE, duration=t)
            self.rec.log("world/uavs", rr.Points3D.from_fields(radii=self._radius))
        if t >= self._next_trail - 1e-9:
            self._next_trail = t + self.trail_every_s
            self._trail.push(positions)
            self._rows["world/trails"].add(t, len(self.ids),
                                           strips=_strips(*scene.packed(self._trail.strips())),
                                           class_ids=self._cls[k].copy())
        self._send_due()
        return True

    def stats_due(self, t: float) -> bool:
        """Whether counters at time t [s] would be kept (the ``stats_every_s`` rate)."""
        return t >= self._next_stats - 1e-9

    def log_stats(self, t: float, values: Mapping[str, float]) -> bool:
        """Counters at time t, one time series each (``stats/<name>``); False if skipped by
        the rate."""
        if not self.stats_due(t):
            return False
        self._next_stats = t + self.stats_every_s
        for name, v in values.items():
            self._buffer(f"stats/{name}", rr.Scalars).add(t, 1, scalars=[float(v)])
        return True

    # -- per cycle ---------------------------------------------------------------------------

    def log_cycle(self, t: float, *, vehicles: np.ndarray, predicted: np.ndarray,
                  conflicts: np.ndarray | None = None, conflict_step: np.ndarray | None = None,
                  dt: float = 0.2, replanned: np.ndarray | None = None,
                  replanned_traj: np.ndarray | None = None, terrain: np.ndarray | None = None,
                  terrain_step: np.ndarray | None = None) -> None:
        """One avoidance cycle: predicted and replanned trajectories, predicted conflicts.

        Parameters
        ----------
        t : float
            Cycle time [s]; predicted sample k is at t + k dt.
        vehicles : (n,) int
            Sorted indices (into ``ids``) of the predicted vehicles.
        predicted : (n, K + 1, 3) float
            Their predicted trajectories [m] (NaN where absent).
        conflicts : (M, 2) int, conflict_step : (M,) int
            Predicted conflict pairs (indices into ``ids``) and first sample index.
        dt : float
            Prediction step [s].
        replanned : (m,) int, replanned_traj : (m, K + 1, 3) float
            Vehicles whose intent changed and their new trajectories [m].
        terrain : (L,) int, terrain_step : (L,) int
            Vehicles with a predicted terrain conflict and its first sample index.
        """
        self.log_cycle_rows(cycle_rows(
            self.ids, t, vehicles=vehicles, predicted=predicted, conflicts=conflicts,
            conflict_step=conflict_step, dt=dt, replanned=replanned,
            replanned_traj=replanned_traj, terrain=terrain, terrain_step=terrain_step,
            stride=self.predicted_stride))

    def log_cycle_rows(self, rows: CycleRows) -> None:
        """One avoidance cycle already reduced to what is drawn (:func:`cycle_rows`)."""
        t, buf = rows.t, self._rows
        points, offsets, _ = scene.strip_arrays(rows.predicted)
        buf["world/predicted"].add(t, len(offsets) - 1, strips=_strips(points, offsets))
        if rows.conflicts is not None:
            seg, labels = rows.conflicts
            self._show(t, "world/conflicts", len(seg), strips=_strips(*scene.packed(seg)),
                       labels=labels)
        else:
            self._hide(t, "world/conflicts", strips=_strips(*_EMPTY), labels=[])
        if rows.replanned is not None:
            points, offsets, got = scene.strip_arrays(rows.replanned)
            self._show(t, "world/replanned", len(got), strips=_strips(points, offsets),
                       labels=[rows.replanned_ids[int(k)] for k in got])
        else:
            self._hide(t, "world/replanned", strips=_strips(*_EMPTY), labels=[])
        if rows.terrain is not None:
            self._show(t, "world/terrain_conflicts", len(rows.terrain), positions=rows.terrain)
        else:
            self._hide(t, "world/terrain_conflicts", positions=np.zeros((0, 3), np.float32))

    def log_autonomy_cycle(self, record) -> None:
        """:meth:`log_cycle` and :meth:`log_event` of a
        :class:`companion.autonomy.CycleRecord`."""
        self.log_cycle_rows(autonomy_cycle_rows(self.ids, record, self.predicted_stride))
        for t, kind, vehicles, text in record.events:
            self.log_event(t, kind, text, vehicles)

    def _show(self, t: float, path: str, n: int, **components) -> None:
        self._rows[path].add(t, n, **components)
        self._shown[path] = True

    def _hide(self, t: float, path: str, **empty) -> None:
        if self._shown[path]:  # one empty row clears it; nothing while it stays empty
            self._rows[path].add(t, 0, **empty)
            self._shown[path] = False

    # -- events ------------------------------------------------------------------------------

    def log_event(self, t: float, kind: str, text: str, vehicles: Sequence[int] = (),
                  position: np.ndarray | None = None) -> None:
        """A TextLog line on ``events/<kind>`` at time t [s]: "kind: names: text".

        ``position`` (3,) [m], when given, also marks the place (``world/event_markers``).
        """
        names = ", ".join(self.ids[int(i)] for i in vehicles)
        self._buffer(f"events/{kind}", rr.TextLog).add(
            t, 1, text=[f"{kind}: {names}: {text}" if names else f"{kind}: {text}"],
            level=[EVENT_LEVELS.get(kind, "INFO")])
        if position is not None:
            self._markers.append(np.asarray(position, np.float32).reshape(3))
            self.rec.set_time(TIMELINE, duration=t)
            self.rec.log("world/event_markers",
                         rr.Points3D.from_fields(positions=np.stack(self._markers)))

    # -- sending and closing -----------------------------------------------------------------

    def _buffer(self, path: str, archetype) -> _Rows:
        rows = self._rows.get(path)
        if rows is None:
            rows = self._rows[path] = _Rows(path, archetype, self._note_oldest)
        return rows

    def _note_oldest(self, wall: float) -> None:
        self._oldest = min(self._oldest, wall)

    def _send_due(self) -> None:
        """Send the ticks when their batch is full; everything once the oldest buffered row
        has waited ``max_latency_s``, or when a buffer holds ``batch_ticks`` rows."""
        if self._k == self.batch_ticks:
            self._send_ticks()
            for rows in self._rows.values():
                if len(rows) >= self.batch_ticks:
                    rows.send(self.rec)
        if time.monotonic() - min(self._wall0, self._oldest) > self.max_latency_s:
            self.flush()

    def _send_ticks(self) -> None:
        k = self._k
        if not k:
            return
        index = [rr.TimeColumn(TIMELINE, duration=self._t[:k].copy())]
        offsets = np.arange(0, k * len(self.ids) + 1, len(self.ids), dtype=np.int32)
        # copies: Rerun wraps numpy memory without copying and encodes later, in its own
        # thread, by which time the next batch may be overwriting these buffers
        pos = self._pos[:k].reshape(-1, 3).copy()
        head = self._head[:k].reshape(-1)
        vec = np.zeros_like(pos)
        np.multiply(np.sin(head), self.arrow_m, out=vec[:, 0])
        np.multiply(np.cos(head), self.arrow_m, out=vec[:, 1])
        points = rr.Points3D.from_fields(positions=pos,
                                         class_ids=self._cls[:k].reshape(-1).copy())
        arrows = rr.Arrows3D.from_fields(vectors=vec)
        column = functools.partial(rr.ComponentColumn, offsets=offsets)
        self.rec.send_columns("world/uavs", index, [
            column(rr.Points3D.descriptor_positions(), points.positions),
            column(rr.Points3D.descriptor_class_ids(), points.class_ids)])
        self.rec.send_columns("world/headings", index, [  # the same converted arrays again
            column(rr.Arrows3D.descriptor_origins(), points.positions),
            column(rr.Arrows3D.descriptor_vectors(), arrows.vectors),
            column(rr.Arrows3D.descriptor_class_ids(), points.class_ids)])
        self._k = 0
        self._wall0 = np.inf

    def flush(self) -> None:
        """Send everything buffered."""
        self._send_ticks()
        for rows in self._rows.values():
            rows.send(self.rec)
        self._oldest = np.inf

    def close(self) -> Path | None:
        """Send what is buffered, end the stream and, when recording, move the complete
        ``.rrd`` into place. Returns the recording's path (None without one)."""
        try:
            self.flush()
        except BaseException:
            self.recording.abort()
            raise
        return self.recording.close()

    def abort(self) -> None:
        """End the stream without producing a recording (the temporary file is removed)."""
        self.recording.abort()



_STRIP_TYPE = rr.components.LineStrip3DBatch._ARROW_DATATYPE
_EMPTY = (np.zeros((0, 3), np.float32), np.zeros(1, np.int32))


def _strips(points: np.ndarray, offsets: np.ndarray) -> pa.Array:
    """Packed strips ((P, 3) float32 points, (m + 1,) int32 offsets) as Rerun's LineStrip3D
    Arrow array, built without a Python loop over the strips."""
    inner = pa.FixedSizeListArray.from_arrays(
        np.ascontiguousarray(points, np.float32).reshape(-1), type=_STRIP_TYPE.value_type)
    return pa.ListArray.from_arrays(pa.array(offsets, pa.int32()), inner, type=_STRIP_TYPE)

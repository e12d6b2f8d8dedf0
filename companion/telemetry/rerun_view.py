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

The recording and its sinks live in :mod:`companion.telemetry.recording`, the buffered rows and
line strips in :mod:`companion.telemetry.columns`; their public names are importable from here.
"""

from __future__ import annotations

import functools
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from companion.files import ClosedOnExit
from companion.telemetry import scene
from companion.telemetry.columns import _EMPTY, TIMELINE, _Rows, _strips
from companion.telemetry.recording import (
    APPLICATION_ID,
    DEFAULT_PORT,
    Recording,
    check_connect_url,
    check_record_path,
    default_blueprint,
    open_recording,
    spawn_viewer,
)
from companion.telemetry.scene import CycleRows, autonomy_cycle_rows, cycle_rows

__all__ = ["APPLICATION_ID", "DEFAULT_PORT", "EVENT_LEVELS", "TIMELINE", "FleetView", "Recording",
           "check_connect_url", "check_record_path", "default_blueprint", "open_recording",
           "spawn_viewer"]

#: TextLog level of each event kind (unknown kinds are INFO).
EVENT_LEVELS = {"activation": "INFO", "reorder": "INFO", "arrival": "DEBUG",
                "failure": "WARN", "failsafe": "WARN", "terrain_collision": "ERROR",
                "loss_of_separation": "ERROR"}

_PREDICTED_RGB = (150, 190, 255)
_REPLANNED_RGB = (255, 150, 0)
_CONFLICT_RGB = (255, 40, 40)
_ROUTE_RGB = (90, 110, 160)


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

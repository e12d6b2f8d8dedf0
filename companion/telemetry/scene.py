"""Pure geometry for the fleet's telemetry view: status codes, line strips, trails, meshes.

No viewer here (numpy and shapely only): :mod:`companion.telemetry.rerun_view` turns these
arrays into Rerun entities. Frame: local ENU, metres; headings are compass headings [rad].
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely

#: Vehicle status codes (the colour classes of the view), in drawing priority order below.
NOMINAL, RESOLVING, FAILSAFE, COLLIDED, ARRIVED, WAITING = range(6)
STATUS_NAMES = ("nominal", "in resolution", "failsafe", "collided", "arrived", "waiting")
#: (6, 3) uint8 sRGB colour of each status code.
STATUS_COLORS = np.array([
    [40, 170, 255],   # nominal: blue
    [255, 170, 0],    # in resolution: orange
    [230, 40, 230],   # failsafe: magenta
    [230, 30, 30],    # collided: red
    [60, 200, 80],    # arrived: green
    [150, 150, 150],  # waiting (not departed): grey
], dtype=np.uint8)


def fleet_status(n: int, *, waiting=None, resolving=None, failsafe=None, collided=None,
                 arrived=None) -> np.ndarray:
    """(N,) uint8 status code per vehicle from (N,) bool masks (None = all False).

    Precedence, highest first: collided, arrived, waiting, failsafe, in resolution, nominal.
    """
    out = np.full(n, NOMINAL, dtype=np.uint8)
    for mask, code in ((resolving, RESOLVING), (failsafe, FAILSAFE), (waiting, WAITING),
                       (arrived, ARRIVED), (collided, COLLIDED)):
        if mask is not None:
            out[np.asarray(mask, dtype=bool)] = code
    return out


def strip_arrays(traj: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sampled trajectories as packed line strips: each row's finite prefix.

    Parameters
    ----------
    traj : (n, K, 3) float
        Trajectories [m], NaN after a vehicle leaves the airspace (a NaN tail).

    Returns
    -------
    points : (P, 3) float32
        The finite prefixes, row after row [m].
    offsets : (m + 1,) int32
        Strip j is ``points[offsets[j]:offsets[j + 1]]``.
    rows : (m,) int64
        The rows of ``traj`` with at least two finite samples (the strips, in order).
    """
    traj = np.asarray(traj)
    if traj.ndim != 3 or not traj.shape[0] or traj.shape[1] < 2:
        return np.zeros((0, 3), np.float32), np.zeros(1, np.int32), np.zeros(0, np.int64)
    n, k = traj.shape[:2]
    if np.isfinite(traj[:, -1, 0]).all():  # NaN only in tails: nobody leaves (common case)
        return (traj.astype(np.float32).reshape(-1, 3),
                np.arange(0, n * k + 1, k, dtype=np.int32), np.arange(n))
    finite = np.logical_and.accumulate(np.isfinite(traj[:, :, 0]), axis=1)
    counts = finite.sum(axis=1)
    ok = counts >= 2
    rows = np.flatnonzero(ok)
    points = traj.reshape(-1, 3)[(finite & ok[:, None]).ravel()].astype(np.float32)
    offsets = np.zeros(len(rows) + 1, np.int32)
    np.cumsum(counts[rows], out=offsets[1:])
    return points, offsets, rows


def packed(strips: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(m, L, 3) equal-length strips as (m L, 3) float32 points and (m + 1,) int32 offsets."""
    m, length = strips.shape[:2]
    return (np.ascontiguousarray(strips, np.float32).reshape(-1, 3),
            np.arange(0, m * length + 1, length, dtype=np.int32))


def conflict_segments(vehicles: np.ndarray, predicted: np.ndarray, pairs: np.ndarray,
                      step: np.ndarray) -> np.ndarray:
    """(M, 2, 3) float32 segments joining each conflict pair's predicted positions at the
    conflict's first predicted sample.

    ``vehicles`` (n,) are the global indices of the rows of ``predicted`` (n, K + 1, 3) [m];
    ``pairs`` (M, 2) are global indices and ``step`` (M,) sample indices.
    """
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    if not len(pairs):
        return np.zeros((0, 2, 3), np.float32)
    rows = np.searchsorted(vehicles, pairs)
    k = np.clip(np.asarray(step, dtype=np.int64), 0, predicted.shape[1] - 1)
    seg = np.stack([predicted[rows[:, 0], k], predicted[rows[:, 1], k]], axis=1)
    return seg.astype(np.float32)


def route_strips(waypoints: np.ndarray, n_waypoints: np.ndarray) -> list[np.ndarray]:
    """Each vehicle's route as a (k_i, 3) float32 strip from (N, W, 3) padded waypoints [m]."""
    return [np.asarray(waypoints[i, :int(n)], dtype=np.float32)
            for i, n in enumerate(n_waypoints)]


def polygon_rings(geom) -> list[np.ndarray]:
    """Exterior and interior rings (k, 2) [m] of every polygon of a shapely geometry."""
    rings: list[np.ndarray] = []
    if geom is None or geom.is_empty:
        return rings
    for p in shapely.get_parts(geom):
        if isinstance(p, shapely.Polygon) and not p.is_empty:
            rings.append(np.asarray(p.exterior.coords)[:, :2])
            rings += [np.asarray(r.coords)[:, :2] for r in p.interiors]
    return rings


def at_altitude(rings: list[np.ndarray], altitude: float) -> list[np.ndarray]:
    """2D strips (k, 2) lifted to z = ``altitude`` [m] as (k, 3) float32."""
    out = []
    for r in rings:
        s = np.empty((len(r), 3), np.float32)
        s[:, :2] = r[:, :2]
        s[:, 2] = altitude
        out.append(s)
    return out


def roadmap_segments(vertices: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """(E, 2, 2) roadmap edge segments [m] from (V, 2) vertices and (E, 2) index pairs."""
    if not len(edges):
        return np.zeros((0, 2, 2))
    return np.asarray(vertices)[np.asarray(edges)][:, :, :2]


def flat_mesh(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                np.ndarray]:
    """Unwelded triangles with face normals, for flat-shaded rendering of boxy buildings.

    Parameters
    ----------
    vertices : (V, 3) float [m]
    faces : (F, 3) int vertex indices

    Returns
    -------
    positions : (3F, 3) float32 [m]; normals : (3F, 3) float32 unit;
    colors : (3F, 3) uint8, shaded by height (darker low, lighter high).
    """
    tri = np.asarray(vertices, np.float64)[np.asarray(faces)]  # (F, 3, 3)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)
    positions = tri.reshape(-1, 3).astype(np.float32)
    normals = np.repeat(n, 3, axis=0).astype(np.float32)
    z = positions[:, 2]
    span = max(float(z.max() - z.min()), 1e-9) if len(z) else 1.0
    s = ((z - (z.min() if len(z) else 0.0)) / span)[:, None]
    lo, hi = np.array([110, 115, 125], np.float32), np.array([225, 225, 230], np.float32)
    colors = (lo + (hi - lo) * np.sqrt(s)).astype(np.uint8)
    return positions, normals, colors


class TrailBuffer:
    """Ring buffer of the last ``length`` position samples of N vehicles.

    ``push`` stores one (N, 3) sample; ``strips`` returns (N, L, 3) float32, oldest first, with
    L = samples held (<= length). Pure state, no I/O.
    """

    def __init__(self, n: int, length: int) -> None:
        if length < 2:
            raise ValueError("TrailBuffer: length must be >= 2")
        self._buf = np.zeros((length, n, 3), np.float32)
        self._next = 0
        self._count = 0

    def push(self, positions: np.ndarray) -> None:
        """Store one (N, 3) sample [m]."""
        self._buf[self._next] = positions
        self._next = (self._next + 1) % len(self._buf)
        self._count = min(self._count + 1, len(self._buf))

    def __len__(self) -> int:
        return self._count

    def strips(self) -> np.ndarray:
        """(N, L, 3) float32 trails, oldest sample first."""
        length = len(self._buf)
        order = (np.arange(self._count) + (self._next - self._count)) % length
        return np.ascontiguousarray(self._buf[order].transpose(1, 0, 2))


@dataclass(frozen=True)
class CycleRows:
    """What :meth:`FleetView.log_cycle` draws of one cycle, reduced from the full
    trajectories (small, and cheap to make: it is what crosses to a
    :class:`companion.telemetry.view_process.ViewProcess` child).

    predicted, replanned : (n, k, 3) float32 every ``stride``-th sample of the trajectories
        [m] (NaN tails kept; :func:`strip_arrays` makes the strips); ``replanned_ids`` (m,)
        the names of the replanned rows
    conflicts : ((M, 2, 3) float32 segments [m], M labels) or None
    terrain : (L, 3) float32 predicted terrain-conflict points [m], or None
    """

    t: float
    predicted: np.ndarray
    conflicts: tuple[np.ndarray, list[str]] | None
    replanned: np.ndarray | None
    replanned_ids: list[str]
    terrain: np.ndarray | None


def cycle_rows(ids: Sequence[str], t: float, *, vehicles, predicted, conflicts=None,
               conflict_step=None, dt: float = 0.2, replanned=None, replanned_traj=None,
               terrain=None, terrain_step=None, stride: int | None = None) -> CycleRows:
    """Reduce one cycle (arguments as :meth:`FleetView.log_cycle`) to its drawn rows: every
    ``stride``-th predicted sample (None: one a second of the cycle's step ``dt``), the
    conflict segments and terrain points at their predicted times, the names."""
    if stride is None:
        stride = max(1, round(1.0 / dt))
    vehicles = np.asarray(vehicles, np.int64)
    pairs = None
    if conflicts is not None and len(conflicts):
        seg = conflict_segments(vehicles, predicted, conflicts, conflict_step)
        labels = [f"{ids[a]}-{ids[b]} at +{k * dt:.1f} s"  # Python ints: 5x faster
                  for (a, b), k in zip(np.asarray(conflicts).tolist(),
                                       np.asarray(conflict_step).tolist(), strict=True)]
        pairs = (seg, labels)
    new, names = None, []
    if replanned is not None and len(replanned):
        new = strided(np.asarray(replanned_traj), stride).astype(np.float32)
        names = [ids[i] for i in np.asarray(replanned).tolist()]
    hits = None
    if terrain is not None and len(terrain):
        at = np.searchsorted(vehicles, terrain)
        k = np.clip(np.asarray(terrain_step), 0, predicted.shape[1] - 1)
        hits = predicted[at, k].astype(np.float32)
    return CycleRows(float(t), strided(np.asarray(predicted), stride).astype(np.float32),
                     pairs, new, names, hits)


def autonomy_cycle_rows(ids: Sequence[str], record, stride: int | None = None) -> CycleRows:
    """:func:`cycle_rows` of a :class:`companion.autonomy.CycleRecord`."""
    return cycle_rows(ids, record.t, vehicles=record.vehicles, predicted=record.predicted,
                      conflicts=record.conflicts, conflict_step=record.conflict_step,
                      dt=record.dt, replanned=record.replanned,
                      replanned_traj=record.replanned_traj, terrain=record.terrain,
                      terrain_step=record.terrain_step, stride=stride)


def strided(traj: np.ndarray, stride: int) -> np.ndarray:
    """Every ``stride``-th sample of (n, K + 1, 3) trajectories, the last sample kept."""
    if stride == 1 or traj.ndim != 3 or traj.shape[1] <= 2:
        return traj
    if (traj.shape[1] - 1) % stride == 0:
        return traj[:, ::stride]
    return np.concatenate([traj[:, ::stride], traj[:, -1:]], axis=1)

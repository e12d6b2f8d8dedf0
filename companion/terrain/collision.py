"""Exact collision queries of moving exclusion spheres against the terrain mesh.

A *hit* is, by definition (paper section 2.2.2), any triangle within ``radius`` of the segment
swept by the sphere centre from ``p0`` to ``p1`` (distance <= radius counts: grazing is a hit).
All queries are batched: arrays in, arrays out, one compiled loop over the batch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.errors import UserError
from companion.terrain import bvh as _bvh
from companion.terrain.clean import connected_groups
from companion.terrain.mesh import Mesh


@dataclass(frozen=True)
class TerrainCollider:
    """BVH-accelerated collision and clearance queries on a cleaned mesh.

    Build with :meth:`from_mesh`. Methods accept one query ((3,) points, scalar radius) or a
    batch ((N, 3) points, scalar or (N,) radius).
    """

    bvh: _bvh.BVH
    n_groups: int

    @classmethod
    def from_mesh(cls, mesh: Mesh, leaf_size: int = _bvh.LEAF_SIZE) -> TerrainCollider:
        """Group connected triangles and build the BVH (mesh should be cleaned first)."""
        n_groups, face_group = connected_groups(mesh.faces, len(mesh.vertices))
        return cls(_bvh.build_bvh(mesh.triangles, face_group, leaf_size), n_groups)

    # -- queries ---------------------------------------------------------------------------

    def sweep_hits(
        self, p0: np.ndarray, p1: np.ndarray, radius: float | np.ndarray, *, check: bool = True
    ) -> np.ndarray:
        """Does each moving sphere touch the terrain?

        Parameters
        ----------
        p0, p1 : (N, 3) or (3,) float
            Sphere centre at the start and end of the motion [m].
        radius : float or (N,) float
            Exclusion radius [m], >= 0.
        check : bool
            Validate inputs (shapes, finiteness, radius >= 0). Inner loops that own their
            arrays ((N, 3) float64 C-contiguous, (N,) radius) pass False to skip the cost.

        Returns
        -------
        (N,) bool, or bool for a single query
        """
        if check:
            a, b, r, single = _check_sweep(p0, p1, radius)
        else:
            a, b, r, single = p0, p1, radius, False
        out = np.empty(len(a), dtype=np.bool_)
        t = self.bvh
        _bvh.sweep_any(t.node_lo, t.node_hi, t.node_left, t.node_right, t.node_start,
                       t.node_count, t.tris, t.tri_lo, t.tri_hi, a, b, r, out)
        return bool(out[0]) if single else out

    def sweep_hits_balled(self, p0: np.ndarray, p1: np.ndarray, radius: np.ndarray,
                          anchor: np.ndarray, reach: np.ndarray, cap: float) -> np.ndarray:
        """:meth:`sweep_hits` for motions that go on from where the last one ended (a
        fleet's steps), exact and cheap in the open: each query keeps a clear ball, centre
        ``anchor`` (N, 3) [m] and ``reach`` (N,) [m] (<= 0: none), updated in place. A
        motion inside its ball cannot touch the terrain and is not swept; any other is, and
        a clear one is re-anchored at its end with the distance to the nearest triangle
        (searched up to ``cap`` [m]) less its radius. A nearest query costs about three
        sweeps, so at 1 m per step a ball of 15 m pays for itself several times over.

        p0, p1 : (N, 3) float64 C-contiguous [m]; radius : (N,) float64 [m];
        anchor, reach : caller-owned state arrays, (N, 3) and (N,) float64 C-contiguous.
        Returns (N,) bool."""
        out = np.empty(len(p0), dtype=np.bool_)
        t = self.bvh
        _bvh.sweep_any_balled(t.node_lo, t.node_hi, t.node_left, t.node_right, t.node_start,
                              t.node_count, t.tris, t.tri_lo, t.tri_hi, p0, p1, radius, anchor,
                              reach, float(cap), out)
        return out

    def first_hits(
        self, p0: np.ndarray, p1: np.ndarray, radius: float | np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Earliest contact along each motion.

        Returns
        -------
        s : (N,) float64
            Fraction of the motion p0 -> p1 at first contact, in [0, 1]; NaN where no contact.
            The contact centre is ``p0 + s * (p1 - p0)``.
        face : (N,) int64
            Index (into the mesh's faces) of the triangle touched first; -1 where no contact.
        """
        a, b, r, single = _check_sweep(p0, p1, radius)
        s = np.empty(len(a))
        tri = np.empty(len(a), dtype=np.int64)
        t = self.bvh
        _bvh.sweep_first(t.node_lo, t.node_hi, t.node_left, t.node_right, t.node_start,
                         t.node_count, t.tris, t.tri_lo, t.tri_hi, a, b, r, s, tri)
        face = np.where(tri >= 0, t.face_index[np.maximum(tri, 0)], -1)
        return (float(s[0]), int(face[0])) if single else (s, face)

    def clearance(
        self, points: np.ndarray, max_distance: float = np.inf
    ) -> tuple[np.ndarray, np.ndarray]:
        """Distance from each point to the nearest triangle.

        Parameters
        ----------
        points : (N, 3) or (3,) float
            Query points [m].
        max_distance : float
            Search cap [m]; points farther than this from every triangle get ``max_distance``
            and face -1 (a cap makes open-sky queries cheap).

        Returns
        -------
        distance : (N,) float64 [m]
        face : (N,) int64, -1 where nothing lies within ``max_distance``
        """
        pts, single = _check_points(points, "points")
        if not max_distance > 0:
            raise UserError(f"max_distance: must be > 0, got {max_distance}")
        dist = np.empty(len(pts))
        tri = np.empty(len(pts), dtype=np.int64)
        t = self.bvh
        cap = float(min(max_distance, 1e300))
        _bvh.nearest(t.node_lo, t.node_hi, t.node_left, t.node_right, t.node_start,
                     t.node_count, t.tris, pts, cap, dist, tri)
        if np.isinf(max_distance):
            dist[tri < 0] = np.inf
        face = np.where(tri >= 0, t.face_index[np.maximum(tri, 0)], -1)
        return (float(dist[0]), int(face[0])) if single else (dist, face)

    def inside(self, points: np.ndarray) -> np.ndarray:
        """Is each point inside a building (a closed, outward-wound volume)?

        Casts a vertical ray upward: the first surface above a point inside a volume is a
        roof seen from below, whose outward normal points up. Open sky, or the underside of a
        floating part (skybridge, setback), means outside; where coincident faces tie (a tier's
        floor on the roof below) any up-facing one decides. Needs consistent outward winding.

        Parameters
        ----------
        points : (N, 3) or (3,) float [m]

        Returns
        -------
        (N,) bool, or bool for a single point
        """
        pts, single = _check_points(points, "points")
        result = np.empty(len(pts), dtype=np.bool_)
        t = self.bvh
        _bvh.inside_up(t.node_lo, t.node_hi, t.node_left, t.node_right, t.node_start,
                       t.node_count, t.tris, pts, result)
        return bool(result[0]) if single else result

    def naive_sweep_hits(self, p0: np.ndarray, p1: np.ndarray, radius) -> np.ndarray:
        """Same answer as :meth:`sweep_hits` by testing every triangle (paper's naive method)."""
        a, b, r, single = _check_sweep(p0, p1, radius)
        out = np.empty(len(a), dtype=np.bool_)
        _bvh.naive_any(self.bvh.tris, a, b, r, out)
        return bool(out[0]) if single else out


def _check_points(points, name: str) -> tuple[np.ndarray, bool]:
    arr = np.asarray(points, dtype=np.float64)
    single = arr.ndim == 1
    arr = np.atleast_2d(arr)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise UserError(f"{name}: must be (3,) or (N, 3), got shape {np.shape(points)}")
    if not np.isfinite(arr).all():
        bad = int(np.flatnonzero(~np.isfinite(arr).all(axis=1))[0])
        raise UserError(f"{name}: NaN/inf coordinates (first at row {bad})")
    return np.ascontiguousarray(arr), single


def _check_sweep(p0, p1, radius) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    a, single = _check_points(p0, "p0")
    b, _ = _check_points(p1, "p1")
    if a.shape != b.shape:
        raise UserError(f"p1: shape {b.shape} does not match p0 {a.shape}")
    r = np.broadcast_to(np.asarray(radius, dtype=np.float64), (len(a),))
    if not np.isfinite(r).all():
        raise UserError("radius: must be finite")
    if (r < 0).any():
        raise UserError(f"radius: must be >= 0, got {float(r.min())}")
    return a, b, np.ascontiguousarray(r), single

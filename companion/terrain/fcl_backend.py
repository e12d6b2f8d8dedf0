"""Plain python-fcl queries on the same terrain: a second, independent engine.

One ``fcl.BVHModel`` (OBBRSS) holds the whole mesh; each moving sphere is an ``fcl.Capsule``
placed along its segment. Used for cross-checks and to show the per-query cost of calling a
C++ BVH from Python one query at a time (``skylane bench collision``).
"""

from __future__ import annotations

import fcl
import numpy as np

from companion.terrain.mesh import Mesh


class FclTerrain:
    """python-fcl collision object for a mesh."""

    def __init__(self, mesh: Mesh) -> None:
        model = fcl.BVHModel()
        model.beginModel(len(mesh.vertices), len(mesh.faces))
        model.addSubModel(mesh.vertices.astype(np.float64), mesh.faces.astype(np.int32))
        model.endModel()
        self._obj = fcl.CollisionObject(model, fcl.Transform())
        self._request = fcl.CollisionRequest()

    def sweep_hits(self, p0: np.ndarray, p1: np.ndarray, radius) -> np.ndarray:
        """(N,) bool: capsule (radius, segment p0->p1) intersects the mesh, per query."""
        p0, p1 = np.atleast_2d(p0), np.atleast_2d(p1)
        r = np.broadcast_to(np.asarray(radius, dtype=float), (len(p0),))
        out = np.empty(len(p0), dtype=bool)
        for i in range(len(p0)):
            capsule = fcl.CollisionObject(fcl.Capsule(r[i], 1.0), fcl.Transform())
            centre = 0.5 * (p0[i] + p1[i])
            axis = p1[i] - p0[i]
            length = float(np.linalg.norm(axis))
            if length > 0:
                capsule = fcl.CollisionObject(fcl.Capsule(r[i], length),
                                              fcl.Transform(_rotation_z_to(axis / length), centre))
            else:
                capsule = fcl.CollisionObject(fcl.Sphere(r[i]), fcl.Transform(centre))
            result = fcl.CollisionResult()
            out[i] = fcl.collide(capsule, self._obj, self._request, result) > 0
        return out

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """(N,) float: distance from each point to the mesh (fcl distance query)."""
        pts = np.atleast_2d(points)
        out = np.empty(len(pts))
        req = fcl.DistanceRequest()
        for i, p in enumerate(pts):
            probe = fcl.CollisionObject(fcl.Sphere(1e-9), fcl.Transform(p))
            out[i] = fcl.distance(probe, self._obj, req, fcl.DistanceResult()) + 1e-9
        return out


def _rotation_z_to(u: np.ndarray) -> np.ndarray:
    """(3, 3) rotation taking +z to the unit vector ``u`` (fcl capsules lie along z)."""
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(z, u)
    c = float(u @ z)
    if np.linalg.norm(v) < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx * (1.0 / (1.0 + c))

"""Brute-force reference answers for testing and benchmarking the BVH queries.

Deliberately independent of :mod:`companion.terrain._kernels`: plain numpy over *every*
triangle (an axis-aligned box prefilter that is exact, then exact distances), with different
formulations — point-triangle distance as "plane if the projection is inside, else nearest
edge", and segment-segment distance as "interior critical point, else an end point against the
other segment". Slow by design; use on samples.
"""

from __future__ import annotations

import numpy as np

from companion.terrain.mesh import Mesh


def _point_segment_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from points p to segments ab; all (M, 3), broadcastable."""
    ab = b - a
    denom = np.einsum("ij,ij->i", ab, ab)
    t = np.where(denom > 0, np.einsum("ij,ij->i", p - a, ab) / np.where(denom > 0, denom, 1), 0)
    t = np.clip(t, 0.0, 1.0)
    return np.linalg.norm(a + t[:, None] * ab - p, axis=1)


def point_triangle_distance(p: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Distance from points to triangles.

    Parameters
    ----------
    p : (M, 3) float
    tris : (M, 3, 3) float

    Returns
    -------
    (M,) float64 [m]
    """
    a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
    n = np.cross(b - a, c - a)
    nn = np.einsum("ij,ij->i", n, n)
    safe = np.where(nn > 0, nn, 1.0)
    h = np.einsum("ij,ij->i", p - a, n) / safe
    proj = p - h[:, None] * n
    inside = nn > 0
    for u, v in ((a, b), (b, c), (c, a)):
        inside &= np.einsum("ij,ij->i", np.cross(v - u, proj - u), n) >= 0
    plane = np.abs(h) * np.sqrt(nn)
    edges = np.minimum.reduce([_point_segment_dist(p, a, b), _point_segment_dist(p, b, c),
                               _point_segment_dist(p, c, a)])
    return np.where(inside, plane, edges)


def _segment_segment_dist(p0, p1, q0, q1) -> np.ndarray:
    """Distance between segments p0p1 and q0q1, all (M, 3)."""
    best = np.minimum.reduce([
        _point_segment_dist(p0, q0, q1), _point_segment_dist(p1, q0, q1),
        _point_segment_dist(q0, p0, p1), _point_segment_dist(q1, p0, p1),
    ])
    u, v, w = p1 - p0, q1 - q0, p0 - q0
    a = np.einsum("ij,ij->i", u, u)
    b = np.einsum("ij,ij->i", u, v)
    c = np.einsum("ij,ij->i", v, v)
    d = np.einsum("ij,ij->i", u, w)
    e = np.einsum("ij,ij->i", v, w)
    den = a * c - b * b
    ok = den > 1e-12 * np.maximum(a * c, 1e-300)
    dd = np.where(ok, den, 1.0)
    s = (b * e - c * d) / dd
    t = (a * e - b * d) / dd
    interior = ok & (s > 0) & (s < 1) & (t > 0) & (t < 1)
    gap = np.linalg.norm(w + s[:, None] * u - t[:, None] * v, axis=1)
    return np.where(interior, np.minimum(gap, best), best)


def segment_triangle_distance(p0: np.ndarray, p1: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Distance between segments and triangles.

    Parameters
    ----------
    p0, p1 : (M, 3) float
        Segment end points.
    tris : (M, 3, 3) float

    Returns
    -------
    (M,) float64
    """
    a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
    n = np.cross(b - a, c - a)
    h0 = np.einsum("ij,ij->i", p0 - a, n)
    h1 = np.einsum("ij,ij->i", p1 - a, n)
    crosses = ((h0 < 0) & (h1 > 0)) | ((h0 > 0) & (h1 < 0))
    s = np.where(crosses, h0 / np.where(crosses, h0 - h1, 1.0), 0.0)
    q = p0 + s[:, None] * (p1 - p0)
    inside = crosses.copy()
    for u, v in ((a, b), (b, c), (c, a)):
        inside &= np.einsum("ij,ij->i", np.cross(v - u, q - u), n) >= 0
    dist = np.minimum.reduce([
        point_triangle_distance(p0, tris), point_triangle_distance(p1, tris),
        _segment_segment_dist(p0, p1, a, b), _segment_segment_dist(p0, p1, b, c),
        _segment_segment_dist(p0, p1, c, a),
    ])
    return np.where(inside, 0.0, dist)


def brute_force_sweep_hits(mesh: Mesh, p0: np.ndarray, p1: np.ndarray, radius) -> np.ndarray:
    """Reference for :meth:`TerrainCollider.sweep_hits` over every triangle.

    Parameters
    ----------
    p0, p1 : (N, 3) float
    radius : float or (N,) float

    Returns
    -------
    (N,) bool
    """
    # Triangles sorted by their lowest x: a query box can only meet triangles whose lowest x
    # lies in [box xmin - widest triangle, box xmax], a contiguous window; inside it every
    # triangle's box is tested. Exact, and ~10x less work than masking all triangles.
    tris = mesh.triangles
    tlo, thi = tris.min(axis=1), tris.max(axis=1)
    by_x = np.argsort(tlo[:, 0], kind="stable")
    tris, tlo, thi = tris[by_x], tlo[by_x], thi[by_x]
    widest = float((thi[:, 0] - tlo[:, 0]).max())
    p0, p1 = np.atleast_2d(p0), np.atleast_2d(p1)
    r = np.broadcast_to(np.asarray(radius, dtype=float), (len(p0),))
    out = np.zeros(len(p0), dtype=bool)
    for i in range(len(p0)):
        lo = np.minimum(p0[i], p1[i]) - r[i]
        hi = np.maximum(p0[i], p1[i]) + r[i]
        w0 = np.searchsorted(tlo[:, 0], lo[0] - widest, side="left")
        w1 = np.searchsorted(tlo[:, 0], hi[0], side="right")
        box = ((tlo[w0:w1] <= hi) & (thi[w0:w1] >= lo)).all(axis=1)
        cand = w0 + np.flatnonzero(box)
        if len(cand):
            m = len(cand)
            d = segment_triangle_distance(np.broadcast_to(p0[i], (m, 3)),
                                          np.broadcast_to(p1[i], (m, 3)), tris[cand])
            out[i] = bool((d <= r[i]).any())
    return out


def brute_force_clearance(mesh: Mesh, points: np.ndarray) -> np.ndarray:
    """Reference for :meth:`TerrainCollider.clearance`: (N,) distance to the nearest triangle."""
    tris = mesh.triangles
    pts = np.atleast_2d(points)
    return np.array([
        point_triangle_distance(np.broadcast_to(p, (len(tris), 3)), tris).min() for p in pts
    ])

"""Scalar geometric kernels, compiled with numba: distances between points, segments and triangles.

Everything here works on plain float64 scalars and small arrays so the BVH traversal in
:mod:`companion.terrain.bvh` can call it without allocation. Formulas follow Ericson,
*Real-Time Collision Detection* (2005), sections 5.1.5 (point-triangle) and 5.1.9
(segment-segment). Units are whatever the caller uses (metres in Skylane).
"""

from __future__ import annotations

import numpy as np
from numba import njit

_EPS = 1e-300  # guards divisions by squared lengths of degenerate edges


@njit(cache=True, nogil=True, inline="always")
def _dot(ax, ay, az, bx, by, bz):
    return ax * bx + ay * by + az * bz


@njit(cache=True, nogil=True)
def point_triangle_dist2(px, py, pz, tri):
    """Squared distance from point p to triangle ``tri`` ((3, 3) float64 corners)."""
    ax, ay, az = tri[0, 0], tri[0, 1], tri[0, 2]
    abx, aby, abz = tri[1, 0] - ax, tri[1, 1] - ay, tri[1, 2] - az
    acx, acy, acz = tri[2, 0] - ax, tri[2, 1] - ay, tri[2, 2] - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = _dot(abx, aby, abz, apx, apy, apz)
    d2 = _dot(acx, acy, acz, apx, apy, apz)
    if d1 <= 0.0 and d2 <= 0.0:  # vertex region A
        return _dot(apx, apy, apz, apx, apy, apz)
    bpx, bpy, bpz = px - tri[1, 0], py - tri[1, 1], pz - tri[1, 2]
    d3 = _dot(abx, aby, abz, bpx, bpy, bpz)
    d4 = _dot(acx, acy, acz, bpx, bpy, bpz)
    if d3 >= 0.0 and d4 <= d3:  # vertex region B
        return _dot(bpx, bpy, bpz, bpx, bpy, bpz)
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:  # edge region AB
        v = d1 / (d1 - d3)
        qx, qy, qz = apx - v * abx, apy - v * aby, apz - v * abz
        return _dot(qx, qy, qz, qx, qy, qz)
    cpx, cpy, cpz = px - tri[2, 0], py - tri[2, 1], pz - tri[2, 2]
    d5 = _dot(abx, aby, abz, cpx, cpy, cpz)
    d6 = _dot(acx, acy, acz, cpx, cpy, cpz)
    if d6 >= 0.0 and d5 <= d6:  # vertex region C
        return _dot(cpx, cpy, cpz, cpx, cpy, cpz)
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:  # edge region AC
        w = d2 / (d2 - d6)
        qx, qy, qz = apx - w * acx, apy - w * acy, apz - w * acz
        return _dot(qx, qy, qz, qx, qy, qz)
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:  # edge region BC
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        bcx, bcy, bcz = tri[2, 0] - tri[1, 0], tri[2, 1] - tri[1, 1], tri[2, 2] - tri[1, 2]
        qx, qy, qz = bpx - w * bcx, bpy - w * bcy, bpz - w * bcz
        return _dot(qx, qy, qz, qx, qy, qz)
    denom = va + vb + vc  # interior: distance to the plane
    if denom <= _EPS:
        return _dot(apx, apy, apz, apx, apy, apz)
    v = vb / denom
    w = vc / denom
    qx = apx - v * abx - w * acx
    qy = apy - v * aby - w * acy
    qz = apz - v * abz - w * acz
    return _dot(qx, qy, qz, qx, qy, qz)


@njit(cache=True, nogil=True)
def segment_segment_dist2(p, d1, q, d2):
    """Squared distance and parameters between segments p + s*d1 and q + t*d2, s, t in [0, 1].

    Returns
    -------
    (dist2, s, t)
    """
    rx, ry, rz = p[0] - q[0], p[1] - q[1], p[2] - q[2]
    a = d1[0] * d1[0] + d1[1] * d1[1] + d1[2] * d1[2]
    e = d2[0] * d2[0] + d2[1] * d2[1] + d2[2] * d2[2]
    f = d2[0] * rx + d2[1] * ry + d2[2] * rz
    if a <= _EPS and e <= _EPS:
        s = 0.0
        t = 0.0
    elif a <= _EPS:
        s = 0.0
        t = min(max(f / e, 0.0), 1.0)
    else:
        c = d1[0] * rx + d1[1] * ry + d1[2] * rz
        if e <= _EPS:
            t = 0.0
            s = min(max(-c / a, 0.0), 1.0)
        else:
            b = d1[0] * d2[0] + d1[1] * d2[1] + d1[2] * d2[2]
            denom = a * e - b * b
            s = min(max((b * f - c * e) / denom, 0.0), 1.0) if denom > 0.0 else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                t = 0.0
                s = min(max(-c / a, 0.0), 1.0)
            elif t > 1.0:
                t = 1.0
                s = min(max((b - c) / a, 0.0), 1.0)
    dx = rx + s * d1[0] - t * d2[0]
    dy = ry + s * d1[1] - t * d2[1]
    dz = rz + s * d1[2] - t * d2[2]
    return dx * dx + dy * dy + dz * dz, s, t


@njit(cache=True, nogil=True)
def segment_triangle_dist2(p0, d, tri):
    """Squared distance between segment p0 + s*d (s in [0, 1]) and a triangle, and the s of it.

    The minimum is either zero where the segment pierces the triangle, or is attained at a
    segment end point against the triangle, or between the segment and a triangle edge
    (coplanar overlaps are covered by the end point and edge cases).

    Returns
    -------
    (dist2, s)
        Squared distance and the segment parameter of (one) closest point.
    """
    ax, ay, az = tri[0, 0], tri[0, 1], tri[0, 2]
    e1x, e1y, e1z = tri[1, 0] - ax, tri[1, 1] - ay, tri[1, 2] - az
    e2x, e2y, e2z = tri[2, 0] - ax, tri[2, 1] - ay, tri[2, 2] - az
    nx = e1y * e2z - e1z * e2y
    ny = e1z * e2x - e1x * e2z
    nz = e1x * e2y - e1y * e2x
    h0 = nx * (p0[0] - ax) + ny * (p0[1] - ay) + nz * (p0[2] - az)
    h1 = h0 + nx * d[0] + ny * d[1] + nz * d[2]
    if (h0 < 0.0 < h1) or (h1 < 0.0 < h0):
        # proper crossing of the plane: inside the triangle means distance 0
        s = h0 / (h0 - h1)
        qx = p0[0] + s * d[0] - ax
        qy = p0[1] + s * d[1] - ay
        qz = p0[2] + s * d[2] - az
        # barycentric signs via the normal: inside iff all sub-triangle normals agree with n
        c1 = _dot(nx, ny, nz, e1y * qz - e1z * qy, e1z * qx - e1x * qz, e1x * qy - e1y * qx)
        c2 = _dot(nx, ny, nz, qy * e2z - qz * e2y, qz * e2x - qx * e2z, qx * e2y - qy * e2x)
        if c1 >= 0.0 and c2 >= 0.0:
            bx, by, bz = tri[2, 0] - tri[1, 0], tri[2, 1] - tri[1, 1], tri[2, 2] - tri[1, 2]
            rx, ry, rz = qx - e1x, qy - e1y, qz - e1z
            c3 = _dot(nx, ny, nz, by * rz - bz * ry, bz * rx - bx * rz, bx * ry - by * rx)
            if c3 >= 0.0:
                return 0.0, s
    best = point_triangle_dist2(p0[0], p0[1], p0[2], tri)
    best_s = 0.0
    end2 = point_triangle_dist2(p0[0] + d[0], p0[1] + d[1], p0[2] + d[2], tri)
    if end2 < best:
        best, best_s = end2, 1.0
    edge = np.empty(3)
    for k in range(3):
        j = (k + 1) % 3
        edge[0] = tri[j, 0] - tri[k, 0]
        edge[1] = tri[j, 1] - tri[k, 1]
        edge[2] = tri[j, 2] - tri[k, 2]
        dist2, s, _ = segment_segment_dist2(p0, d, tri[k], edge)
        if dist2 < best:
            best, best_s = dist2, s
    return best, best_s


@njit(cache=True, nogil=True)
def first_contact(p0, d, tri, r2, s_max):
    """Earliest s in [0, s_max] with dist(p0 + s*d, tri)^2 <= r2, or -1.0 if none.

    The distance from a point moving on a line to a convex set is convex in s, so the contact
    set is one interval; its left end is found by bisection on the monotone part, to ~1e-15
    relative — exact for any practical purpose and free of the special cases of an analytic
    swept-sphere solution.
    """
    if point_triangle_dist2(p0[0], p0[1], p0[2], tri) <= r2:
        return 0.0
    dd = np.empty(3)
    dd[0], dd[1], dd[2] = d[0] * s_max, d[1] * s_max, d[2] * s_max
    dist2, s_star = segment_triangle_dist2(p0, dd, tri)
    if dist2 > r2:
        return -1.0
    lo, hi = 0.0, s_star * s_max  # f(lo) > r, f(hi) <= r
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        if point_triangle_dist2(p0[0] + mid * d[0], p0[1] + mid * d[1], p0[2] + mid * d[2],
                                tri) <= r2:
            hi = mid
        else:
            lo = mid
    return hi

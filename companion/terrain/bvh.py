"""Bounding volume hierarchy over a triangle mesh, and its batched queries (numba).

The hierarchy follows the paper (section 2.2.2): groups of connected triangles get bounding
volumes that are arranged in a BVH (the *group level*); below each group a second BVH splits the
group's triangles into leaves of a few triangles (the *triangle level*), so a large group (a
whole city block) does not cost a linear scan. Both levels live in one flat node array.

Queries are exact: bounding-box tests only ever discard what cannot be within reach, and every
surviving triangle is decided by an exact distance (:mod:`companion.terrain._kernels`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from companion.terrain._kernels import first_contact, point_triangle_dist2, segment_triangle_dist2

LEAF_SIZE = 4
_STACK = 128  # traversal depth bound; median splits give depth ~ log2(F) + log2(G) < 64


@dataclass(frozen=True)
class BVH:
    """Flat two-level BVH; triangles stored in traversal order.

    Attributes
    ----------
    node_lo, node_hi : (N, 3) float64
        Node bounding boxes [m].
    node_left, node_right : (N,) int64
        Child node indices, -1 for leaves.
    node_start, node_count : (N,) int64
        Leaf triangle range ``[start, start + count)`` into the ordered triangle arrays.
    tris : (F, 3, 3) float64
        Triangle corners in BVH order [m].
    tri_lo, tri_hi : (F, 3) float64
        Per-triangle bounding boxes in BVH order [m].
    face_index : (F,) int64
        Original face index of each ordered triangle.
    group_nodes : int
        Nodes in the group level (a tree over the connected-triangle groups).
    """

    node_lo: np.ndarray
    node_hi: np.ndarray
    node_left: np.ndarray
    node_right: np.ndarray
    node_start: np.ndarray
    node_count: np.ndarray
    tris: np.ndarray
    tri_lo: np.ndarray
    tri_hi: np.ndarray
    face_index: np.ndarray
    group_nodes: int

    @property
    def n_nodes(self) -> int:
        """Total number of nodes (both levels)."""
        return len(self.node_lo)


def build_bvh(triangles: np.ndarray, face_group: np.ndarray, leaf_size: int = LEAF_SIZE) -> BVH:
    """Build the two-level BVH.

    Parameters
    ----------
    triangles : (F, 3, 3) float64
        Corner coordinates of each face [m].
    face_group : (F,) int
        Connected-group label of each face, 0 .. G-1.
    leaf_size : int
        Maximum triangles per leaf.
    """
    tris = np.ascontiguousarray(triangles, dtype=np.float64)
    lo, hi = tris.min(axis=1), tris.max(axis=1)
    # triangles sorted by group, so each group is a contiguous range
    order = np.argsort(face_group, kind="stable").astype(np.int64)
    n_groups = int(face_group.max()) + 1
    counts = np.bincount(face_group, minlength=n_groups)
    gstart = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    glo = np.full((n_groups, 3), np.inf)
    ghi = np.full((n_groups, 3), -np.inf)
    np.minimum.at(glo, face_group, lo)
    np.maximum.at(ghi, face_group, hi)

    cap = 2 * len(tris) + 2 * n_groups
    nodes = _alloc(cap)
    gorder = np.arange(n_groups, dtype=np.int64)
    n_nodes = _build(gorder, 0.5 * (glo + ghi), glo, ghi, 0, n_groups, 1, 0, 1, *nodes)
    group_nodes = n_nodes
    tri_cent = 0.5 * (lo + hi)
    n_nodes = _expand_groups(order, tri_cent, lo, hi, gorder, gstart, leaf_size, group_nodes,
                             n_nodes, *nodes)
    lo_o, hi_o = lo[order], hi[order]
    return BVH(
        *(a[:n_nodes].copy() for a in nodes),
        tris=np.ascontiguousarray(tris[order]),
        tri_lo=np.ascontiguousarray(lo_o),
        tri_hi=np.ascontiguousarray(hi_o),
        face_index=order,
        group_nodes=group_nodes,
    )


def _alloc(cap: int):
    return (
        np.zeros((cap, 3)),
        np.zeros((cap, 3)),
        np.full(cap, -1, dtype=np.int64),
        np.full(cap, -1, dtype=np.int64),
        np.zeros(cap, dtype=np.int64),
        np.zeros(cap, dtype=np.int64),
    )


@njit(cache=True, nogil=True)
def _build(order, cent, lo, hi, start, end, leaf_size, root, n_nodes,
           nlo, nhi, left, right, nstart, ncount):
    """Median-split build of the subtree for items ``order[start:end]`` rooted at ``root``.

    Nodes are appended from index ``n_nodes``; returns the new node count.
    """
    stack = np.empty((_STACK * 2, 3), dtype=np.int64)
    sp = 0
    stack[0, 0], stack[0, 1], stack[0, 2] = root, start, end
    sp = 1
    while sp > 0:
        sp -= 1
        node, s, e = stack[sp, 0], stack[sp, 1], stack[sp, 2]
        clo = np.full(3, np.inf)
        chi = np.full(3, -np.inf)
        for k in range(3):
            nlo[node, k] = np.inf
            nhi[node, k] = -np.inf
        for i in range(s, e):
            it = order[i]
            for k in range(3):
                nlo[node, k] = min(nlo[node, k], lo[it, k])
                nhi[node, k] = max(nhi[node, k], hi[it, k])
                clo[k] = min(clo[k], cent[it, k])
                chi[k] = max(chi[k], cent[it, k])
        left[node] = -1
        right[node] = -1
        nstart[node] = s
        ncount[node] = e - s
        if e - s <= leaf_size:
            continue
        axis = 0
        for k in range(1, 3):
            if chi[k] - clo[k] > chi[axis] - clo[axis]:
                axis = k
        seg = order[s:e].copy()
        keys = np.empty(e - s)
        for i in range(e - s):
            keys[i] = cent[seg[i], axis]
        perm = np.argsort(keys, kind="mergesort")
        for i in range(e - s):
            order[s + i] = seg[perm[i]]
        mid = (s + e) // 2
        left[node] = n_nodes
        right[node] = n_nodes + 1
        ncount[node] = 0
        stack[sp, 0], stack[sp, 1], stack[sp, 2] = n_nodes, s, mid
        stack[sp + 1, 0], stack[sp + 1, 1], stack[sp + 1, 2] = n_nodes + 1, mid, e
        sp += 2
        n_nodes += 2
    return n_nodes


@njit(cache=True, nogil=True)
def _expand_groups(order, cent, lo, hi, gorder, gstart, leaf_size, group_nodes, n_nodes,
                   nlo, nhi, left, right, nstart, ncount):
    """Turn every group-level leaf (one group) into the root of that group's triangle tree."""
    for node in range(group_nodes):
        if left[node] == -1:
            g = gorder[nstart[node]]
            n_nodes = _build(order, cent, lo, hi, gstart[g], gstart[g + 1], leaf_size, node,
                             n_nodes, nlo, nhi, left, right, nstart, ncount)
    return n_nodes


# ----------------------------------------------------------------------------------------------
# queries


@njit(cache=True, nogil=True)
def sweep_any(bvh_lo, bvh_hi, left, right, nstart, ncount, tris, tlo, thi, p0, p1, radius, out):
    """For each query i: does the sphere of radius[i] moving p0[i] -> p1[i] touch a triangle?

    Writes ``out[i]`` (bool). Exits at the first triangle found within reach.
    """
    stack = np.empty(_STACK, dtype=np.int64)
    d = np.empty(3)
    qlo = np.empty(3)
    qhi = np.empty(3)
    for q in range(p0.shape[0]):
        r = radius[q]
        r2 = r * r
        for k in range(3):
            d[k] = p1[q, k] - p0[q, k]
            qlo[k] = min(p0[q, k], p1[q, k]) - r
            qhi[k] = max(p0[q, k], p1[q, k]) + r
        hit = False
        sp = 1
        stack[0] = 0
        while sp > 0 and not hit:
            sp -= 1
            n = stack[sp]
            if (bvh_lo[n, 0] > qhi[0] or bvh_hi[n, 0] < qlo[0] or bvh_lo[n, 1] > qhi[1]
                    or bvh_hi[n, 1] < qlo[1] or bvh_lo[n, 2] > qhi[2] or bvh_hi[n, 2] < qlo[2]):
                continue
            if left[n] >= 0:
                stack[sp] = left[n]
                stack[sp + 1] = right[n]
                sp += 2
                continue
            for t in range(nstart[n], nstart[n] + ncount[n]):
                if (tlo[t, 0] > qhi[0] or thi[t, 0] < qlo[0] or tlo[t, 1] > qhi[1]
                        or thi[t, 1] < qlo[1] or tlo[t, 2] > qhi[2] or thi[t, 2] < qlo[2]):
                    continue
                dist2, _ = segment_triangle_dist2(p0[q], d, tris[t])
                if dist2 <= r2:
                    hit = True
                    break
        out[q] = hit


@njit(cache=True, nogil=True)
def sweep_first(bvh_lo, bvh_hi, left, right, nstart, ncount, tris, tlo, thi, p0, p1, radius,
                out_s, out_tri):
    """Earliest contact parameter s in [0, 1] along p0 -> p1 (``out_s``, NaN if none) and the
    ordered triangle index touched first (``out_tri``, -1 if none).

    Once a contact at s is known the query box shrinks to the segment [0, s], so the rest of the
    traversal only looks at what could be touched earlier.
    """
    stack = np.empty(_STACK, dtype=np.int64)
    d = np.empty(3)
    qlo = np.empty(3)
    qhi = np.empty(3)
    for q in range(p0.shape[0]):
        r = radius[q]
        r2 = r * r
        for k in range(3):
            d[k] = p1[q, k] - p0[q, k]
            qlo[k] = min(p0[q, k], p1[q, k]) - r
            qhi[k] = max(p0[q, k], p1[q, k]) + r
        best = 2.0
        best_t = -1
        sp = 1
        stack[0] = 0
        while sp > 0:
            sp -= 1
            n = stack[sp]
            if (bvh_lo[n, 0] > qhi[0] or bvh_hi[n, 0] < qlo[0] or bvh_lo[n, 1] > qhi[1]
                    or bvh_hi[n, 1] < qlo[1] or bvh_lo[n, 2] > qhi[2] or bvh_hi[n, 2] < qlo[2]):
                continue
            if left[n] >= 0:
                stack[sp] = left[n]
                stack[sp + 1] = right[n]
                sp += 2
                continue
            for t in range(nstart[n], nstart[n] + ncount[n]):
                if (tlo[t, 0] > qhi[0] or thi[t, 0] < qlo[0] or tlo[t, 1] > qhi[1]
                        or thi[t, 1] < qlo[1] or tlo[t, 2] > qhi[2] or thi[t, 2] < qlo[2]):
                    continue
                s = first_contact(p0[q], d, tris[t], r2, min(best, 1.0))
                if s >= 0.0 and (s < best or (s == best and t < best_t)):
                    best = s
                    best_t = t
                    for k in range(3):  # shrink the query box to the part before the hit
                        e = p0[q, k] + s * d[k]
                        qlo[k] = min(p0[q, k], e) - r
                        qhi[k] = max(p0[q, k], e) + r
        out_s[q] = best if best_t >= 0 else np.nan
        out_tri[q] = best_t


@njit(cache=True, nogil=True)
def nearest(bvh_lo, bvh_hi, left, right, nstart, ncount, tris, points, max_dist, out_d, out_tri):
    """Distance from each point to the nearest triangle (capped at ``max_dist``), and which.

    Depth-first with the nearer child first; a node is skipped when its box is farther than
    the best distance so far.
    """
    stack = np.empty(_STACK, dtype=np.int64)
    for q in range(points.shape[0]):
        px, py, pz = points[q, 0], points[q, 1], points[q, 2]
        best2 = max_dist * max_dist
        best_t = -1
        sp = 1
        stack[0] = 0
        while sp > 0:
            sp -= 1
            n = stack[sp]
            if _box_dist2(bvh_lo, bvh_hi, n, px, py, pz) > best2:
                continue
            if left[n] >= 0:
                a, b = left[n], right[n]
                if _box_dist2(bvh_lo, bvh_hi, a, px, py, pz) < _box_dist2(bvh_lo, bvh_hi, b,
                                                                           px, py, pz):
                    a, b = b, a
                stack[sp] = a  # farther child below, nearer child on top
                stack[sp + 1] = b
                sp += 2
                continue
            for t in range(nstart[n], nstart[n] + ncount[n]):
                d2 = point_triangle_dist2(px, py, pz, tris[t])
                if d2 < best2 or (d2 == best2 and best_t < 0):
                    best2 = d2
                    best_t = t
        out_d[q] = np.sqrt(best2) if best_t >= 0 else max_dist
        out_tri[q] = best_t


@njit(cache=True, nogil=True)
def sweep_any_balled(bvh_lo, bvh_hi, left, right, nstart, ncount, tris, tlo, thi, p0, p1,
                     radius, anchor, reach, cap, out):
    """:func:`sweep_any`, skipping each query whose motion stays inside its clear ball:
    both ends nearer than ``reach[q]`` to ``anchor[q]`` (a ball is convex, so the whole
    motion is then inside it, and every point of it is more than radius[q] from every
    triangle). Every other query is swept and, when clear, re-anchored at its end:
    anchor[q] = p1[q], reach[q] = the distance to the nearest triangle (capped at ``cap``)
    minus radius[q]. ``anchor`` (N, 3) and ``reach`` (N,) are updated in place; a reach
    <= 0 means no ball."""
    one = np.empty(1, dtype=np.bool_)
    dist = np.empty(1)
    tri = np.empty(1, dtype=np.int64)
    for q in range(p0.shape[0]):
        r2 = reach[q] * reach[q]
        if reach[q] > 0.0:
            da = db = 0.0
            for k in range(3):
                da += (p0[q, k] - anchor[q, k]) ** 2
                db += (p1[q, k] - anchor[q, k]) ** 2
            if da < r2 and db < r2:
                out[q] = False
                continue
        sweep_any(bvh_lo, bvh_hi, left, right, nstart, ncount, tris, tlo, thi, p0[q:q + 1],
                  p1[q:q + 1], radius[q:q + 1], one)
        out[q] = one[0]
        if one[0]:
            reach[q] = 0.0
            continue
        nearest(bvh_lo, bvh_hi, left, right, nstart, ncount, tris, p1[q:q + 1], cap, dist, tri)
        for k in range(3):
            anchor[q, k] = p1[q, k]
        reach[q] = dist[0] - radius[q]


@njit(cache=True, nogil=True, inline="always")
def _box_dist2(lo, hi, n, px, py, pz):
    dx = max(lo[n, 0] - px, 0.0, px - hi[n, 0])
    dy = max(lo[n, 1] - py, 0.0, py - hi[n, 1])
    dz = max(lo[n, 2] - pz, 0.0, pz - hi[n, 2])
    return dx * dx + dy * dy + dz * dz


@njit(cache=True, nogil=True)
def naive_any(tris, p0, p1, radius, out):
    """The paper's naive approach: test every triangle for every query (for benchmarks)."""
    d = np.empty(3)
    for q in range(p0.shape[0]):
        r2 = radius[q] * radius[q]
        for k in range(3):
            d[k] = p1[q, k] - p0[q, k]
        hit = False
        for t in range(tris.shape[0]):
            dist2, _ = segment_triangle_dist2(p0[q], d, tris[t])
            if dist2 <= r2:
                hit = True
                break
        out[q] = hit


@njit(cache=True, nogil=True)
def inside_up(bvh_lo, bvh_hi, left, right, nstart, ncount, tris, points, out):
    """Vertical-ray inside test: ``out[i]`` is True when the lowest surface above points[i]
    includes an up-facing triangle (a roof seen from below, i.e. the point is inside a volume).

    Faces at the same lowest height all count, so a setback tier's floor lying exactly on the
    roof below it does not hide that roof. Vertical faces are parallel to the ray and skipped;
    points on a triangle's edge count as under it (inclusive).
    """
    stack = np.empty(_STACK, dtype=np.int64)
    for q in range(points.shape[0]):
        px, py, pz = points[q, 0], points[q, 1], points[q, 2]
        best = np.inf
        up = False
        sp = 1
        stack[0] = 0
        while sp > 0:
            sp -= 1
            n = stack[sp]
            if (bvh_lo[n, 0] > px or bvh_hi[n, 0] < px or bvh_lo[n, 1] > py
                    or bvh_hi[n, 1] < py or bvh_hi[n, 2] < pz or bvh_lo[n, 2] > best):
                continue
            if left[n] >= 0:
                stack[sp] = left[n]
                stack[sp + 1] = right[n]
                sp += 2
                continue
            for t in range(nstart[n], nstart[n] + ncount[n]):
                ax, ay, az = tris[t, 0, 0], tris[t, 0, 1], tris[t, 0, 2]
                e1x, e1y = tris[t, 1, 0] - ax, tris[t, 1, 1] - ay
                e2x, e2y = tris[t, 2, 0] - ax, tris[t, 2, 1] - ay
                nz = e1x * e2y - e1y * e2x  # z of the (unnormalised) normal = 2 * signed area
                if nz == 0.0:
                    continue
                qx, qy = px - ax, py - ay
                u = (qx * e2y - qy * e2x) / nz  # barycentric coordinates in the x/y projection
                w = (e1x * qy - e1y * qx) / nz
                if u < 0.0 or w < 0.0 or u + w > 1.0:
                    continue
                z = az + u * (tris[t, 1, 2] - az) + w * (tris[t, 2, 2] - az)
                if z < pz:
                    continue
                if z < best - 1e-9:
                    best = z
                    up = nz > 0.0
                elif z <= best + 1e-9 and nz > 0.0:
                    up = True
        out[q] = up

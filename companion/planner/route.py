"""Route queries on a roadmap: connect start and goal, search, alternatives, waypoints.

Paper mode returns the shortest roadmap path as flown waypoints (every Voronoi vertex on it).
Improved mode (beyond the paper) makes routes flyable for the vehicle's turn: chain costs grow
where the clearance is below the turn radius, the polyline is straightened wherever a chord
keeps a clearance margin (few long legs instead of zig-zags), and corners whose fly-by turn
does not fit are cut (:func:`make_flyable`).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import shapely

from companion.planner.obstacles import ObstacleMap
from companion.planner.roadmap import Roadmap
from companion.planner.search import astar

#: Nearest roadmap vertices tried for a visible connection (doubling up to 8x if none is).
CONNECT_CANDIDATES = 12


@dataclass(frozen=True)
class RouteRequest:
    """One start->goal query on one map (x/y only; the altitude is the map's).

    Attributes
    ----------
    start, goal : (2,) float64 [m]
    turn_radius : float
        Vehicle turn radius v^2 / (g tan phi_max) [m], used by the improved mode.
    """

    start: np.ndarray
    goal: np.ndarray
    turn_radius: float = 0.0


def connections(roadmap: Roadmap, omap: ObstacleMap, point: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """Visible roadmap vertices from ``point`` (2,) and their straight distances [m]."""
    n = len(roadmap.vertices)
    k = min(CONNECT_CANDIDATES, n)
    while k:
        dist, idx = roadmap.tree.query(point, k=k)
        idx, dist = np.atleast_1d(idx), np.atleast_1d(dist)
        ok = omap.segments_clear(np.broadcast_to(point, (len(idx), 2)), roadmap.vertices[idx])
        if ok.any() or k >= min(n, 8 * CONNECT_CANDIDATES):
            return idx[ok], dist[ok]
        k = min(2 * k, n)
    return np.zeros(0, dtype=np.int64), np.zeros(0)


def _entries(roadmap: Roadmap, verts: np.ndarray, dist: np.ndarray):
    """Junction entry points (junction, cost, via-vertex) for visible vertices."""
    junction, cost, vertex = [], [], []
    for v, d in zip(verts, dist, strict=True):
        j = roadmap.vertex_junction[v]
        if j >= 0:
            junction.append(j)
            cost.append(d)
            vertex.append(v)
            continue
        c = roadmap.vertex_chain[v]
        off = roadmap.vertex_offset[v]
        a, b = roadmap.chain_ends[c]
        junction += [a, b]
        cost += [d + off, d + roadmap.chain_length[c] - off]
        vertex += [v, v]
    return np.array(junction, np.int64), np.array(cost), np.array(vertex, np.int64)


def _chain_part(roadmap: Roadmap, v: int, junction: int) -> np.ndarray:
    """Vertices from chain-interior (or junction) vertex ``v`` to the end at ``junction``."""
    if roadmap.vertex_junction[v] >= 0:
        return np.array([v])
    c = roadmap.vertex_chain[v]
    seq = roadmap.chain_vertices(c)
    i = int(np.flatnonzero(seq == v)[0])
    return seq[i:] if roadmap.chain_ends[c, 1] == junction else seq[: i + 1][::-1]


def shortest_paths(roadmap: Roadmap, omap: ObstacleMap, req: RouteRequest, weight: np.ndarray,
                   count: int, penalty: float = 1.0) -> list[np.ndarray]:
    """Up to ``count`` distinct x/y polylines (K, 2) start -> goal, shortest first
    (the first ``count`` of :func:`iter_shortest_paths`)."""
    return list(itertools.islice(iter_shortest_paths(roadmap, omap, req, weight, penalty), count))


def iter_shortest_paths(roadmap: Roadmap, omap: ObstacleMap, req: RouteRequest,
                        weight: np.ndarray, penalty: float = 1.0):
    """Distinct x/y polylines (K, 2) start -> goal, shortest first, each searched only when
    asked for (a planner that flies the first one clear never pays for the rest).

    Alternatives come from penalising the chains of every path found by ``penalty`` (x(1+p))
    and searching again; a repeat of an earlier chain sequence ends the search: the
    alternatives are then exhausted.
    """
    s_vert, s_dist = connections(roadmap, omap, req.start)
    g_vert, g_dist = connections(roadmap, omap, req.goal)
    if not len(s_vert) or not len(g_vert):
        return
    src, src_cost, src_via = _entries(roadmap, s_vert, s_dist)
    dst, dst_cost, dst_via = _entries(roadmap, g_vert, g_dist)
    xy = roadmap.vertices[roadmap.junctions]
    w = weight.copy()
    seen: set[tuple[int, ...]] = set()
    while True:
        total, path, chains = astar(roadmap.adj_ptr, roadmap.adj_node, roadmap.adj_chain, w, xy,
                                    src, src_cost, dst, dst_cost, req.goal)
        if not np.isfinite(total):
            break
        key = tuple(chains.tolist()) + (int(path[0]), int(path[-1]))
        if key in seen:
            break
        seen.add(key)
        yield _expand(roadmap, req, path, chains, src, src_cost, src_via, dst, dst_cost,
                      dst_via, weight)
        w[chains] *= 1.0 + penalty
        if not len(chains):  # entry == exit junction: penalise its neighbourhood instead
            break


def _expand(roadmap, req, path, chains, src, src_cost, src_via, dst, dst_cost, dst_via, weight):
    first, last = path[0], path[-1]
    k_in = np.flatnonzero(src == first)
    v_in = src_via[k_in[np.argmin(src_cost[k_in])]]
    k_out = np.flatnonzero(dst == last)
    v_out = dst_via[k_out[np.argmin(dst_cost[k_out])]]
    seq = [_chain_part(roadmap, v_in, first)]
    for a, c in zip(path[:-1], chains, strict=True):
        vs = roadmap.chain_vertices(c)
        seq.append(vs if roadmap.chain_ends[c, 0] == a else vs[::-1])
    seq.append(_chain_part(roadmap, v_out, last)[::-1])
    verts = np.concatenate(seq)
    keep = np.r_[True, verts[1:] != verts[:-1]]
    pts = roadmap.vertices[verts[keep]]
    return np.vstack([req.start, pts, req.goal])


def paper_weights(roadmap: Roadmap) -> np.ndarray:
    """Chain costs of the paper's planner: plain length [m]."""
    return roadmap.chain_length.copy()


def turn_aware_weights(roadmap: Roadmap, turn_radius: float, gain: float = 2.0) -> np.ndarray:
    """Chain costs of the improved mode: length x (1 + gain x shortfall), where shortfall is
    how far the chain's clearance falls below the turn radius, relative to it (0..1)."""
    if turn_radius <= 0:
        return roadmap.chain_length.copy()
    short = np.clip((turn_radius - roadmap.chain_clearance) / turn_radius, 0.0, 1.0)
    return roadmap.chain_length * (1.0 + gain * short)


def straighten(omap: ObstacleMap, polyline: np.ndarray, margin: float) -> np.ndarray:
    """Fewest-legs version of ``polyline`` (K, 2) whose chords stay ``margin`` m clear.

    Recursive chord splitting (Douglas-Peucker driven by visibility instead of distance): a
    chord that is clear of the obstacles grown by ``margin`` replaces the vertices under it;
    otherwise split at the vertex farthest from the chord.
    """
    if len(polyline) <= 2:
        return polyline
    polyline = simplify(omap, polyline)  # far fewer vertices, same corridor: fewer chord tests
    guard = omap.grown(margin)
    keep = np.zeros(len(polyline), dtype=bool)
    keep[[0, -1]] = True
    stack = [(0, len(polyline) - 1)]
    while stack:
        i, j = stack.pop()
        if j - i < 2:
            continue
        chord = shapely.LineString(polyline[[i, j]])
        # both ends are in the (convex) map box, so clear of the grown obstacles means free
        if not guard.intersects(chord):
            continue
        a, b = polyline[i], polyline[j]
        seg = polyline[i + 1:j]
        ab = b - a
        den = max(float(ab @ ab), 1e-12)
        t = np.clip((seg - a) @ ab / den, 0, 1)
        far = i + 1 + int(np.argmax(np.linalg.norm(a + t[:, None] * ab - seg, axis=1)))
        keep[far] = True
        stack += [(i, far), (far, j)]
    return polyline[keep]


def polyline_length(p: np.ndarray) -> float:
    """Length of a (K, 2) polyline [m]."""
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def _fillets(p: np.ndarray, radius: float, steps: int = 8):
    """Fly-by geometry of every interior corner of polyline p (K, 2).

    Returns turn angles (K-2,), tangent distances R tan(turn / 2) (K-2,), and the fillet arcs
    as (K-2, steps + 1, 2) points (a straight stub where the turn is ~0).
    """
    a, b, c = p[:-2], p[1:-1], p[2:]
    u = b - a
    w = c - b
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-12)
    w /= np.maximum(np.linalg.norm(w, axis=1, keepdims=True), 1e-12)
    cross = u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0]
    turn = np.abs(np.arctan2(cross, np.einsum("ij,ij->i", u, w)))
    d = radius * np.tan(0.5 * np.minimum(turn, 2.8))
    t_in, t_out = b - d[:, None] * u, b + d[:, None] * w
    # quadratic Bezier between the tangent points: within a few % of the circular fillet
    s = np.linspace(0.0, 1.0, steps + 1)[None, :, None]
    arc = (1 - s) ** 2 * t_in[:, None] + 2 * s * (1 - s) * b[:, None] + s**2 * t_out[:, None]
    return turn, d, arc


def make_flyable(omap: ObstacleMap, polyline: np.ndarray, radius: float, lead_in: float
                 ) -> np.ndarray:
    """Drop corners a vehicle with turn radius ``radius`` [m] cannot fly, where it can.

    A corner is unflyable when its fly-by tangent distance R tan(turn/2) does not fit in the
    adjacent legs (shared with the next corner; the first leg also needs ``lead_in`` metres to
    settle) or when its fillet arc leaves free space. Such a vertex is removed if the chord
    joining its neighbours stays in free space; repeated until nothing changes.
    """
    p = polyline
    for _ in range(len(polyline)):
        if len(p) <= 2:
            break
        turn, d, arc = _fillets(p, radius)
        legs = np.linalg.norm(np.diff(p, axis=0), axis=1)
        need_before = np.r_[lead_in, d[:-1]] + d  # leg i (into corner i) carries both ends
        need_after = d + np.r_[d[1:], 0.0]
        short = (legs[:-1] < need_before) | (legs[1:] < need_after)
        arcs_ok = shapely.contains(omap.free, shapely.linestrings(arc))
        bad = np.flatnonzero(short | ~arcs_ok)
        if not len(bad):
            break
        chords_ok = omap.segments_clear(p[bad], p[bad + 2])
        if not chords_ok.any():
            break
        # drop several at once, sharpest first, never two neighbours in one pass
        taken = np.zeros(len(turn) + 2, dtype=bool)
        drop = []
        for k in bad[chords_ok][np.argsort(-turn[bad[chords_ok]], kind="stable")]:
            if not (taken[k] or taken[k + 2]):
                taken[k + 1] = True
                drop.append(k)
        p = np.delete(p, np.array(drop) + 1, axis=0)
    return p


def simplify(omap: ObstacleMap, polyline: np.ndarray, tolerance: float = 1.0) -> np.ndarray:
    """Douglas-Peucker simplification of a roadmap polyline that stays in free space.

    Voronoi paths carry a vertex every few metres, mostly collinear; dropping them keeps the
    shape (within ``tolerance`` m) and makes corner analysis cheap. Halves the tolerance until
    the simplified line is in free space (the original always is).
    """
    tol = tolerance
    while tol > 0.05:
        out = shapely.get_coordinates(shapely.simplify(shapely.LineString(polyline), tol))
        if len(out) >= 2 and shapely.contains(omap.free, shapely.LineString(out)):
            return out
        tol *= 0.5
    return polyline

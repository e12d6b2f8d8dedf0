"""Maximum-clearance roadmap: the Voronoi diagram of the obstacle boundaries (paper Fig. 13).

The free region's boundary (inflated obstacles and the map edge) is sampled every ``spacing``
metres; the Voronoi ridges between samples of *different* boundary parts (or far-apart samples
of one part, e.g. across a courtyard or a U-shaped block) are equidistant from the obstacles on
either side, which is the maximum-clearance skeleton of the free space. Ridges are kept only
where they lie entirely in free space; each records its clearance. Chains of degree-2 vertices
are contracted into single edges so route searches visit only the junctions.
"""

from __future__ import annotations

from dataclasses import dataclass

import networkx as nx
import numpy as np
import shapely
from numba import njit
from scipy.spatial import Voronoi, cKDTree

from companion.planner.obstacles import ObstacleMap

#: Boundary sampling distance [m]: clearances are exact to about half of it.
SPACING_M = 8.0


@dataclass(frozen=True)
class Roadmap:
    """Voronoi roadmap and its contracted junction graph.

    Attributes
    ----------
    vertices : (V, 2) float64
        Roadmap vertices [m].
    edges : (E, 2) int64
        Vertex pairs of the kept Voronoi ridges.
    clearance : (E,) float64
        Distance from each ridge to the nearest boundary sample [m] (beyond the inflation).
    junctions : (J,) int64
        Vertices of degree != 2 (the contracted graph's nodes).
    vertex_junction : (V,) int64
        Junction index of a vertex, -1 for chain-interior vertices.
    chain_ends : (C, 2) int64
        Junction indices at both ends of each chain (contracted edge).
    chain_length, chain_clearance : (C,) float64
        Length [m] and smallest clearance [m] of each chain.
    chain_ptr : (C + 1,) int64; chain_seq : (S,) int64
        Vertices of chain c in order from its first to its second end:
        ``chain_seq[chain_ptr[c]:chain_ptr[c + 1]]``.
    vertex_chain : (V,) int64; vertex_offset : (V,) float64
        For chain-interior vertices: their chain and distance from its first end [m].
    adj_ptr, adj_node, adj_chain : int64 arrays
        CSR adjacency of the junction graph (neighbour junction and chain of each entry).
    tree : cKDTree
        Nearest-vertex index over ``vertices``.
    """

    vertices: np.ndarray
    edges: np.ndarray
    clearance: np.ndarray
    junctions: np.ndarray
    vertex_junction: np.ndarray
    chain_ends: np.ndarray
    chain_length: np.ndarray
    chain_clearance: np.ndarray
    chain_ptr: np.ndarray
    chain_seq: np.ndarray
    vertex_chain: np.ndarray
    vertex_offset: np.ndarray
    adj_ptr: np.ndarray
    adj_node: np.ndarray
    adj_chain: np.ndarray
    tree: cKDTree

    def graph(self) -> nx.Graph:
        """The contracted roadmap as a networkx graph (junction ids; chain length/clearance)."""
        g = nx.Graph()
        for c, (a, b) in enumerate(self.chain_ends):
            if not g.has_edge(a, b) or g[a][b]["length"] > self.chain_length[c]:
                g.add_edge(int(a), int(b), length=float(self.chain_length[c]),
                           clearance=float(self.chain_clearance[c]), chain=c)
        for j, v in enumerate(self.junctions):
            if j in g:
                g.nodes[j]["xy"] = tuple(self.vertices[v])
        return g

    def chain_vertices(self, c: int) -> np.ndarray:
        """Vertex ids of chain ``c`` from its first end to its second."""
        return self.chain_seq[self.chain_ptr[c]:self.chain_ptr[c + 1]]


def build_roadmap(omap: ObstacleMap, spacing: float = SPACING_M) -> Roadmap:
    """Voronoi roadmap of the free space of ``omap``."""
    rings = shapely.get_parts(shapely.boundary(shapely.segmentize(omap.free, spacing)))
    rings = shapely.get_parts(rings)  # MultiLineString boundaries -> single rings
    coords, ring = shapely.get_coordinates(rings, return_index=True)
    # drop each ring's closing point (it repeats the first)
    last = np.r_[ring[1:] != ring[:-1], True]
    sites, site_ring = coords[~last], ring[~last]
    vor = Voronoi(sites)
    rv = np.asarray(vor.ridge_vertices)
    rp = vor.ridge_points
    finite = (rv >= 0).all(axis=1)
    far = np.linalg.norm(sites[rp[:, 0]] - sites[rp[:, 1]], axis=1) > 2.5 * spacing
    cand = np.flatnonzero(finite & ((site_ring[rp[:, 0]] != site_ring[rp[:, 1]]) | far))
    pv = vor.vertices
    a, b = pv[rv[cand, 0]], pv[rv[cand, 1]]
    ok = shapely.contains(omap.free, shapely.linestrings(np.stack([a, b], axis=1)))
    cand, a, b = cand[ok], a[ok], b[ok]
    clearance = _point_segment_distance(sites[rp[cand, 0]], a, b)
    used, inverse = np.unique(rv[cand].ravel(), return_inverse=True)
    edges = inverse.reshape(-1, 2).astype(np.int64)
    vertices = np.ascontiguousarray(pv[used])
    length = np.linalg.norm(vertices[edges[:, 1]] - vertices[edges[:, 0]], axis=1)
    return _contract(vertices, edges, length, clearance)


def _point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    den = np.einsum("ij,ij->i", ab, ab)
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.where(den > 0, den, 1.0), 0.0, 1.0)
    return np.linalg.norm(a + t[:, None] * ab - p, axis=1)


def _contract(vertices, edges, length, clearance) -> Roadmap:
    nv = len(vertices)
    # CSR adjacency of the full roadmap (both directions)
    src = np.concatenate([edges[:, 0], edges[:, 1]])
    dst = np.concatenate([edges[:, 1], edges[:, 0]])
    eid = np.concatenate([np.arange(len(edges)), np.arange(len(edges))])
    order = np.argsort(src, kind="stable")
    ptr = np.zeros(nv + 1, dtype=np.int64)
    np.add.at(ptr, src + 1, 1)
    ptr = np.cumsum(ptr)
    nbr, nbr_edge = dst[order].astype(np.int64), eid[order].astype(np.int64)
    degree = np.diff(ptr)
    junction = np.flatnonzero(degree != 2)
    vertex_junction = np.full(nv, -1, dtype=np.int64)
    vertex_junction[junction] = np.arange(len(junction))
    ends, ptr_c, seq, c_len, c_clr = _walk_chains(ptr, nbr, nbr_edge, vertex_junction, length,
                                                  clearance)
    vertex_chain = np.full(nv, -1, dtype=np.int64)
    vertex_offset = np.zeros(nv)
    for c in range(len(ends)):  # interior vertices and their distance along the chain
        vs = seq[ptr_c[c]:ptr_c[c + 1]]
        steps = np.linalg.norm(np.diff(vertices[vs], axis=0), axis=1)
        vertex_chain[vs[1:-1]] = c
        vertex_offset[vs[1:-1]] = np.cumsum(steps)[:-1]
    # junction-graph CSR
    j_src = np.concatenate([ends[:, 0], ends[:, 1]])
    j_dst = np.concatenate([ends[:, 1], ends[:, 0]])
    j_chain = np.concatenate([np.arange(len(ends)), np.arange(len(ends))])
    o = np.argsort(j_src, kind="stable")
    adj_ptr = np.zeros(len(junction) + 1, dtype=np.int64)
    np.add.at(adj_ptr, j_src + 1, 1)
    adj_ptr = np.cumsum(adj_ptr)
    return Roadmap(vertices, edges, clearance, junction, vertex_junction, ends, c_len, c_clr,
                   ptr_c, seq, vertex_chain, vertex_offset, adj_ptr, j_dst[o].astype(np.int64),
                   j_chain[o].astype(np.int64), cKDTree(vertices))


@njit(cache=True, nogil=True)
def _walk_chains(ptr, nbr, nbr_edge, vertex_junction, length, clearance):
    """Follow every degree-2 run from a junction to the next junction.

    Returns chain end junctions (C, 2), chain CSR (ptr, seq), lengths and min clearances.
    Closed loops made only of degree-2 vertices (no junction) are not reachable from any
    junction and are dropped.
    """
    n_edges = len(length)
    seen = np.zeros(n_edges, dtype=np.bool_)
    ends = []
    c_ptr = [0]
    seq = []
    c_len = []
    c_clr = []
    nv = len(ptr) - 1
    for v0 in range(nv):
        if vertex_junction[v0] < 0:
            continue
        for k in range(ptr[v0], ptr[v0 + 1]):
            e = nbr_edge[k]
            if seen[e]:
                continue
            seen[e] = True
            seq.append(v0)
            total = length[e]
            low = clearance[e]
            cur = nbr[k]
            while vertex_junction[cur] < 0:
                seq.append(cur)
                # degree 2: continue through the other edge
                a = ptr[cur]
                nxt_k = a if nbr_edge[a] != e else a + 1
                e = nbr_edge[nxt_k]
                seen[e] = True
                total += length[e]
                low = min(low, clearance[e])
                cur = nbr[nxt_k]
            seq.append(cur)
            ends.append((vertex_junction[v0], vertex_junction[cur]))
            c_ptr.append(len(seq))
            c_len.append(total)
            c_clr.append(low)
    n = len(ends)
    out_ends = np.empty((n, 2), dtype=np.int64)
    for i in range(n):
        out_ends[i, 0], out_ends[i, 1] = ends[i]
    return (out_ends, np.array(c_ptr, dtype=np.int64), np.array(seq, dtype=np.int64),
            np.array(c_len), np.array(c_clr))

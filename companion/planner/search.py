"""A* over the contracted roadmap (numba): many entry points in, many exit points out."""

from __future__ import annotations

import heapq

import numpy as np
from numba import njit


# one numba kernel (74 lines): the heap loop reads best as a whole, and a helper call per
# relaxed edge would slow every route query
@njit(cache=True, nogil=True)
def astar(adj_ptr, adj_node, adj_chain, weight, xy, src, src_cost, dst, dst_cost, goal_xy):
    """Cheapest path from any source junction to any target junction, plus entry/exit costs.

    Parameters
    ----------
    adj_ptr, adj_node, adj_chain : int64 arrays
        CSR junction graph; entry k links to junction adj_node[k] through chain adj_chain[k].
    weight : (C,) float64
        Cost of each chain (length, possibly penalised) [m].
    xy : (J, 2) float64
        Junction positions [m] for the straight-line heuristic (admissible when chain costs
        are at least their straight-line length).
    src, src_cost : (S,) junctions and the cost of reaching them from the start [m].
    dst, dst_cost : (T,) junctions and the cost from them to the goal [m].
    goal_xy : (2,) float64

    Returns
    -------
    total : float
        Best total cost [m] (inf when no path).
    path : (P,) int64
        Junctions from entry to exit.
    chains : (P - 1,) int64
        Chain taken between consecutive junctions.
    """
    n = len(adj_ptr) - 1
    g = np.full(n, np.inf)
    parent = np.full(n, -1, dtype=np.int64)
    via = np.full(n, -1, dtype=np.int64)
    exit_cost = np.full(n, np.inf)
    for k in range(len(dst)):
        exit_cost[dst[k]] = min(exit_cost[dst[k]], dst_cost[k])
    heap = [(0.0, np.int64(0))]
    heap.pop()
    for k in range(len(src)):
        j = src[k]
        if src_cost[k] < g[j]:
            g[j] = src_cost[k]
            h = np.hypot(xy[j, 0] - goal_xy[0], xy[j, 1] - goal_xy[1])
            heapq.heappush(heap, (g[j] + h, j))
    best = np.inf
    best_node = -1
    closed = np.zeros(n, dtype=np.bool_)
    while len(heap) > 0:
        f, u = heapq.heappop(heap)
        if f >= best:
            break
        if closed[u]:
            continue
        closed[u] = True
        if g[u] + exit_cost[u] < best:
            best = g[u] + exit_cost[u]
            best_node = u
        for k in range(adj_ptr[u], adj_ptr[u + 1]):
            v = adj_node[k]
            cand = g[u] + weight[adj_chain[k]]
            if cand < g[v]:
                g[v] = cand
                parent[v] = u
                via[v] = adj_chain[k]
                h = np.hypot(xy[v, 0] - goal_xy[0], xy[v, 1] - goal_xy[1])
                heapq.heappush(heap, (cand + h, v))
    if best_node < 0:
        return np.inf, np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    rev = [best_node]
    rev_c = []
    u = best_node
    while parent[u] >= 0 and g[u] < _entry_cost(u, src, src_cost):
        rev_c.append(via[u])
        u = parent[u]
        rev.append(u)
    path = np.array(rev[::-1], dtype=np.int64)
    chains = np.array(rev_c[::-1], dtype=np.int64) if len(rev_c) else np.zeros(0, np.int64)
    return best, path, chains


@njit(cache=True, nogil=True)
def _entry_cost(u, src, src_cost):
    """Cost of entering the graph directly at junction u (inf if u is not a source)."""
    c = np.inf
    for k in range(len(src)):
        if src[k] == u:
            c = min(c, src_cost[k])
    return c

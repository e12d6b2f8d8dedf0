"""Conflict detection on predicted trajectories (and on instantaneous positions).

UAV-UAV: exclusion spheres overlapping at the same time. Trajectories are sampled every dt and
taken as straight between samples; the closest approach of two vehicles within a sample interval
is exact for that piecewise-linear motion. A sort-and-sweep broad phase on each trajectory's
bounding box keeps 100-250 vehicles cheap. UAV-terrain: the predicted segments as swept spheres
against the mesh (the BVH queries).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from companion.model import PHI_MAX, G
from companion.terrain.collision import TerrainCollider


@njit(cache=True, nogil=True)
def overlap_pairs(p: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(M, 2) index pairs (i < j) whose spheres overlap now: |p_i - p_j| < r_i + r_j.

    p : (N, 3) positions [m]; r : (N,) radii [m]. Sort-and-sweep along x: after sorting, only
    neighbours closer in x than r_i + max(r) can overlap, so the cost is O(N log N + pairs).
    """
    n = p.shape[0]
    order = np.argsort(p[:, 0])
    r_max = r.max() if n else 0.0
    out = np.empty((16, 2), dtype=np.int64)
    m = 0
    for a in range(n):
        i = order[a]
        for b in range(a + 1, n):
            j = order[b]
            dx = p[j, 0] - p[i, 0]
            if dx >= r[i] + r_max:
                break
            reach = r[i] + r[j]
            dy = p[i, 1] - p[j, 1]
            dz = p[i, 2] - p[j, 2]
            if dx * dx + dy * dy + dz * dz < reach * reach:
                if m == out.shape[0]:
                    grown = np.empty((2 * m, 2), dtype=np.int64)
                    grown[:m] = out
                    out = grown
                out[m, 0], out[m, 1] = min(i, j), max(i, j)
                m += 1
    return out[:m]


@njit(cache=True, nogil=True)
def trajectory_boxes(traj, reach):
    """Axis-aligned bounds (lo, hi), each (N, 3) [m], of each predicted trajectory (N, K + 1,
    3) grown by ``reach`` (N,) [m], NaN samples skipped (+inf / -inf for none): two
    piecewise-linear paths that come within reach_i + reach_j have overlapping boxes."""
    n = traj.shape[0]
    lo = np.full((n, 3), np.inf)
    hi = np.full((n, 3), -np.inf)
    for i in range(n):
        for k in range(traj.shape[1]):
            if np.isnan(traj[i, k, 0]):
                continue
            for d in range(3):
                lo[i, d] = min(lo[i, d], traj[i, k, d] - reach[i])
                hi[i, d] = max(hi[i, d], traj[i, k, d] + reach[i])
    return lo, hi


@njit(cache=True, nogil=True)
def _first_close(a, b, reach2):
    """First sample interval k in which piecewise-linear a and b come within sqrt(reach2)."""
    for k in range(a.shape[0] - 1):
        if np.isnan(a[k, 0]) or np.isnan(b[k, 0]):
            continue
        d0x, d0y, d0z = a[k, 0] - b[k, 0], a[k, 1] - b[k, 1], a[k, 2] - b[k, 2]
        if d0x * d0x + d0y * d0y + d0z * d0z < reach2:
            return k
        if np.isnan(a[k + 1, 0]) or np.isnan(b[k + 1, 0]):
            continue
        ex = a[k + 1, 0] - b[k + 1, 0] - d0x
        ey = a[k + 1, 1] - b[k + 1, 1] - d0y
        ez = a[k + 1, 2] - b[k + 1, 2] - d0z
        ee = ex * ex + ey * ey + ez * ez
        s = 0.0 if ee == 0.0 else min(max(-(d0x * ex + d0y * ey + d0z * ez) / ee, 0.0), 1.0)
        cx, cy, cz = d0x + s * ex, d0y + s * ey, d0z + s * ez
        if cx * cx + cy * cy + cz * cz < reach2:
            return k
    return -1


@njit(cache=True, nogil=True)
def trajectory_conflicts(traj, radius, margin):
    """All pairs of predicted trajectories that come closer than r_i + r_j + margin.

    Parameters
    ----------
    traj : (N, K + 1, 3) float64
        Predicted positions (NaN where a vehicle is absent) [m].
    radius : (N,) float64 [m]
    margin : float [m]

    Returns
    -------
    pairs : (M, 2) int64, i < j
    first : (M,) int64
        First sample interval of the conflict (time t0 + first * dt).
    """
    n = traj.shape[0]
    half = radius + 0.5 * margin
    lo, hi = trajectory_boxes(traj, half)
    order = np.argsort(lo[:, 0])
    pairs = []
    first = []
    for a in range(n):
        i = order[a]
        if not np.isfinite(lo[i, 0]):
            continue
        for b in range(a + 1, n):
            j = order[b]
            if lo[j, 0] > hi[i, 0]:
                break
            if lo[j, 1] > hi[i, 1] or lo[i, 1] > hi[j, 1] or lo[j, 2] > hi[i, 2] \
                    or lo[i, 2] > hi[j, 2]:
                continue
            reach = radius[i] + radius[j] + margin
            k = _first_close(traj[i], traj[j], reach * reach)
            if k >= 0:
                pairs.append((min(i, j), max(i, j)))
                first.append(k)
    out = np.empty((len(pairs), 2), dtype=np.int64)
    for m in range(len(pairs)):
        out[m, 0], out[m, 1] = pairs[m]
    return out, np.array(first, dtype=np.int64)


@njit(cache=True, nogil=True)
def first_conflict_with(own, own_radius, others, other_radius, margin):
    """First sample interval where trajectory ``own`` (K + 1, 3) meets any of ``others``
    (M, K + 1, 3), or -1."""
    best = -1
    for m in range(others.shape[0]):
        reach = own_radius + other_radius[m] + margin
        k = _first_close(own, others[m], reach * reach)
        if k >= 0 and (best < 0 or k < best):
            best = k
    return best


@njit(cache=True, nogil=True)
def first_conflicts_near(trajs, own_radius, others, other_radius, active, lo, hi, margin):
    """(C,) first sample interval at which each trajectory of ``trajs`` (C, K + 1, 3) comes
    closer than own_radius + r_m + margin [m] to a row m of ``others`` (M, K + 1, 3) in force
    (``active`` (M,)), -1 if none. Only rows whose bounds ``lo``, ``hi`` (M, 3) (each grown by
    r_m + margin / 2, :func:`trajectory_boxes`) meet the trajectory's own bounds grown by
    own_radius + margin / 2 are tested: the same answer as testing all of them."""
    n_c, k1 = trajs.shape[0], trajs.shape[1]
    out = np.full(n_c, -1, dtype=np.int64)
    grow = own_radius + 0.5 * margin
    for c in range(n_c):
        clo = np.full(3, np.inf)
        chi = np.full(3, -np.inf)
        for k in range(k1):
            if np.isnan(trajs[c, k, 0]):
                continue
            for d in range(3):
                clo[d] = min(clo[d], trajs[c, k, d] - grow)
                chi[d] = max(chi[d], trajs[c, k, d] + grow)
        if not np.isfinite(clo[0]):
            continue
        best = -1
        for m in range(others.shape[0]):
            if not active[m]:
                continue
            if lo[m, 0] > chi[0] or hi[m, 0] < clo[0] or lo[m, 1] > chi[1] or \
                    hi[m, 1] < clo[1] or lo[m, 2] > chi[2] or hi[m, 2] < clo[2]:
                continue
            reach = own_radius + other_radius[m] + margin
            k = _first_close(trajs[c], others[m], reach * reach)
            if k >= 0 and (best < 0 or k < best):
                best = k
        out[c] = best
    return out


def chord_margin(params: np.ndarray, dt: float) -> np.ndarray:
    """(N,) how far a path flown at up to full bank can bulge off the chord between two
    samples ``dt`` [s] apart [m]: the sagitta k L^2 / 8 of an arc of length L = v dt with
    curvature k <= g tan(phi_max) / v^2, i.e. g tan(phi_max) dt^2 / 8 at any speed.
    params : (N, 8) model parameters."""
    return G * np.tan(params[:, PHI_MAX]) * dt * dt / 8.0


def terrain_conflicts(collider: TerrainCollider, traj: np.ndarray, radius: np.ndarray
                      ) -> np.ndarray:
    """(N,) first sample interval whose swept segment touches the terrain, -1 if none.

    traj : (N, K + 1, 3) predicted positions [m]; radius : (N,) exclusion radii [m].
    """
    n, k1, _ = traj.shape
    a = traj[:, :-1].reshape(-1, 3)
    b = traj[:, 1:].reshape(-1, 3)
    r = np.repeat(radius, k1 - 1)
    ok = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1)
    hit = np.zeros(len(a), dtype=bool)
    if ok.any():
        hit[ok] = collider.sweep_hits(np.ascontiguousarray(a[ok]), np.ascontiguousarray(b[ok]),
                                      np.ascontiguousarray(r[ok]), check=False)
    hit = hit.reshape(n, k1 - 1)
    return np.where(hit.any(axis=1), hit.argmax(axis=1), -1)


def clusters(n: int, pairs: np.ndarray, singles: np.ndarray) -> list[list[int]]:
    """Connected groups of vehicles linked by conflict pairs, plus lone terrain conflicts.

    Returns sorted lists of vehicle indices, each cluster sorted (index = priority order).
    """
    parent = list(range(n))

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    members = set(int(s) for s in singles)
    for a, b in pairs:
        members.update((int(a), int(b)))
        ra, rb = find(int(a)), find(int(b))
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    groups: dict[int, list[int]] = {}
    for m in sorted(members):
        groups.setdefault(find(m), []).append(m)
    return sorted(groups.values())

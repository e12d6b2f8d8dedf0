"""Benchmarks behind ``skylane bench``: pure functions returning JSON-ready dicts."""

from __future__ import annotations

import time

import numpy as np

from companion.terrain.fcl_backend import FclTerrain
from companion.terrain.reference import brute_force_sweep_hits
from companion.terrain.terrain import Terrain


def sample_sweeps(
    bounds: np.ndarray, n: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The collision benchmark's query mix.

    Start points uniform over the terrain's x/y extent at altitudes 30-200 m; 1-2 s of flight
    at 10-20 m/s in a uniformly random heading with a flight-path angle within +-15 deg;
    exclusion radius 2-5 m.

    Returns
    -------
    p0, p1 : (n, 3) float64 [m]
    radius : (n,) float64 [m]
    """
    lo, hi = bounds
    p0 = np.column_stack([rng.uniform(lo[0], hi[0], n), rng.uniform(lo[1], hi[1], n),
                          rng.uniform(30.0, 200.0, n)])
    heading = rng.uniform(0.0, 2 * np.pi, n)
    gamma = np.deg2rad(rng.uniform(-15.0, 15.0, n))
    length = rng.uniform(10.0, 20.0, n) * rng.uniform(1.0, 2.0, n)
    step = np.column_stack([np.cos(gamma) * np.cos(heading), np.cos(gamma) * np.sin(heading),
                            np.sin(gamma)]) * length[:, None]
    return p0, p0 + step, rng.uniform(2.0, 5.0, n)


def _rate(fn, n: int, repeats: int = 1) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return n / best


def collision_benchmark(
    terrain: Terrain,
    queries: int = 1_000_000,
    seed: int = 0,
    brute_samples: int = 2_000,
    fcl_samples: int = 5_000,
    naive_samples: int = 50,
) -> dict:
    """Throughput of moving-sphere queries: BVH vs the naive all-triangle scan vs python-fcl.

    Exactness is checked against the independent brute-force reference on ``brute_samples``
    of the queries (``misses_vs_bruteforce`` counts hits the BVH missed, ``false_hits`` the
    opposite; both must be 0). All engines run single-threaded on one core.
    """
    rng = np.random.default_rng(seed)
    p0, p1, r = sample_sweeps(terrain.mesh.bounds(), queries, rng)
    col = terrain.collider
    col.sweep_hits(p0[:8], p1[:8], r[:8])  # compile / warm caches outside the timing
    col.first_hits(p0[:8], p1[:8], r[:8])
    hits = col.sweep_hits(p0, p1, r)
    rate = _rate(lambda: col.sweep_hits(p0, p1, r), queries, repeats=3)
    first_rate = _rate(lambda: col.first_hits(p0, p1, r), queries)
    clear_n = min(queries, 100_000)
    col.clearance(p0[:8], 50.0)
    clear_rate = _rate(lambda: col.clearance(p0[:clear_n], 50.0), clear_n)

    nb = min(brute_samples, queries)
    ref = brute_force_sweep_hits(terrain.mesh, p0[:nb], p1[:nb], r[:nb])
    misses = int((ref & ~hits[:nb]).sum())
    false_hits = int((~ref & hits[:nb]).sum())

    nn = min(naive_samples, queries)
    naive_rate = _rate(lambda: col.naive_sweep_hits(p0[:nn], p1[:nn], r[:nn]), nn)

    nf = min(fcl_samples, queries)
    fcl = FclTerrain(terrain.mesh)
    fcl_hits = np.empty(nf, dtype=bool)

    def run_fcl():
        fcl_hits[:] = fcl.sweep_hits(p0[:nf], p1[:nf], r[:nf])

    fcl_rate = _rate(run_fcl, nf)
    return {
        "benchmark": "collision",
        "terrain": terrain.mesh.source,
        "faces": len(terrain.mesh.faces),
        "queries": queries,
        "hit_fraction": round(float(hits.mean()), 6),
        "queries_per_s": round(rate),
        "first_hit_queries_per_s": round(first_rate),
        "clearance_queries_per_s": round(clear_rate),
        "naive_queries_per_s": round(naive_rate, 2),
        "fcl_queries_per_s": round(fcl_rate),
        "speedup_vs_naive": round(rate / naive_rate, 1),
        "speedup_vs_fcl": round(rate / fcl_rate, 1),
        "bruteforce_checked": nb,
        "misses_vs_bruteforce": misses,
        "false_hits_vs_bruteforce": false_hits,
        "fcl_checked": nf,
        "disagreements_vs_fcl": int((fcl_hits != hits[:nf]).sum()),
        "threads": 1,
    }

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
    hits, rate, first_rate, clear_rate = _bvh_rates(col, p0, p1, r)

    nb = min(brute_samples, queries)
    ref = brute_force_sweep_hits(terrain.mesh, p0[:nb], p1[:nb], r[:nb])
    misses = int((ref & ~hits[:nb]).sum())
    false_hits = int((~ref & hits[:nb]).sum())

    nn = min(naive_samples, queries)
    naive_rate = _rate(lambda: col.naive_sweep_hits(p0[:nn], p1[:nn], r[:nn]), nn)

    nf = min(fcl_samples, queries)
    fcl_hits, fcl_rate = _fcl_rate(terrain, p0[:nf], p1[:nf], r[:nf])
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


def _bvh_rates(col, p0: np.ndarray, p1: np.ndarray,
               r: np.ndarray) -> tuple[np.ndarray, float, float, float]:
    """The BVH's hits for every query, and its rates [queries/s] of sweep, first-hit and
    clearance queries (clearance on at most 100 000 of the start points)."""
    queries = len(p0)
    col.sweep_hits(p0[:8], p1[:8], r[:8])  # compile / warm caches outside the timing
    col.first_hits(p0[:8], p1[:8], r[:8])
    hits = col.sweep_hits(p0, p1, r)
    rate = _rate(lambda: col.sweep_hits(p0, p1, r), queries, repeats=3)
    first_rate = _rate(lambda: col.first_hits(p0, p1, r), queries)
    clear_n = min(queries, 100_000)
    col.clearance(p0[:8], 50.0)
    clear_rate = _rate(lambda: col.clearance(p0[:clear_n], 50.0), clear_n)
    return hits, rate, first_rate, clear_rate


def _fcl_rate(terrain: Terrain, p0: np.ndarray, p1: np.ndarray,
              r: np.ndarray) -> tuple[np.ndarray, float]:
    """python-fcl's hits for these queries and its rate [queries/s]."""
    fcl = FclTerrain(terrain.mesh)
    fcl_hits = np.empty(len(p0), dtype=bool)

    def run_fcl():
        fcl_hits[:] = fcl.sweep_hits(p0, p1, r)

    return fcl_hits, _rate(run_fcl, len(p0))


def sample_missions(planner, n: int, band: tuple[float, float], radius: float,
                    rng: np.random.Generator, min_distance: float = 200.0):
    """Random missions with start and goal in free space of their altitude's map.

    Returns starts (n, 2), goals (n, 2) [m] and altitudes (n,) [m]; radius and vehicle come from
    the caller (the map depends on the radius: ``planner.maps(h, radius)``).
    """
    lo, hi = planner.terrain.mesh.bounds()[:, :2]
    starts, goals, alts = [], [], []
    while len(starts) < n:
        h = float(rng.uniform(*band))
        omap, _ = planner.maps(h, radius)
        for _ in range(100):
            pair = rng.uniform(lo, hi, (2, 2))
            if np.linalg.norm(pair[1] - pair[0]) >= min_distance and omap.points_free(pair).all():
                starts.append(pair[0])
                goals.append(pair[1])
                alts.append(h)
                break
    return np.array(starts), np.array(goals), np.array(alts)


def planner_benchmark(
    terrain: Terrain,
    missions: int = 1000,
    seed: int = 0,
    band: tuple[float, float] = (50.0, 60.0),
    vehicle_class: str = "multirotor-delivery",
    speed: float = 10.0,
    radius: float = 2.0,
) -> dict:
    """Cold map time, warm route query time and the paper's rates, paper vs improved mode.

    Both modes plan the same missions (same starts, goals and altitudes).
    """
    from companion.model import ModelParams
    from companion.planner.obstacles import build_obstacle_map
    from companion.planner.planner import PlannerConfig, RoutePlanner, Vehicle, rates
    from companion.planner.roadmap import build_roadmap
    from companion.vehicles import load_vehicle_classes

    rng = np.random.default_rng(seed)
    build_roadmap(build_obstacle_map(terrain, 500.0, radius))  # compile kernels, warm caches
    obstacle_s, roadmap_s = [], []
    for h in (band[0] + 0.25, 0.5 * sum(band) + 0.25, band[1] - 0.25):
        t0 = time.perf_counter()
        omap = build_obstacle_map(terrain, h, radius)
        t1 = time.perf_counter()
        build_roadmap(omap)
        obstacle_s.append(t1 - t0)
        roadmap_s.append(time.perf_counter() - t1)
    cls = load_vehicle_classes()[vehicle_class]
    vehicle = Vehicle(speed, radius, ModelParams.from_classes([cls]).array[0])
    out: dict = {
        "benchmark": "planner", "terrain": terrain.mesh.source, "missions": missions,
        "band_m": list(band), "vehicle_class": vehicle_class, "speed_mps": speed,
        "radius_m": radius, "turn_radius_m": round(vehicle.turn_radius, 2),
        "cold_map_s": round(float(np.median(np.add(obstacle_s, roadmap_s))), 3),
        "cold_obstacle_map_s": round(float(np.median(obstacle_s)), 3),
        "cold_roadmap_s": round(float(np.median(roadmap_s)), 3),
    }
    planners = {m: RoutePlanner(terrain, PlannerConfig(mode=m)) for m in ("paper", "improved")}
    starts, goals, alts = sample_missions(planners["paper"], missions, band, radius, rng)
    for mode, planner in planners.items():
        for h in np.unique([planner.map_key(a, radius)[0] for a in alts]):
            planner.maps(float(h), radius)  # warm: the query timing excludes map builds
        times = []
        for s, g, h in zip(starts, goals, alts, strict=True):
            t0 = time.perf_counter()
            planner.route(s, g, float(h), vehicle)
            times.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        results = planner.plan_many(starts, goals, alts, [vehicle] * missions)
        r = rates(results)
        out[f"{mode}_route_query_ms_median"] = round(1e3 * float(np.median(times)), 3)
        out[f"{mode}_plan_and_validate_s"] = round(time.perf_counter() - t0, 2)
        for key in ("attempts", "replans", "failures", "replan_rate", "failure_rate"):
            out[f"{mode}_{key}"] = round(r[key], 4) if isinstance(r[key], float) else r[key]
    for key in ("route_query_ms_median", "attempts", "replan_rate", "failure_rate"):
        out[key] = out[f"improved_{key}"]
    out["threads"] = 1
    return out

"""``skylane bench sim``: fleet simulation throughput with ground-truth terrain checks."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from companion.errors import UserError
from companion.terrain.terrain import Terrain, load_terrain
from companion.vehicles import load_vehicle_classes
from simulator.fleet import Routes, SimConfig, simulate, straight_routes

MANHATTAN = Path(__file__).resolve().parents[2] / "shared" / "data" / "manhattan_midtown_lod1.ply"


def sim_benchmark(
    terrain_path: str | os.PathLike | None = None,
    uavs: int = 100,
    sim_seconds: float = 300.0,
    seed: int = 0,
) -> dict:
    """Fly ``uavs`` straight routes at 50-160 m for ``sim_seconds`` and time it.

    Vehicles keep flying through terrain contacts (``stop_on_collision=False``) so the load
    stays at ``uavs`` for the whole run; contacts are still detected and counted.
    """
    if not (np.isfinite(sim_seconds) and sim_seconds > 0):
        raise UserError(f"sim_seconds: must be > 0, got {sim_seconds}")
    path = terrain_path if terrain_path is not None else (MANHATTAN if MANHATTAN.is_file()
                                                          else None)
    terrain = load_terrain(path)
    routes = bench_routes(terrain, uavs, np.random.default_rng(seed))
    config = SimConfig(t_max=sim_seconds, stop_on_collision=False, seed=seed)
    simulate(routes, terrain, SimConfig(t_max=2.0, stop_on_collision=False))  # compile/warm
    result = simulate(routes, terrain, config)
    out = {"benchmark": "sim", "terrain": terrain.mesh.source}
    out.update(result.summary())
    out["dt"] = config.dt
    out["threads"] = 1
    return out


def bench_routes(terrain: Terrain, n: int, rng: np.random.Generator) -> Routes:
    """Straight start->goal routes across the terrain at 50-160 m, long enough to last."""
    lo, hi = terrain.mesh.bounds()
    classes = load_vehicle_classes()
    cls = classes["fixed-wing-small"]
    speed = rng.uniform(12.0, 18.0, n)
    alt = rng.uniform(50.0, 160.0, n)
    start = np.column_stack([rng.uniform(lo[0], hi[0], n), rng.uniform(lo[1], hi[1], n), alt])
    # aim through the middle so routes are km-long, then extend far beyond (no arrivals)
    centre = 0.5 * (lo + hi)
    direction = centre[:2] - start[:, :2] + rng.normal(0, 300, (n, 2))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    goal = start.copy()
    goal[:, :2] += direction * 1e5
    return straight_routes(start, goal, speed, np.full(n, 3.0), [cls] * n)

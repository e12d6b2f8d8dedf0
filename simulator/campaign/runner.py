"""One Monte Carlo simulation: sample a fleet, plan its routes (counting as the paper does),
fly it with collision avoidance, and return every figure and event as plain data."""

from __future__ import annotations

import functools
import time
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from companion.avoidance.config import AvoidanceConfig
from companion.model import ModelParams
from companion.planner.planner import PlannerConfig, RoutePlanner, Vehicle
from companion.routes import Routes
from companion.terrain.terrain import Terrain, load_terrain
from companion.vehicles import load_vehicle_classes
from simulator.campaign.spec import CampaignConfig, SimTask
from simulator.fleet import SimConfig, simulate

SNAPSHOT_EVERY_S = 1.0
SNAPSHOT_UNTIL_S = 60.0


@dataclass(frozen=True)
class SimRecord:
    """Everything one simulation produced (deterministic except ``wall_s``).

    ``uav_rows``: per UAV slot (slot, draws, attempts, replans, failures, discarded, altitude,
    speed, radius, route length); ``los`` and ``terrain`` are ground-truth events; ``snapshot``
    (T, N, 3) positions every second for the first minute (only when asked).
    """

    sim_id: str
    band: int
    index: int
    mode: str
    attempts: int
    replans: int
    failures: int
    discarded: int
    uavs_flown: int
    activations: int
    resolution_failures: int
    decoupled_failures: int
    losses_of_separation: int
    terrain_collisions: int
    arrived: int
    sim_s: float
    wall_s: float
    uav_rows: list = field(default_factory=list)
    los: list = field(default_factory=list)
    terrain: list = field(default_factory=list)
    snapshot: np.ndarray | None = None


@functools.lru_cache(maxsize=2)
def _terrain_maps(terrain: str | None) -> tuple[Terrain, OrderedDict]:
    """Per-process memo: the terrain and one obstacle-map/roadmap cache shared by the planners
    of every mode (maps do not depend on the planning mode)."""
    return load_terrain(terrain), OrderedDict()


@functools.lru_cache(maxsize=8)
def _context(terrain: str | None, mode: str, altitude_step: float, radius_step: float
             ) -> tuple[Terrain, RoutePlanner]:
    """Per-process memo of a planner: terrain and planners are read-only for simulations, so a
    worker builds each once and every simulation it runs reuses them."""
    t, maps = _terrain_maps(terrain)
    config = PlannerConfig(mode=mode, altitude_step_m=altitude_step, radius_step_m=radius_step,
                           cache_size=256)
    return t, RoutePlanner(t, config, _cache=maps)


def _draw(rng: np.random.Generator, cfg: CampaignConfig, band: tuple[float, float], planner,
          lo: np.ndarray, hi: np.ndarray):
    """One mission for a slot: altitude, speed, radius, departure, free start/goal."""
    h = float(rng.uniform(*band))
    speed = float(rng.uniform(*cfg.speed_mps))
    radius = float(rng.uniform(*cfg.radius_m))
    departure = float(rng.uniform(*cfg.departure_s))
    omap, _ = planner.maps(h, radius)
    for _ in range(500):
        pair = rng.uniform(lo, hi, (2, 2))
        if np.linalg.norm(pair[1] - pair[0]) >= cfg.min_separation_m and \
                omap.points_free(pair).all():
            return h, speed, radius, departure, pair[0], pair[1]
    return None


def run_simulation(task: SimTask) -> SimRecord:
    """Run one simulation of a campaign (pure function of the task, apart from wall time)."""
    wall0 = time.perf_counter()
    cfg = task.config
    terrain, planner = _context(task.terrain, task.mode, cfg.altitude_step_m, cfg.radius_step_m)
    band = cfg.bands[task.band]
    cls = load_vehicle_classes()[cfg.vehicle_class]
    params = ModelParams.from_classes([cls]).array[0]
    lo, hi = terrain.mesh.bounds()[:, :2]
    slot_rngs = [np.random.default_rng(s) for s in task.seed_sequence().spawn(cfg.uavs)]
    stats = np.zeros((cfg.uavs, 5), dtype=np.int64)  # draws, attempts, replans, fails, discards
    accepted: dict[int, tuple] = {}
    pending = list(range(cfg.uavs))
    while pending:
        drawn = {}
        for j in pending:
            if stats[j, 0] >= cfg.max_draws:
                continue
            stats[j, 0] += 1
            m = _draw(slot_rngs[j], cfg, band, planner, lo, hi)
            if m is not None:
                drawn[j] = m
        if not drawn:
            break
        slots = list(drawn)
        vehicles = [Vehicle(drawn[j][1], drawn[j][2], params) for j in slots]
        results = planner.plan_many([drawn[j][4] for j in slots], [drawn[j][5] for j in slots],
                                    [drawn[j][0] for j in slots], vehicles)
        pending = []
        for j, res in zip(slots, results, strict=True):
            stats[j, 1] += 1
            stats[j, 2] += res.replans
            stats[j, 3] += res.failed
            if res.failed:
                pending.append(j)
            elif res.length_m < drawn[j][1] * cfg.horizon_s:
                stats[j, 4] += 1  # shorter than t_hor: discarded, but a valid attempt
                pending.append(j)
            else:
                accepted[j] = (drawn[j], res.waypoints)
    slots = sorted(accepted)
    routes = _routes(slots, accepted, params)
    avoid = AvoidanceConfig(manoeuvres=tuple(cfg.manoeuvres), horizon_s=cfg.horizon_s,
                            mode="reorder" if task.mode == "improved" else "decoupled")
    sim = SimConfig(seed=int(task.seed_sequence().generate_state(1)[0]), avoidance=avoid,
                    record_track=task.snapshot)
    flight = simulate(routes, terrain, sim) if len(slots) else None
    uav_rows = []
    for j in range(cfg.uavs):
        m = accepted.get(j)
        uav_rows.append((j, *map(int, stats[j]),
                         *((m[0][0], m[0][1], m[0][2], float(np.linalg.norm(
                             np.diff(m[1][:, :2], axis=0), axis=1).sum())) if m else
                           (None, None, None, None))))
    a = flight.avoidance if flight else None
    snapshot = None
    if flight is not None and flight.track is not None:
        every = max(1, round(SNAPSHOT_EVERY_S / sim.dt))
        until = round(SNAPSHOT_UNTIL_S / sim.dt) + 1
        snapshot = flight.track[:until:every].astype(np.float32)
    ids = {name: i for i, name in enumerate(routes.ids)}
    return SimRecord(
        sim_id=task.sim_id, band=task.band, index=task.index, mode=task.mode,
        attempts=int(stats[:, 1].sum()), replans=int(stats[:, 2].sum()),
        failures=int(stats[:, 3].sum()), discarded=int(stats[:, 4].sum()),
        uavs_flown=len(slots),
        activations=a.activations if a else 0,
        resolution_failures=a.failures if a else 0,
        decoupled_failures=a.decoupled_failures if a else 0,
        losses_of_separation=len(flight.uav_conflicts) if flight else 0,
        terrain_collisions=len(flight.terrain_collisions) if flight else 0,
        arrived=int(flight.arrived.sum()) if flight else 0,
        sim_s=float(flight.sim_s) if flight else 0.0,
        wall_s=time.perf_counter() - wall0,
        uav_rows=uav_rows,
        los=[(e["t"], slots[ids[e["ids"][0]]], slots[ids[e["ids"][1]]], e["distance"])
             for e in (flight.uav_conflicts if flight else [])],
        terrain=[(e["t"], slots[ids[e["id"]]], *e["position"])
                 for e in (flight.terrain_collisions if flight else [])],
        snapshot=snapshot,
    )


def _routes(slots: list[int], accepted: dict, params: np.ndarray) -> Routes:
    wps = [accepted[j][1] for j in slots]
    width = max((len(w) for w in wps), default=2)
    wp = np.zeros((len(slots), width, 3))
    for k, w in enumerate(wps):
        wp[k, :len(w)] = w
        wp[k, len(w):] = w[-1]
    return Routes(
        ids=tuple(f"uav{j}" for j in slots),
        waypoints=wp,
        n_waypoints=np.array([len(w) for w in wps], dtype=np.int64),
        altitude=np.array([accepted[j][0][0] for j in slots]),
        cruise_speed=np.array([accepted[j][0][1] for j in slots]),
        radius=np.array([accepted[j][0][2] for j in slots]),
        departure=np.array([accepted[j][0][3] for j in slots]),
        params=np.tile(params, (len(slots), 1)),
    )

"""One Monte Carlo simulation: sample a fleet, plan its routes (counting as the paper does),
fly it with collision avoidance, and return every figure and event as plain data."""

from __future__ import annotations

import functools
import math
import time
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from companion import guidance, model
from companion.avoidance.config import AvoidanceConfig
from companion.avoidance.prediction import predict
from companion.model import ModelParams
from companion.planner.planner import PlannerConfig, RoutePlanner, Vehicle
from companion.routes import Routes, pad_routes
from companion.terrain.terrain import Terrain, load_terrain
from companion.vehicles import load_vehicle_classes
from simulator.campaign.spec import CampaignConfig, SimTask
from simulator.fleet import SimConfig, simulate

SNAPSHOT_EVERY_S = 1.0
SNAPSHOT_UNTIL_S = 60.0


@dataclass(frozen=True)
class SimRecord:
    """Everything one simulation produced (deterministic except ``wall_s``).

    Counting as the paper (section 3.2; :mod:`companion.planner.planner`): ``replans`` are
    candidates that collided with the terrain and were replaced, ``failures`` attempts whose
    every alternative collided. Beside them: ``unreachable`` (attempts with no candidate
    route), ``timed_out`` (attempts that failed only by a candidate not finishing in time),
    ``timeout_candidates``, ``attempts_replanned`` (attempts with >= 1 replan),
    ``limited_failures`` (failures that reached the alternatives limit), ``discarded`` (routes
    shorter than cruise speed x t_hor) and ``conflict_discards`` (missions whose first t_hor
    of flight meets another UAV's: discarded as the paper does, so the conflict never reaches
    FR_CR); each discard is an attempt. ``vehicle_failures`` / ``vehicle_resolutions``: FR_CR
    per UAV (UAVs left without a collision-free action / UAVs resolved, over activations).
    ``unreported``: ground-truth events (terrain collisions, losses of separation) of UAVs
    that had no failed resolution (and, flying an accepted route, no planner failure).

    ``uav_rows``: per UAV slot (slot, draws, attempts, replans, failures, discarded, altitude,
    speed, radius, route length, unreachable, timed_out, replanned attempts, limited failures,
    conflict discards); ``los`` and ``terrain`` are ground-truth events; ``snapshot`` (T, N,
    3) positions every second for the first minute (only when asked).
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
    unreachable: int = 0
    timed_out: int = 0
    timeout_candidates: int = 0
    attempts_replanned: int = 0
    limited_failures: int = 0
    conflict_discards: int = 0
    vehicle_resolutions: int = 0
    vehicle_failures: int = 0
    unreported: int = 0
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
def _context(terrain: str | None, mode: str, altitude_step: float, radius_step: float,
             alternatives: int) -> tuple[Terrain, RoutePlanner]:
    """Per-process memo of a planner: terrain and planners are read-only for simulations, so a
    worker builds each once and every simulation it runs reuses them."""
    t, maps = _terrain_maps(terrain)
    config = PlannerConfig(mode=mode, altitude_step_m=altitude_step, radius_step_m=radius_step,
                           cache_size=256, alternatives=alternatives)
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


#: Columns of a slot's counters (the stats array of :func:`run_simulation`)
DRAWS, ATTEMPTS, REPLANS, FAILURES, DISCARDED, UNREACHABLE, TIMED_OUT, REPLANNED, LIMITED, \
    CONFLICTS, TIMEOUT_CANDIDATES = range(11)


def run_simulation(task: SimTask) -> SimRecord:
    """Run one simulation of a campaign (pure function of the task, apart from wall time)."""
    wall0 = time.perf_counter()
    cfg = task.config
    terrain, planner = _context(task.terrain, task.mode, cfg.altitude_step_m, cfg.radius_step_m,
                                cfg.alternatives)
    params = ModelParams.from_classes([load_vehicle_classes()[cfg.vehicle_class]]).array[0]
    if cfg.phi_max_deg is not None:  # a variant of the sensitivity study
        params[model.PHI_MAX] = math.radians(cfg.phi_max_deg)
    stats, accepted = _plan_missions(task, terrain, planner, params)
    routes = _routes(sorted(accepted), accepted, params)
    avoid = AvoidanceConfig(manoeuvres=tuple(cfg.manoeuvres), horizon_s=cfg.horizon_s,
                            mode="reorder" if task.mode == "improved" else "decoupled")
    sim = SimConfig(seed=int(task.seed_sequence().generate_state(1)[0]), avoidance=avoid,
                    record_track=task.snapshot)
    flight = simulate(routes, terrain, sim) if accepted else None
    return _record(task, stats, accepted, routes, flight, sim.dt, wall0)


def _plan_missions(task: SimTask, terrain: Terrain, planner: RoutePlanner,
                   params: np.ndarray) -> tuple[np.ndarray, dict[int, tuple]]:
    """Draw and plan every UAV slot's mission, redrawing a slot whose attempt failed, was too
    short or meets another UAV at its start, until each is accepted or out of draws.

    Returns (stats: (uavs, 11) each slot's counters, columns DRAWS...; accepted: {slot:
    (mission as :func:`_draw` returns it, route waypoints)}).
    """
    cfg = task.config
    band = cfg.bands[task.band]
    lo, hi = terrain.mesh.bounds()[:, :2]
    slot_rngs = [np.random.default_rng(s) for s in task.seed_sequence().spawn(cfg.uavs)]
    stats = np.zeros((cfg.uavs, 11), dtype=np.int64)
    accepted: dict[int, tuple] = {}
    pending = list(range(cfg.uavs))
    while pending:
        drawn = {}
        for j in pending:
            if stats[j, DRAWS] >= cfg.max_draws:
                continue
            stats[j, DRAWS] += 1
            m = _draw(slot_rngs[j], cfg, band, planner, lo, hi)
            if m is not None:
                drawn[j] = m
        if not drawn:
            break
        slots = list(drawn)
        vehicles = [Vehicle(drawn[j][1], drawn[j][2], params) for j in slots]
        results = planner.plan_many([drawn[j][4] for j in slots], [drawn[j][5] for j in slots],
                                    [drawn[j][0] for j in slots], vehicles)
        pending, fresh = _count_attempts(drawn, results, stats, accepted, cfg.horizon_s)
        for j in _departure_conflicts(accepted, fresh, params, cfg.horizon_s):
            del accepted[j]  # it would meet another UAV within t_hor of its start
            stats[j, CONFLICTS] += 1
            pending.append(j)
    return stats, accepted


def _count_attempts(drawn: dict, results: list, stats: np.ndarray, accepted: dict,
                    horizon_s: float) -> tuple[list[int], list[int]]:
    """Count each drawn slot's planning attempt in ``stats`` and accept the routes that
    succeeded and are at least cruise speed x t_hor long: (slots to redraw, slots accepted
    now)."""
    pending, fresh = [], []
    for j, res in zip(drawn, results, strict=True):
        stats[j, ATTEMPTS] += 1
        stats[j, REPLANS] += res.replans
        stats[j, REPLANNED] += res.replans > 0
        stats[j, TIMEOUT_CANDIDATES] += res.timeouts
        if res.failed:
            column = {"collision": FAILURES, "unreachable": UNREACHABLE,
                      "timeout": TIMED_OUT}[res.cause]
            stats[j, column] += 1
            stats[j, LIMITED] += res.limited
            pending.append(j)
        elif res.length_m < drawn[j][1] * horizon_s:
            stats[j, DISCARDED] += 1  # shorter than t_hor: discarded, but a valid attempt
            pending.append(j)
        else:
            fresh.append(j)
            accepted[j] = (drawn[j], res.waypoints)
    return pending, fresh


def _record(task: SimTask, stats: np.ndarray, accepted: dict, routes: Routes, flight,
            dt: float, wall0: float) -> SimRecord:
    """The simulation's record from the planning counters and the flight (None: no UAV was
    accepted, nothing flew)."""
    slots = sorted(accepted)
    a = flight.avoidance if flight else None
    ids = {name: i for i, name in enumerate(routes.ids)}
    failed = a.failed_vehicles if a else set()
    los = flight.uav_conflicts if flight else []
    terr = flight.terrain_collisions if flight else []
    unreported = sum(not ({ids[e["ids"][0]], ids[e["ids"][1]]} & failed) for e in los) + \
        sum(ids[e["id"]] not in failed for e in terr)
    total = stats.sum(axis=0)
    return SimRecord(
        sim_id=task.sim_id, band=task.band, index=task.index, mode=task.mode,
        attempts=int(total[ATTEMPTS]), replans=int(total[REPLANS]),
        failures=int(total[FAILURES]), discarded=int(total[DISCARDED]),
        uavs_flown=len(slots),
        activations=a.activations if a else 0,
        resolution_failures=a.failures if a else 0,
        decoupled_failures=a.decoupled_failures if a else 0,
        losses_of_separation=len(los),
        terrain_collisions=len(terr),
        arrived=int(flight.arrived.sum()) if flight else 0,
        sim_s=float(flight.sim_s) if flight else 0.0,
        wall_s=time.perf_counter() - wall0,
        unreachable=int(total[UNREACHABLE]), timed_out=int(total[TIMED_OUT]),
        timeout_candidates=int(total[TIMEOUT_CANDIDATES]),
        attempts_replanned=int(total[REPLANNED]), limited_failures=int(total[LIMITED]),
        conflict_discards=int(total[CONFLICTS]),
        vehicle_resolutions=a.vehicle_resolutions if a else 0,
        vehicle_failures=a.vehicle_failures if a else 0,
        unreported=int(unreported),
        uav_rows=_uav_rows(stats, accepted),
        los=[(e["t"], slots[ids[e["ids"][0]]], slots[ids[e["ids"][1]]], e["distance"])
             for e in los],
        terrain=[(e["t"], slots[ids[e["id"]]], *e["position"]) for e in terr],
        snapshot=_snapshot(flight, dt),
    )


def _uav_rows(stats: np.ndarray, accepted: dict) -> list[tuple]:
    """:attr:`SimRecord.uav_rows`: per slot its counters and, if accepted, its mission."""
    rows = []
    for j in range(len(stats)):
        m = accepted.get(j)
        rows.append((j, *map(int, stats[j, :5]),
                     *((m[0][0], m[0][1], m[0][2], float(np.linalg.norm(
                         np.diff(m[1][:, :2], axis=0), axis=1).sum())) if m else
                       (None, None, None, None)), *map(int, stats[j, 5:10])))
    return rows


def _snapshot(flight, dt: float) -> np.ndarray | None:
    """Positions every SNAPSHOT_EVERY_S for the first SNAPSHOT_UNTIL_S of a recorded
    track (float32), else None."""
    if flight is None or flight.track is None:
        return None
    every = max(1, round(SNAPSHOT_EVERY_S / dt))
    until = round(SNAPSHOT_UNTIL_S / dt) + 1
    return flight.track[:until:every].astype(np.float32)


def _departure_conflicts(accepted: dict, fresh: list[int], params: np.ndarray,
                         horizon_s: float, dt: float = 0.1) -> list[int]:
    """Slots of ``fresh`` (newly accepted) whose mission would bring them within the sum of
    exclusion radii of another accepted UAV within ``horizon_s`` [s] of either one's start,
    flying their routes as planned: the paper's missions "that would have caused an inter-UAV
    collision within t_hor of the UAV starting its mission", discarded. Fresh slots are taken
    in departure order, each against the UAVs kept so far; ``dt`` [s] is the simulation step,
    on whose grid a UAV takes off (:func:`simulator.fleet.simulate`)."""
    if not fresh:
        return []
    slots = sorted(accepted)
    row = {j: k for k, j in enumerate(slots)}
    r = _routes(slots, accepted, params)
    n = len(slots)
    first = np.ceil(r.departure / dt - 1e-9).astype(np.int64)  # the step each takes off at
    window = round(horizon_s / dt)
    end = int(first.max()) + window
    steps = end - int(first.min())
    start = r.waypoints[:, 0].copy()
    start[:, 2] = r.altitude
    state = model.initial_state(start, guidance.initial_heading(r.waypoints), r.cruise_speed)
    gains = guidance.design_gains(r.params, r.cruise_speed).array
    none = np.zeros((n, 1))
    traj, _, _ = predict(state, r.waypoints, r.n_waypoints, np.zeros(n, dtype=np.int64),
                         r.altitude, r.cruise_speed, gains, r.params,
                         np.full(n, SimConfig.accept_radius), none, none, none, none, none,
                         0.0, dt, steps, np.zeros((n, 3)), 1)
    at = np.full((n, end + 1, 3), np.nan)  # (N, T, 3) positions on the simulation clock [m]
    for k in range(n):
        at[k, first[k]:] = traj[k, :end + 1 - first[k]]
    steps_on = np.arange(end + 1)
    in_window = (steps_on >= first[:, None]) & (steps_on <= first[:, None] + window)  # (N, T)
    new = set(fresh)
    kept = [row[j] for j in slots if j not in new]
    out = []
    for j in sorted(fresh, key=lambda j: (r.departure[row[j]], j)):
        k = row[j]
        if kept:
            other = np.array(kept)
            gap = np.linalg.norm(at[other] - at[k], axis=2)  # (K, T); NaN: not both flying
            near = gap < (r.radius[other] + r.radius[k])[:, None]
            if (near & (in_window[other] | in_window[k])).any():
                out.append(j)
                continue
        kept.append(k)
    return out


def _routes(slots: list[int], accepted: dict, params: np.ndarray) -> Routes:
    wp, n_wp = pad_routes([accepted[j][1] for j in slots], width=2)
    return Routes(
        ids=tuple(f"uav{j}" for j in slots),
        waypoints=wp,
        n_waypoints=n_wp,
        altitude=np.array([accepted[j][0][0] for j in slots]),
        cruise_speed=np.array([accepted[j][0][1] for j in slots]),
        radius=np.array([accepted[j][0][2] for j in slots]),
        departure=np.array([accepted[j][0][3] for j in slots]),
        params=np.tile(params, (len(slots), 1)),
    )

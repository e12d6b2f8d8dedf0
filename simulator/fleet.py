"""Fast in-process fleet simulation on simulated time, with ground-truth collision events.

Each fixed step: the autonomy's route follower sees the (noisy) observed state and computes
references; the truth fleet integrates the shared model with its own (mismatched) parameters,
drifts with the wind, and is checked against the terrain (moving sphere vs mesh, exact) and
against the other vehicles (exclusion-sphere overlaps). No wall-clock sleeps.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from companion import guidance, model
from companion.errors import UserError
from companion.terrain.terrain import Terrain
from simulator.truth import Disturbances, TruthConfig


@dataclass(frozen=True)
class Routes:
    """What the fleet is asked to fly, struct-of-arrays over N vehicles.

    Attributes
    ----------
    ids : tuple of str, (N,)
    waypoints : (N, W, 3) float64 [m]; row i uses the first n_waypoints[i]; waypoint 0 = start
    n_waypoints : (N,) int64, >= 2
    altitude : (N,) float64 mission altitude [m]
    cruise_speed : (N,) float64 [m/s]
    radius : (N,) float64 exclusion radius [m]
    departure : (N,) float64 departure time [s]
    params : (N, 8) float64 nominal model parameters (:class:`companion.model.ModelParams`)
    """

    ids: tuple[str, ...]
    waypoints: np.ndarray
    n_waypoints: np.ndarray
    altitude: np.ndarray
    cruise_speed: np.ndarray
    radius: np.ndarray
    departure: np.ndarray
    params: np.ndarray

    def __len__(self) -> int:
        return len(self.ids)


@dataclass(frozen=True)
class SimConfig:
    """Fixed-step simulation settings.

    Attributes
    ----------
    dt : float
        Step [s].
    t_max : float or None
        Stop time [s]; None = long enough for every route at cruise speed (x1.5 + 60 s).
    accept_radius : float
        Distance before the goal that counts as arrived [m].
    stop_on_collision : bool
        A vehicle that hits terrain stops (True) or keeps flying (benchmarks: constant load).
    seed : int
    truth : TruthConfig
    """

    dt: float = 0.1
    t_max: float | None = None
    accept_radius: float = 5.0
    stop_on_collision: bool = True
    seed: int = 0
    truth: TruthConfig = field(default_factory=TruthConfig)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.dt) and 0 < self.dt <= 1.0):
            raise UserError(f"sim.dt: must be in (0, 1] s, got {self.dt}")
        if self.t_max is not None and not (np.isfinite(self.t_max) and self.t_max > 0):
            raise UserError(f"sim.t_max: must be > 0, got {self.t_max}")


@dataclass(frozen=True)
class SimResult:
    """Outcome of :func:`simulate` (times in simulated seconds).

    ``terrain_collisions`` and ``uav_conflicts`` are event lists (dicts with t, ids, position).
    """

    ids: tuple[str, ...]
    sim_s: float
    steps: int
    wall_s: float
    arrived: np.ndarray
    arrival_time: np.ndarray
    final_state: np.ndarray
    terrain_collisions: list[dict]
    uav_conflicts: list[dict]

    def summary(self) -> dict:
        """JSON-ready summary (the ``skylane sim --json`` object)."""
        n = len(self.ids)
        return {
            "uavs": n,
            "sim_s": round(self.sim_s, 3),
            "steps": self.steps,
            "wall_s": round(self.wall_s, 4),
            "realtime_factor": round(self.sim_s / max(self.wall_s, 1e-9), 1),
            "uav_steps_per_s": round(n * self.steps / max(self.wall_s, 1e-9)),
            "arrived": int(self.arrived.sum()),
            "terrain_collisions": len(self.terrain_collisions),
            "uav_conflicts": len(self.uav_conflicts),
        }


def simulate(routes: Routes, terrain: Terrain | None, config: SimConfig) -> SimResult:
    """Fly every route to its end (or until ``t_max``), recording ground-truth events."""
    n = len(routes)
    rng = np.random.default_rng(config.seed)
    dist = Disturbances.create(config.truth, n, rng)
    truth_params = model.ModelParams(routes.params).scaled(dist.tau_factor).array
    gains = guidance.design_gains(routes.params, routes.cruise_speed).array
    start = routes.waypoints[:, 0].copy()
    start[:, 2] = routes.altitude
    state = model.initial_state(start, guidance.initial_heading(routes.waypoints),
                                routes.cruise_speed)
    leg = np.zeros(n, dtype=np.int64)
    arrived = np.zeros(n, dtype=bool)
    crashed = np.zeros(n, dtype=bool)
    arrival_time = np.full(n, np.nan)
    accept = np.full(n, config.accept_radius)
    t_max = config.t_max if config.t_max is not None else _auto_t_max(routes)
    collisions: list[dict] = []
    conflicts: list[dict] = []
    in_conflict: set[tuple[int, int]] = set()
    in_terrain = np.zeros(n, dtype=bool)
    collider = terrain.collider if terrain is not None else None
    steps = 0
    t = 0.0
    wind_now = dist.wind(0.0)  # (N, 3) wind over the coming step [m/s]
    wall0 = time.perf_counter()
    while t < t_max - 1e-9:
        active = (routes.departure <= t) & ~arrived & ~crashed
        if not active.any():
            if (routes.departure > t).any():
                t = float(routes.departure[routes.departure > t].min())  # skip idle time
                continue
            break
        idx = np.flatnonzero(active)
        # all-active is the common case: plain views instead of gathered copies
        sel = slice(None) if len(idx) == n else idx
        observed = state[sel].copy()
        observed[:, :3] = dist.observe(observed[:, :3])
        ground_vel = dist.observe_velocity(model.velocity(state[sel]) + wind_now[sel])
        refs, new_leg, done, _ = guidance.follow_routes(
            observed, ground_vel, routes.waypoints[sel], routes.n_waypoints[sel], leg[sel],
            routes.altitude[sel], routes.cruise_speed[sel], gains[sel], routes.params[sel],
            accept[sel])
        leg[sel] = new_leg
        new = model.step(state[sel], refs, truth_params[sel], config.dt)
        new[:, :3] += wind_now[sel] * config.dt  # the air mass drifts the vehicle
        wind_now = dist.wind(config.dt)
        t += config.dt
        steps += 1
        if collider is not None:
            hit = collider.sweep_hits(state[sel, :3], new[:, :3], routes.radius[sel],
                                      check=False)
            onset = hit & ~in_terrain[sel]  # one event per entry into contact
            in_terrain[sel] = hit
            for j in np.flatnonzero(onset):
                i = idx[j]
                s, face = collider.first_hits(state[i, :3], new[j, :3], routes.radius[i])
                where = state[i, :3] + s * (new[j, :3] - state[i, :3])
                collisions.append({"t": round(t - config.dt + s * config.dt, 4),
                                   "id": routes.ids[i], "face": face,
                                   "position": np.round(where, 3).tolist()})
                if config.stop_on_collision:
                    crashed[i] = True
        state[sel] = new
        _record_conflicts(state, routes, idx, t, in_conflict, conflicts)
        just = idx[done]
        arrived[just] = True
        arrival_time[just] = t
    return SimResult(routes.ids, t, steps, time.perf_counter() - wall0, arrived, arrival_time,
                     state, collisions, conflicts)


@njit(cache=True)
def overlap_pairs(p: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(M, 2) index pairs (i < j) whose exclusion spheres overlap: |p_i - p_j| < r_i + r_j.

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


def _record_conflicts(state, routes: Routes, idx, t, in_conflict: set, events) -> None:
    """Onsets of exclusion-sphere overlaps between active vehicles."""
    pairs = overlap_pairs(state[idx, :3], routes.radius[idx])
    now = {(int(idx[a]), int(idx[b])) for a, b in pairs}
    for a, b in sorted(now - in_conflict):
        events.append({"t": round(t, 4), "ids": [routes.ids[a], routes.ids[b]],
                       "distance": round(float(np.linalg.norm(state[a, :3] - state[b, :3])), 3)})
    in_conflict.clear()
    in_conflict.update(now)


def _auto_t_max(routes: Routes) -> float:
    seg = np.diff(routes.waypoints[:, :, :2], axis=1)
    lengths = np.linalg.norm(seg, axis=2)
    used = np.arange(seg.shape[1])[None, :] < (routes.n_waypoints[:, None] - 1)
    total = (lengths * used).sum(axis=1)
    return float(np.max(routes.departure + 1.5 * total / routes.cruise_speed) + 60.0)


def straight_routes(start, goal, speed, radius, classes, departure=None) -> Routes:
    """Two-waypoint routes at the start altitude: (N, 3) start/goal [m], (N,) speed, radius."""
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    n = len(start)
    return Routes(
        ids=tuple(f"uav{i}" for i in range(n)),
        waypoints=np.ascontiguousarray(np.stack([start, goal], axis=1)),
        n_waypoints=np.full(n, 2, dtype=np.int64),
        altitude=start[:, 2].copy(),
        cruise_speed=np.asarray(speed, float),
        radius=np.asarray(radius, float),
        departure=np.zeros(n) if departure is None else np.asarray(departure, float),
        params=model.ModelParams.from_classes(classes).array,
    )

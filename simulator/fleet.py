"""Fast in-process fleet simulation on simulated time, with ground-truth collision events.

Each fixed step: the autonomy (:class:`companion.autonomy.Autonomy`, avoidance on or off) sees
the observed fleet and returns guidance references; each vehicle's route follower (the
companion's controllers, standing in for the autopilot: the paper's set-up) turns them into
commands; the fleet truth (:class:`simulator.truth.FleetTruth`, the same step the MAVLink
simulator's vehicles fly) integrates them with its own mismatched parameters, drifts with the
wind, and is checked against the terrain (moving sphere vs mesh, exact) and the other vehicles
(exclusion-sphere overlaps = losses of separation). No wall-clock sleeps.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from companion import checks, guidance, model
from companion.autonomy import Autonomy, AvoidanceStats, FleetEstimate
from companion.avoidance.config import AvoidanceConfig
from companion.avoidance.conflicts import overlap_pairs
from companion.avoidance.prediction import predict
from companion.avoidance.release import release_departures
from companion.routes import Routes, straight_routes
from companion.terrain.terrain import Terrain
from simulator.fleet_view import SimView
from simulator.truth import Disturbances, FleetTruth, TruthConfig

__all__ = ["Routes", "SimConfig", "SimResult", "overlap_pairs", "simulate", "straight_routes"]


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
    avoidance : AvoidanceConfig
        ``enabled=False`` flies the routes without collision avoidance.
    record_track : bool
        Keep every step's true positions in :attr:`SimResult.track`.
    hold_departures : bool
        Hold a vehicle due to depart while its first t_hor of flight meets the traffic in
        the air (:func:`companion.avoidance.release.release_departures`, checked at each
        avoidance cycle). Off by default: the paper starts every UAV at its departure time.
    """

    dt: float = 0.1
    t_max: float | None = None
    accept_radius: float = 5.0
    stop_on_collision: bool = True
    seed: int = 0
    truth: TruthConfig = field(default_factory=TruthConfig)
    avoidance: AvoidanceConfig = field(default_factory=lambda: AvoidanceConfig(enabled=False))
    record_track: bool = False
    hold_departures: bool = False

    def __post_init__(self) -> None:
        checks.in_range("sim.dt", self.dt, 0, 1.0, "s", open_lo=True)
        if self.t_max is not None:
            checks.positive("sim.t_max", self.t_max, "s")


@dataclass(frozen=True)
class SimResult:
    """Outcome of :func:`simulate` (times in simulated seconds).

    ``terrain_collisions`` and ``uav_conflicts`` (ground-truth losses of separation) are event
    lists (dicts with t, ids, position / distance); ``avoidance_events`` the autonomy's
    activations, failures and reorders (dicts with t, kind, ids, text).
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
    avoidance: AvoidanceStats
    avoidance_enabled: bool
    track: np.ndarray | None = None  # (steps + 1, N, 3) true positions [m] if recorded
    avoidance_events: list[dict] = field(default_factory=list)
    #: (N,) how long after its departure time each vehicle took off [s] (inf: never; the
    #: first check waits for an avoidance cycle) and (N,) whether a check held it; None
    #: without ``hold_departures``
    departure_delay: np.ndarray | None = None
    departure_held: np.ndarray | None = None

    def summary(self) -> dict:
        """JSON-ready summary (the ``skylane sim --json`` object)."""
        n = len(self.ids)
        a = self.avoidance
        out = {
            "uavs": n,
            "sim_s": round(self.sim_s, 3),
            "steps": self.steps,
            "wall_s": round(self.wall_s, 4),
            "realtime_factor": round(self.sim_s / max(self.wall_s, 1e-9), 1),
            "uav_steps_per_s": round(n * self.steps / max(self.wall_s, 1e-9)),
            "arrived": int(self.arrived.sum()),
            "terrain_collisions": len(self.terrain_collisions),
            "uav_conflicts": len(self.uav_conflicts),
            "losses_of_separation": len(self.uav_conflicts),
            "avoidance": self.avoidance_enabled,
            "activations": a.activations,
            "resolution_failures": a.failures,
            "decoupled_failures": a.decoupled_failures,
        }
        if self.departure_delay is not None:
            d, held = self.departure_delay, self.departure_held
            out["departures_held"] = int(held.sum())
            late = d[held & np.isfinite(d)]
            out["departure_hold_s_max"] = round(float(late.max()), 2) if len(late) else 0.0
            out["never_departed"] = int((~np.isfinite(d)).sum())
        total = sum(a.seconds.values())
        if total > 0:
            out["avoidance_s"] = {k: round(v, 4) for k, v in a.seconds.items()}
            out["avoidance_share_of_wall"] = round(total / max(self.wall_s, 1e-9), 3)
        return out


def simulate(routes: Routes, terrain: Terrain | None, config: SimConfig,
             profile: bool = False, view=None) -> SimResult:
    """Fly every route to its end (or until ``t_max``), recording ground-truth events.

    With ``profile`` the autonomy is given a clock to time its phases (simulated behaviour is
    unchanged: the autonomy never uses the clock to decide anything). With ``view`` (a
    :class:`companion.telemetry.rerun_view.FleetView` for ``routes.ids``) every step's truth,
    each autonomy cycle and every event are logged on the simulation clock, at the view's own
    rate (``every_s``; default every step); the view is flushed, not closed, at the end.
    Flying is the same with or without a view.
    """
    n = len(routes)
    rng = np.random.default_rng(config.seed)
    dist = Disturbances.create(config.truth, n, rng)
    gains = guidance.design_gains(routes.params, routes.cruise_speed).array
    start = routes.waypoints[:, 0].copy()
    start[:, 2] = routes.altitude
    state = model.initial_state(start, guidance.initial_heading(routes.waypoints),
                                routes.cruise_speed)
    collider = terrain.collider if terrain is not None else None
    truth = FleetTruth(state, routes.params, routes.radius, collider, dist.tau_factor)
    autonomy = Autonomy(routes, collider, config.avoidance,
                        clock=time.perf_counter if profile else None)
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
    steps = 0
    t = 0.0
    wind_now = dist.wind(0.0)  # (N, 3) wind over the coming step [m/s]
    track = [state[:, :3].copy()] if config.record_track else None
    avoidance_events: list[dict] = []
    cycle = None  # the last autonomy cycle seen
    hook = SimView(view, routes, autonomy) if view is not None else None
    if hook is not None:
        hook.step(t, state, arrived, crashed, collisions, conflicts)
    hold = config.hold_departures and config.avoidance.enabled
    launched = np.zeros(n, dtype=bool)  # departed (with hold: released)
    launch_time = np.full(n, np.inf)
    held = np.zeros(n, dtype=bool)  # a check kept it on the ground
    rows = None  # (active indices, then their routes' and gains' rows): gathered on change
    next_due = float(routes.departure.min()) if n else np.inf  # the next departure [s]
    touching = False  # a vehicle is in contact with the terrain
    wall0 = time.perf_counter()
    while t < t_max - 1e-9:
        due = (routes.departure <= t + 1e-9) & ~launched if t + 1e-9 >= next_due else None
        if due is not None and due.any() and (
                not hold or not (launched & ~arrived & ~crashed).any()):
            # nothing in the air (or no hold): the due vehicles go, clear of one another
            go = _released(routes, autonomy, state, due, t, None) if hold else due
            launched |= go
            launch_time[go] = t
            held |= due & ~go
        if due is not None:  # the next departure not yet launched [s]
            waiting = routes.departure[~launched]
            next_due = float(waiting.min()) if len(waiting) else np.inf
        active = launched & ~arrived & ~crashed
        if not active.any():
            if (routes.departure > t).any():
                t = float(routes.departure[routes.departure > t].min())  # skip idle time
                continue
            break
        idx = np.flatnonzero(active)
        # all-active is the common case: plain views instead of gathered copies
        sel = slice(None) if len(idx) == n else idx
        if rows is None or not np.array_equal(rows[0], idx):  # the fleet's rows for them
            rows = (idx, *(a[sel] for a in (routes.waypoints, routes.n_waypoints, gains,
                                            routes.params, accept)))
        _, waypoints, n_waypoints, row_gains, row_params, row_accept = rows
        observed = state.copy()
        observed[sel, :3] = dist.observe(observed[sel, :3])
        refs = autonomy.step(FleetEstimate(t, observed, leg, active))
        if autonomy.last_cycle is not cycle:
            cycle = autonomy.last_cycle
            avoidance_events += [{"t": round(te, 4), "kind": kind,
                                  "ids": [routes.ids[i] for i in who], "text": text}
                                 for te, kind, who, text in cycle.events]
            if hook is not None:
                hook.cycle(cycle)
            due = (routes.departure <= t + 1e-9) & ~launched
            if hold and due.any():
                go = _released(routes, autonomy, state, due, t, cycle)
                launched |= go
                launch_time[go] = t + config.dt  # they fly from the next step
                held |= due & ~go
        ground_vel = dist.observe_velocity(model.velocity(state[sel]) + wind_now[sel])
        cmd, new_leg, done, _ = guidance.follow_routes(
            observed[sel], ground_vel, waypoints, n_waypoints, leg[sel], refs.altitude[sel],
            refs.speed[sel], refs.lateral_offset[sel], row_gains, row_params, row_accept)
        leg[sel] = new_leg
        moved = truth.step(sel, config.dt, cmd, None, wind_now[sel])  # updates state
        wind_now = dist.wind(config.dt)
        t += config.dt
        steps += 1
        if collider is not None and (touching or moved.hit.any()):
            onset = moved.hit & ~in_terrain[sel]  # one event per entry into contact
            in_terrain[sel] = moved.hit
            for j in np.flatnonzero(onset):
                i = idx[j]
                s, face = collider.first_hits(moved.before[j], state[i, :3], routes.radius[i])
                where = moved.before[j] + s * (state[i, :3] - moved.before[j])
                collisions.append({"t": round(t - config.dt + s * config.dt, 4),
                                   "id": routes.ids[i], "face": face,
                                   "position": np.round(where, 3).tolist()})
                if config.stop_on_collision:
                    crashed[i] = True
            touching = bool(in_terrain.any())
        if track is not None:
            track.append(state[:, :3].copy())
        _record_conflicts(state, routes, moved.overlaps, t, in_conflict, conflicts)
        if done.any():
            just = idx[done]
            arrived[just] = True
            arrival_time[just] = t
        if hook is not None:
            hook.step(t, state, arrived, crashed, collisions, conflicts)
    autonomy.close()
    if hook is not None:
        hook.finish()
    return SimResult(routes.ids, t, steps, time.perf_counter() - wall0, arrived, arrival_time,
                     state, collisions, conflicts, autonomy.stats, config.avoidance.enabled,
                     np.array(track) if track is not None else None, avoidance_events,
                     launch_time - routes.departure if hold else None, held if hold else None)


def _released(routes: Routes, autonomy: Autonomy, state: np.ndarray, due: np.ndarray,
              t: float, cycle) -> np.ndarray:
    """(N,) the ``due`` vehicles released now: each one's route flight from its start over
    the horizon clear of the traffic ``cycle`` (the avoidance cycle at ``t``, its chosen
    intents; None: nothing in the air) and of those released before it."""
    cfg = autonomy.config
    rows = np.flatnonzero(due)
    z = np.zeros((len(rows), cfg.segments))

    def c(a):
        return np.ascontiguousarray(a[rows])

    cand, _, _ = predict(c(state), c(routes.waypoints), c(routes.n_waypoints),
                         np.zeros(len(rows), np.int64), c(routes.altitude),
                         c(routes.cruise_speed), c(autonomy.gains), c(routes.params),
                         c(autonomy.accept), z, z, z, z, z, t, cfg.dt_s, cfg.steps,
                         np.zeros((len(rows), 3)), cfg.substeps)
    if cycle is None:
        traffic, radius = np.zeros((0, cfg.steps + 1, 3)), np.zeros(0)
    else:
        traffic = cycle.predicted.copy()
        traffic[np.searchsorted(cycle.vehicles, cycle.replanned)] = cycle.replanned_traj
        radius = routes.radius[cycle.vehicles]
    go = release_departures(cand, routes.radius[rows], traffic, radius,
                            cfg.separation_margin_m)
    out = np.zeros(len(due), dtype=bool)
    out[rows[go]] = True
    return out


def _record_conflicts(state, routes: Routes, now: set, t, in_conflict: set, events) -> None:
    """Onsets of exclusion-sphere overlaps between active vehicles (``now``: the truth step's
    overlapping pairs)."""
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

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
    flight = _Flight.start(routes, terrain, config, profile, view)
    t_max = config.t_max if config.t_max is not None else _auto_t_max(routes)
    departures = flight.departures
    wall0 = time.perf_counter()
    while flight.t < t_max - 1e-9:
        if flight.t + 1e-9 >= departures.next_due:
            departures.launch_due(flight)
        active = departures.launched & ~flight.arrived & ~flight.crashed
        if not active.any():
            later = routes.departure > flight.t
            if later.any():
                flight.t = float(routes.departure[later].min())  # skip idle time
                continue
            break
        flight.step(active)
    flight.autonomy.close()
    if flight.hook is not None:
        flight.hook.finish()
    return flight.result(time.perf_counter() - wall0)


@dataclass
class _Departures:
    """Who has taken off and when. With ``hold``, a due vehicle takes off only once
    :func:`_released` finds its first t_hor of flight clear of the traffic; ``held`` marks
    those a check kept on the ground."""

    routes: Routes
    hold: bool
    launched: np.ndarray  # (N,) departed (with hold: released)
    launch_time: np.ndarray  # (N,) [s]; inf: not yet
    held: np.ndarray  # (N,) a check kept it on the ground
    next_due: float  # the next departure not yet launched [s]

    @classmethod
    def create(cls, routes: Routes, hold: bool) -> _Departures:
        n = len(routes)
        return cls(routes, hold, np.zeros(n, dtype=bool), np.full(n, np.inf),
                   np.zeros(n, dtype=bool), float(routes.departure.min()) if n else np.inf)

    def _due(self, t: float) -> np.ndarray:
        return (self.routes.departure <= t + 1e-9) & ~self.launched

    def _launch(self, go: np.ndarray, due: np.ndarray, t: float) -> None:
        self.launched |= go
        self.launch_time[go] = t
        self.held |= due & ~go

    def launch_due(self, flight: _Flight) -> None:
        """At a step's start, once a departure time is reached: with nothing in the air (or
        no hold) the due vehicles go, clear of one another."""
        due = self._due(flight.t)
        if due.any() and (not self.hold
                          or not (self.launched & ~flight.arrived & ~flight.crashed).any()):
            go = _released(self.routes, flight.autonomy, flight.state, due, flight.t,
                           None) if self.hold else due
            self._launch(go, due, flight.t)
        waiting = self.routes.departure[~self.launched]
        self.next_due = float(waiting.min()) if len(waiting) else np.inf

    def release_at_cycle(self, flight: _Flight, cycle) -> None:
        """With hold, at a new avoidance cycle: the due vehicles clear of its traffic go."""
        due = self._due(flight.t)
        if self.hold and due.any():
            go = _released(self.routes, flight.autonomy, flight.state, due, flight.t, cycle)
            self._launch(go, due, flight.t + flight.config.dt)  # they fly from the next step

    def delays(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        """:attr:`SimResult.departure_delay` and :attr:`SimResult.departure_held`."""
        if not self.hold:
            return None, None
        return self.launch_time - self.routes.departure, self.held


@dataclass
class _Flight:
    """What the fixed-step loop of :func:`simulate` carries from one step to the next."""

    routes: Routes
    config: SimConfig
    dist: Disturbances
    truth: FleetTruth
    autonomy: Autonomy
    collider: object | None
    hook: SimView | None
    departures: _Departures
    gains: np.ndarray
    accept: np.ndarray
    state: np.ndarray  # (N, 7) true states; FleetTruth.step updates it in place
    leg: np.ndarray
    arrived: np.ndarray
    crashed: np.ndarray
    arrival_time: np.ndarray
    in_terrain: np.ndarray  # (N,) in contact with the terrain after the last step
    wind_now: np.ndarray  # (N, 3) wind over the coming step [m/s]
    track: list[np.ndarray] | None
    t: float = 0.0
    steps: int = 0
    touching: bool = False  # a vehicle is in contact with the terrain
    cycle: object = None  # the last autonomy cycle seen
    rows: tuple | None = None  # (active indices, then their routes' and gains' rows)
    collisions: list[dict] = field(default_factory=list)
    conflicts: list[dict] = field(default_factory=list)
    in_conflict: set[tuple[int, int]] = field(default_factory=set)
    avoidance_events: list[dict] = field(default_factory=list)

    @classmethod
    def start(cls, routes: Routes, terrain: Terrain | None, config: SimConfig, profile: bool,
              view) -> _Flight:
        """The fleet on its starting points, the autonomy, and the view's first step."""
        n = len(routes)
        rng = np.random.default_rng(config.seed)
        dist = Disturbances.create(config.truth, n, rng)
        start = routes.waypoints[:, 0].copy()
        start[:, 2] = routes.altitude
        state = model.initial_state(start, guidance.initial_heading(routes.waypoints),
                                    routes.cruise_speed)
        collider = terrain.collider if terrain is not None else None
        truth = FleetTruth(state, routes.params, routes.radius, collider, dist.tau_factor)
        autonomy = Autonomy(routes, collider, config.avoidance,
                            clock=time.perf_counter if profile else None)
        flight = cls(
            routes=routes, config=config, dist=dist, truth=truth, autonomy=autonomy,
            collider=collider, hook=SimView(view, routes, autonomy) if view is not None else None,
            departures=_Departures.create(routes, config.hold_departures
                                          and config.avoidance.enabled),
            gains=guidance.design_gains(routes.params, routes.cruise_speed).array,
            accept=np.full(n, config.accept_radius), state=state,
            leg=np.zeros(n, dtype=np.int64), arrived=np.zeros(n, dtype=bool),
            crashed=np.zeros(n, dtype=bool), arrival_time=np.full(n, np.nan),
            in_terrain=np.zeros(n, dtype=bool), wind_now=dist.wind(0.0),
            track=[state[:, :3].copy()] if config.record_track else None)
        if flight.hook is not None:
            flight.hook.step(0.0, state, flight.arrived, flight.crashed, flight.collisions,
                             flight.conflicts)
        return flight

    def step(self, active: np.ndarray) -> None:
        """One fixed step of the ``active`` vehicles: the autonomy's references, the route
        followers' commands, the truth's integration, then the ground-truth events."""
        n, state, dt = len(self.routes), self.state, self.config.dt
        idx = np.flatnonzero(active)
        # all-active is the common case: plain views instead of gathered copies
        sel = slice(None) if len(idx) == n else idx
        if self.rows is None or not np.array_equal(self.rows[0], idx):
            self.rows = (idx, *(a[sel] for a in (self.routes.waypoints, self.routes.n_waypoints,
                                                 self.gains, self.routes.params, self.accept)))
        _, waypoints, n_waypoints, row_gains, row_params, row_accept = self.rows
        observed = state.copy()
        observed[sel, :3] = self.dist.observe(observed[sel, :3])
        refs = self.autonomy.step(FleetEstimate(self.t, observed, self.leg, active))
        if self.autonomy.last_cycle is not self.cycle:
            self._new_cycle(self.autonomy.last_cycle)
        wind_now = self.wind_now
        ground_vel = self.dist.observe_velocity(model.velocity(state[sel]) + wind_now[sel])
        cmd, new_leg, done, _ = guidance.follow_routes(
            observed[sel], ground_vel, waypoints, n_waypoints, self.leg[sel], refs.altitude[sel],
            refs.speed[sel], refs.lateral_offset[sel], row_gains, row_params, row_accept)
        self.leg[sel] = new_leg
        moved = self.truth.step(sel, dt, cmd, None, wind_now[sel])  # updates state
        self.wind_now = self.dist.wind(dt)
        self.t += dt
        self.steps += 1
        if self.collider is not None and (self.touching or moved.hit.any()):
            self._terrain_contacts(moved, idx, sel)
        if self.track is not None:
            self.track.append(state[:, :3].copy())
        _record_conflicts(state, self.routes, moved.overlaps, self.t, self.in_conflict,
                          self.conflicts)
        if done.any():
            just = idx[done]
            self.arrived[just] = True
            self.arrival_time[just] = self.t
        if self.hook is not None:
            self.hook.step(self.t, state, self.arrived, self.crashed, self.collisions,
                           self.conflicts)

    def _new_cycle(self, cycle) -> None:
        """An autonomy cycle ran this step: keep its events, show it, release held
        departures clear of its traffic."""
        self.cycle = cycle
        ids = self.routes.ids
        self.avoidance_events += [{"t": round(te, 4), "kind": kind, "ids": [ids[i] for i in who],
                                   "text": text} for te, kind, who, text in cycle.events]
        if self.hook is not None:
            self.hook.cycle(cycle)
        self.departures.release_at_cycle(self, cycle)

    def _terrain_contacts(self, moved, idx: np.ndarray, sel) -> None:
        """One collision event per entry into contact with the terrain, at the first hit
        along the step's sweep; with ``stop_on_collision`` the vehicle stops there."""
        dt, state = self.config.dt, self.state
        onset = moved.hit & ~self.in_terrain[sel]
        self.in_terrain[sel] = moved.hit
        for j in np.flatnonzero(onset):
            i = idx[j]
            s, face = self.collider.first_hits(moved.before[j], state[i, :3],
                                               self.routes.radius[i])
            where = moved.before[j] + s * (state[i, :3] - moved.before[j])
            self.collisions.append({"t": round(self.t - dt + s * dt, 4),
                                    "id": self.routes.ids[i], "face": face,
                                    "position": np.round(where, 3).tolist()})
            if self.config.stop_on_collision:
                self.crashed[i] = True
        self.touching = bool(self.in_terrain.any())

    def result(self, wall_s: float) -> SimResult:
        return SimResult(self.routes.ids, self.t, self.steps, wall_s, self.arrived,
                         self.arrival_time, self.state, self.collisions, self.conflicts,
                         self.autonomy.stats, self.config.avoidance.enabled,
                         np.array(self.track) if self.track is not None else None,
                         self.avoidance_events, *self.departures.delays())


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

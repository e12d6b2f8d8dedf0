"""The autonomy: one ``step(estimate) -> references`` for the in-process simulator and the
MAVLink companion alike. Pure computation on simulated time; it never reads a clock (an
optional ``clock`` callable may be injected for profiling only).

Every ``cycle_s`` it predicts the intended trajectories of all airborne vehicles to t_hor,
detects UAV-UAV and UAV-terrain conflicts, groups them into clusters and resolves each cluster
(decoupled priority order, with reordering in "reorder" mode). Between cycles it reports the
references of the current intents: each vehicle's altitude, speed and lateral-offset
references; the vehicle's route follower turns them into attitude and speed commands.

After each cycle :attr:`Autonomy.last_cycle` holds a :class:`CycleRecord` of what it saw and
did, for telemetry (the autonomy never reads it back, so recording changes no decision).
"""

from __future__ import annotations

import weakref
from collections.abc import Callable
from functools import partial

import numpy as np

from companion import guidance
from companion.autonomy_records import (
    EMPTY_INDEX,
    AvoidanceStats,
    CycleRecord,
    FleetEstimate,
    IntentSnapshot,
    References,
)
from companion.avoidance.config import AvoidanceConfig
from companion.avoidance.conflicts import (
    chord_margin,
    clusters,
    first_conflict_with,
    terrain_conflicts,
    trajectory_conflicts,
)
from companion.avoidance.prediction import Intent, predict
from companion.avoidance.resolution import Obstacles, Situation, resolve_cluster
from companion.avoidance.threads import HelperThreads
from companion.avoidance.traffic import Traffic, predict_traffic
from companion.routes import Routes
from companion.terrain.collision import TerrainCollider

ACCEPT_RADIUS_M = 5.0
#: A previous prediction is reused while the estimate stays this close to it [m].
REUSE_TOLERANCE_M = 0.5


class Autonomy:
    """Cooperative collision avoidance over a fleet's routes."""

    def __init__(self, routes: Routes, collider: TerrainCollider | None,
                 config: AvoidanceConfig | None = None,
                 clock: Callable[[], float] | None = None) -> None:
        self.routes = routes
        self.collider = collider
        self.config = config or AvoidanceConfig()
        self.clock = clock
        n = len(routes)
        self.intent = Intent.none(n, self.config.segments)
        self.gains = guidance.design_gains(routes.params, routes.cruise_speed).array
        self.accept = np.full(n, ACCEPT_RADIUS_M)
        self.stats = AvoidanceStats()
        self._next_cycle = -np.inf
        self._intents_end = -np.inf  # latest end of any manoeuvre segment [s]
        self._on_route = References(routes.altitude.copy(), routes.cruise_speed.copy(),
                                    np.zeros(n))
        # (from [s], until [s], references): in force over [from, until) for these intents
        self._refs_cached: tuple[float, float, References | None] = (np.inf, -np.inf, None)
        # last cycle's predictions, reused where nothing changed (see _predict)
        k = self.config.steps
        self._pred_t0 = -np.inf
        self._pred_traj = np.full((n, k + 1, 3), np.nan)
        self._pred_end = np.zeros((n, 7))
        self._pred_end[:, 6] = 1.0  # a valid (positive) speed for never-used rows
        self._pred_end_leg = np.zeros(n, dtype=np.int64)
        self._pred_valid = np.zeros(n, dtype=bool)
        #: The latest cycle's record (None before the first cycle with airborne vehicles).
        self.last_cycle: CycleRecord | None = None
        #: Threads beside the caller's for the fleet-wide prediction and terrain checks
        #: (config.threads - 1; None: none).
        self.helpers = HelperThreads(self.config.threads - 1) if self.config.threads > 1 \
            else None
        if self.helpers is not None:
            weakref.finalize(self, self.helpers.close)

    def close(self) -> None:
        """Stop the helper threads (the autonomy may still step, on one thread)."""
        if self.helpers is not None:
            self.helpers.close()
            self.helpers = None

    def manoeuvring(self, t: float) -> np.ndarray:
        """(N,) bool: vehicles with an avoidance manoeuvre in force at time t or later."""
        return IntentSnapshot(self.routes, self.intent, self._intents_end).manoeuvring(t)

    def next_manoeuvre_change(self, t: float) -> float:
        """Time [s] after t at which :meth:`manoeuvring` next changes (inf if never): the end
        of a vehicle's last manoeuvre segment; it stays the same until then, or until the next
        cycle (which may give new intents)."""
        if t >= self._intents_end:
            return np.inf
        it = self.intent
        used = ((it.dh != 0) | (it.dlat != 0) | (it.dv != 0)).any(axis=1)
        ends = it.t1.max(axis=1)[used]
        later = ends[ends > t + 1e-9]
        return float(later.min()) if len(later) else np.inf

    def references(self, t: float) -> References:
        """References of the current intents at time t (not to be written: they are
        shared until the intents next change)."""
        if t >= self._intents_end:  # nobody manoeuvring: the routes' own references
            return self._on_route
        lo, hi, refs = self._refs_cached
        if lo <= t < hi:
            return refs
        # the same in force from the latest segment boundary at or before t to the next
        # one after it (a segment is on over [t0, t1))
        it = self.intent
        edges = np.concatenate([it.t0.ravel(), it.t1.ravel()])
        before, after = edges[edges <= t], edges[edges > t]
        refs = IntentSnapshot(self.routes, it, self._intents_end).references(t)
        self._refs_cached = (before.max() if len(before) else -np.inf,
                             after.min() if len(after) else np.inf, refs)
        return refs

    def snapshot(self) -> IntentSnapshot:
        """A copy of the current intents: another thread may read its references while the
        next cycle rewrites this autonomy's own."""
        it = self.intent
        return IntentSnapshot(self.routes, Intent(it.t0.copy(), it.t1.copy(), it.dh.copy(),
                                                  it.dlat.copy(), it.dv.copy()),
                              self._intents_end)

    def step(self, estimate: FleetEstimate) -> References:
        """Run a prediction/resolution cycle when due, then return the references."""
        if self.config.enabled and estimate.t >= self._next_cycle - 1e-9:
            self._next_cycle = estimate.t + self.config.cycle_s
            self._cycle(estimate)
        return self.references(estimate.t)

    def _tick(self, phase: str, since: float) -> float:
        if self.clock is None:
            return 0.0
        now = self.clock()
        self.stats.seconds[phase] += now - since
        return now

    def _predict(self, est: FleetEstimate, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Predicted trajectories (n, K + 1, 3) of vehicles ``idx`` and, per vehicle, which
        sample intervals still need a terrain check (first index; K = none).

        A vehicle whose intent is unchanged since the last cycle and whose estimated position
        is within ``REUSE_TOLERANCE_M`` of where that prediction put it now keeps the old
        prediction, shifted, and only the newly exposed tail is predicted (from the old
        prediction's end state): most vehicles most of the time.
        """
        cfg, r, it = self.config, self.routes, self.intent
        k_all = cfg.steps
        elapsed = est.t - self._pred_t0  # inf before the first cycle
        shift = round(elapsed / cfg.dt_s) if np.isfinite(elapsed) else 0
        traj = np.full((len(idx), k_all + 1, 3), np.nan)
        check_from = np.zeros(len(idx), dtype=np.int64)
        reuse = np.zeros(len(idx), dtype=bool)
        if 0 < shift <= k_all and abs(est.t - self._pred_t0 - shift * cfg.dt_s) < 1e-6:
            old = self._pred_traj[idx, shift]
            near = np.linalg.norm(old - est.state[idx, :3], axis=1) < REUSE_TOLERANCE_M
            reuse = self._pred_valid[idx] & near
        full = np.flatnonzero(~reuse)
        part = np.flatnonzero(reuse)

        def take(a, rows):
            return np.ascontiguousarray(a[rows])

        params, wind, _ = est.model(r)

        def predict_rows(g, state, leg, t0, steps):
            rows = (take(state, g), take(r.waypoints, g), take(r.n_waypoints, g),
                    take(leg, g), take(r.altitude, g), take(r.cruise_speed, g),
                    take(self.gains, g), take(params, g), take(self.accept, g), take(it.t0, g),
                    take(it.t1, g), take(it.dh, g), take(it.dlat, g), take(it.dv, g))
            if self.helpers is None:
                return predict(*rows, t0, cfg.dt_s, steps, take(wind, g), cfg.substeps)
            return self.helpers.split_rows(
                _predict_then_wind, len(g), (*rows, take(wind, g)),
                (t0, cfg.dt_s, steps, cfg.substeps))

        if len(full):
            g = idx[full]
            traj[full], self._pred_end[g], self._pred_end_leg[g] = predict_rows(
                g, est.state, est.leg, est.t, k_all)
        if len(part):
            g = idx[part]
            tail, self._pred_end[g], self._pred_end_leg[g] = predict_rows(
                g, self._pred_end, self._pred_end_leg, self._pred_t0 + cfg.horizon_s, shift)
            gone = np.isnan(self._pred_traj[g, -1, 0])
            tail[gone] = np.nan  # arrived within the old horizon: stays out of the airspace
            traj[part] = np.concatenate([self._pred_traj[g, shift:], tail[:, 1:]], axis=1)
            check_from[part] = k_all - shift
        self._pred_traj[idx] = traj
        self._pred_valid[:] = False
        self._pred_valid[idx] = True
        self._pred_t0 = est.t
        return traj, check_from

    def _terrain(self, traj: np.ndarray, radius: np.ndarray, check_from: np.ndarray
                 ) -> np.ndarray:
        """(n,) first predicted terrain contact interval (-1 none), checking only the
        sample intervals from ``check_from`` on (earlier ones were checked last cycle)."""
        if self.collider is None:
            return np.full(len(traj), -1)
        first = np.full(len(traj), -1)
        for start in np.unique(check_from):
            rows = np.flatnonzero(check_from == start)
            if start >= traj.shape[1] - 1:
                continue
            part = (np.ascontiguousarray(traj[rows, start:]), radius[rows])
            hit = terrain_conflicts(self.collider, *part) if self.helpers is None else \
                self.helpers.split_rows(partial(terrain_conflicts, self.collider), len(rows),
                                        part)
            first[rows] = np.where(hit >= 0, hit + start, -1)
        return first

    def _cycle(self, est: FleetEstimate) -> None:
        idx = np.flatnonzero(est.airborne)
        if not len(idx):
            return
        cfg, r = self.config, self.routes
        self.stats.cycles += 1
        clock = self.clock() if self.clock else 0.0
        traj, check_from = self._predict(est, idx)
        clock = self._tick("prediction", clock)
        params, wind, radius_all = est.model(r)
        radius = np.ascontiguousarray(radius_all[idx])
        # against the terrain: the body, no tracking margin, but the arc flown between two
        # samples bulges off the swept chord by up to its sagitta
        body = np.ascontiguousarray(r.radius[idx] + chord_margin(params[idx], cfg.dt_s))
        pairs, first = trajectory_conflicts(traj, radius, cfg.separation_margin_m)
        hits = self._terrain(traj, body, check_from)
        traffic = est.traffic if est.traffic is not None else Traffic.none()
        fixed = predict_traffic(traffic, cfg.dt_s, cfg.steps)
        fixed_radius = np.ascontiguousarray(traffic.radius, dtype=np.float64)
        meets = _traffic_conflicts(traj, radius, fixed, fixed_radius, cfg.separation_margin_m)
        # a conflict with traffic, like one with the terrain, needs no partner to resolve
        groups = clusters(len(idx), pairs, np.flatnonzero((hits >= 0) | (meets >= 0)))
        clock = self._tick("detection", clock)
        hit_rows = np.flatnonzero(hits >= 0)
        record = dict(t=est.t, dt=cfg.dt_s, vehicles=idx, conflicts=idx[pairs],
                      conflict_step=first, terrain=idx[hit_rows], terrain_step=hits[hit_rows],
                      traffic=idx[np.flatnonzero(meets >= 0)], traffic_predicted=fixed)
        if not groups:
            self.last_cycle = CycleRecord(predicted=traj, replanned=EMPTY_INDEX,
                                          replanned_traj=np.zeros((0, *traj.shape[1:])),
                                          failed=EMPTY_INDEX, **record)
            return
        predicted = traj.copy()  # resolution rewrites rows of traj below

        def take(a):
            return np.ascontiguousarray(a[idx])

        sit = Situation(est.t, take(est.state), take(r.waypoints), take(r.n_waypoints),
                        take(est.leg), take(r.altitude), take(r.cruise_speed), radius,
                        take(self.gains), take(params), take(self.accept), traj,
                        self.collider, cfg, fixed, fixed_radius, take(wind), body)
        replanned, failed, events = self._resolve(sit, groups, idx, traj, est.t)
        self._tick("resolution", clock)
        rows = np.searchsorted(idx, replanned)
        self.last_cycle = CycleRecord(predicted=predicted, replanned=np.array(replanned, np.int64),
                                      replanned_traj=traj[rows], failed=np.array(failed, np.int64),
                                      events=tuple(events), **record)

    def _resolve(self, sit: Situation, groups: list, idx: np.ndarray, traj: np.ndarray,
                 t: float) -> tuple[list[int], list[int], list]:
        """Resolve each conflict cluster of ``groups`` (rows of ``idx``, the airborne
        vehicles) in turn and apply its choices at time ``t`` [s]; rows of ``traj`` become
        the new predictions, so later clusters plan around them. Returns the vehicles whose
        intent changed (sorted), those left without a conflict-free one, and the events."""
        replanned: list[int] = []
        failed: list[int] = []
        events: list[tuple[float, str, tuple[int, ...], str]] = []
        obstacles = Obstacles.of(sit)  # kept with each cluster's choices, for the next
        # once per cycle: with a fallback, the applied table is a widened configuration's
        table, seg = self.config.applied_actions(), self.config.horizon_s / self.config.segments
        for group in groups:
            res = resolve_cluster(sit, group, obstacles)
            self._count(res)
            for u, choice in res.choices.items():
                g = int(idx[u])
                if not choice.ok:
                    self.stats.failed_vehicles.add(g)
                if self._set_intent(g, [tuple(table[a]) for a in choice.actions], t, seg):
                    replanned.append(g)
                traj[u] = choice.traj  # later clusters plan around the new intent
            events += _cycle_events(t, idx, group, res)
            failed += [int(idx[u]) for u in sorted(res.choices) if not res.choices[u].ok]
        return sorted(replanned), failed, events

    def _count(self, res) -> None:
        """One cluster's resolution into the counters."""
        self.stats.activations += 1
        self.stats.failures += res.failures > 0
        self.stats.decoupled_failures += res.decoupled_failures > 0
        self.stats.vehicle_failures += res.failures
        self.stats.vehicle_resolutions += len(res.choices)
        self.stats.orders_tried += res.orders_tried

    def _set_intent(self, g: int, offsets: list, t: float, seg: float) -> bool:
        """Vehicle g's intent from time ``t`` [s]: ``offsets`` (altitude [m], lateral [m],
        speed [m/s]) one per segment of ``seg`` [s]. Returns whether it changed."""
        it = self.intent
        before = (it.t0[g].copy(), it.t1[g].copy(), it.dh[g].copy(), it.dlat[g].copy(),
                  it.dv[g].copy())
        it.t0[g] = it.t1[g] = it.dh[g] = it.dlat[g] = it.dv[g] = 0.0
        for j, offset in enumerate(offsets):
            it.t0[g, j] = t + j * seg
            it.t1[g, j] = t + (j + 1) * seg
            it.dh[g, j], it.dlat[g, j], it.dv[g, j] = offset
        after = (it.t0[g], it.t1[g], it.dh[g], it.dlat[g], it.dv[g])
        self._intents_end = max(self._intents_end, float(it.t1[g].max()))
        self._refs_cached = (np.inf, -np.inf, None)
        self._pred_valid[g] = False  # new intent: predict afresh next cycle
        return any(not np.array_equal(b, a) for b, a in zip(before, after, strict=True))


def _predict_then_wind(state, waypoints, n_waypoints, leg, altitude, speed, gains, params,
                       accept, t0s, t1s, dh, dlat, dv, wind, t0, dt, steps, substeps):
    """:func:`predict` with the wind among the row arrays (for splitting by rows)."""
    return predict(state, waypoints, n_waypoints, leg, altitude, speed, gains, params, accept,
                   t0s, t1s, dh, dlat, dv, t0, dt, steps, wind, substeps)




def _traffic_conflicts(traj: np.ndarray, radius: np.ndarray, fixed: np.ndarray,
                       fixed_radius: np.ndarray, margin: float) -> np.ndarray:
    """(n,) first sample interval at which each predicted trajectory (n, K + 1, 3) meets a
    traffic path of ``fixed`` (M, K + 1, 3), -1 if none (radii [m], margin [m])."""
    if not len(fixed):
        return np.full(len(traj), -1, dtype=np.int64)
    return np.array([first_conflict_with(traj[u], float(radius[u]), fixed, fixed_radius,
                                         float(margin)) for u in range(len(traj))],
                    dtype=np.int64)


def _cycle_events(t: float, idx: np.ndarray, group: list[int], res) -> list:
    """Telemetry events of one cluster's resolution: activation, then failure / reorder."""
    members = tuple(int(idx[u]) for u in group)
    out = [(t, "activation", members, f"cluster of {len(members)} resolved "
            f"({sum(bool(c.actions) for c in res.choices.values())} manoeuvring)")]
    if res.orders_tried > 1:
        out.append((t, "reorder", members, f"fixed priority order left {res.decoupled_failures} "
                    f"without a conflict-free sequence; {res.orders_tried} orders tried, "
                    f"chosen leaves {res.failures}"))
    if res.failures:
        bad = tuple(int(idx[u]) for u in sorted(res.choices) if not res.choices[u].ok)
        out.append((t, "failure", bad, f"{len(bad)} of {len(members)} without a "
                    "conflict-free sequence"))
    return out

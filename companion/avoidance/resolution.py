"""Conflict resolution (paper section 2.5): a search tree of manoeuvre sequences per UAV, A* on
the cumulative deviation from the long-term route, decoupled in priority order; plus priority
reordering within the cluster when the decoupled pass fails (the paper's future work).
"""

from __future__ import annotations

import dataclasses
import heapq
import itertools
from dataclasses import dataclass, field

import numpy as np

from companion.avoidance.config import AvoidanceConfig
from companion.avoidance.conflicts import (
    first_conflicts_near,
    terrain_conflicts,
    trajectory_boxes,
)
from companion.avoidance.prediction import predict
from companion.terrain.collision import TerrainCollider


@dataclass(frozen=True)
class Situation:
    """Everything resolution needs at one cycle, for the n active vehicles (local indices).

    Arrays are the autonomy's view: estimated states, routes, current legs and the current
    predicted trajectories ``traj`` (n, K + 1, 3) of every vehicle's present intent;
    ``fixed`` (M, K + 1, 3) the predicted paths of non-cooperative traffic (radii
    ``fixed_radius`` (M,) [m]), an obstacle to every vehicle whatever its priority.
    """

    t0: float
    state: np.ndarray
    waypoints: np.ndarray
    n_waypoints: np.ndarray
    leg: np.ndarray
    altitude: np.ndarray
    speed: np.ndarray
    radius: np.ndarray
    gains: np.ndarray
    params: np.ndarray
    accept: np.ndarray
    traj: np.ndarray
    collider: TerrainCollider | None
    config: AvoidanceConfig
    fixed: np.ndarray = field(default_factory=lambda: np.zeros((0, 1, 3)))
    fixed_radius: np.ndarray = field(default_factory=lambda: np.zeros(0))
    wind: np.ndarray | None = None  # (n, 3) air-mass velocity ENU [m/s]; None: still air
    #: (n,) radius against the terrain [m] where it differs from ``radius`` (which then
    #: carries each vehicle's tracking margin for UAV-UAV separation); None: ``radius``
    terrain_radius: np.ndarray | None = None


@dataclass(frozen=True)
class Choice:
    """Resolution outcome for one vehicle: action indices per segment and its trajectory."""

    actions: tuple[int, ...]
    traj: np.ndarray
    cost: float
    ok: bool


def _predict_sequences(sit: Situation, u: int, sequences: list[tuple[int, ...]],
                       rows: dict | None = None) -> np.ndarray:
    """(len(sequences), K + 1, 3) predictions of vehicle u flying each action sequence.
    ``rows``: a cache {count: vehicle u's inputs repeated count times}, kept by the caller
    across calls for the same vehicle."""
    cfg = sit.config
    table = cfg.actions()
    m, s_max = len(sequences), cfg.segments
    seg = cfg.horizon_s / s_max
    t0 = np.zeros((m, s_max))
    t1 = np.zeros((m, s_max))
    dh, dl, dv = np.zeros((m, s_max)), np.zeros((m, s_max)), np.zeros((m, s_max))
    for r, seq in enumerate(sequences):
        for j, a in enumerate(seq):
            t0[r, j] = sit.t0 + j * seg
            t1[r, j] = sit.t0 + (j + 1) * seg
            dh[r, j], dl[r, j], dv[r, j] = table[a]
    rows = {} if rows is None else rows
    if m not in rows:
        rep = np.zeros(m, dtype=np.int64) + u
        wind = np.zeros((len(sit.state), 3)) if sit.wind is None else sit.wind
        rows[m] = tuple(np.ascontiguousarray(a[rep]) for a in (
            sit.state, sit.waypoints, sit.n_waypoints, sit.leg, sit.altitude, sit.speed,
            sit.gains, sit.params, sit.accept, wind))
    state, wp, n_wp, leg, alt, speed, gains, params, accept, wind = rows[m]
    traj, _, _ = predict(state, wp, n_wp, leg, alt, speed, gains, params, accept, t0, t1, dh,
                         dl, dv, sit.t0, cfg.dt_s, cfg.steps, wind, cfg.substeps)
    return traj


def sequence_cost(config: AvoidanceConfig, seq: tuple[int, ...],
                  per_action: tuple[float, ...] | None = None) -> float:
    """Cumulative deviation from the long-term route commanded by a sequence [m s].

    Each segment of duration T_s costs (|dh| + |dlat| + |dv| T_s / 2) T_s: the altitude or
    lateral offset held over it, and for a speed change the along-track displacement it builds
    up. Commanded rather than flown deviation keeps climb and descend of one increment equal
    (the paper's Fig. 17 discussion), so the tie-break decides: climb first.
    """
    per_action = _action_costs(config) if per_action is None else per_action
    return float(sum(per_action[a] for a in seq))


def _action_costs(config: AvoidanceConfig) -> tuple[float, ...]:
    """Each action's cost over one segment [m s] (see :func:`sequence_cost`)."""
    table = config.actions()
    seg = config.horizon_s / config.segments
    return tuple(float((abs(a[0]) + abs(a[1]) + abs(a[2]) * seg / 2) * seg) for a in table)


@dataclass
class Obstacles:
    """The trajectories vehicles plan around in one cycle: ``traj`` (M, K + 1, 3) [m] of the
    fleet (then non-cooperative traffic) with radii ``radius`` (M,) [m], the rows in force
    ``active`` (M,) and each row's bounds grown by its radius plus half the margin (``lo``,
    ``hi`` (M, 3), :func:`trajectory_boxes`). A candidate is tested only against the rows
    whose bounds meet its own (:func:`first_conflicts_near`): against its neighbours, not
    the whole fleet. Built once a cycle; a cluster's members are withdrawn while it is
    resolved and put back with their chosen trajectories."""

    traj: np.ndarray
    radius: np.ndarray
    active: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    margin: float

    @classmethod
    def of(cls, sit: Situation) -> Obstacles:
        """The fleet's trajectories of ``sit`` and its traffic, all in force."""
        fixed = sit.fixed.reshape(-1, *sit.traj.shape[1:])  # (0, 1, 3) when there is none
        traj = np.ascontiguousarray(np.concatenate([sit.traj, fixed]), dtype=np.float64)
        radius = np.ascontiguousarray(np.concatenate([sit.radius, sit.fixed_radius]),
                                      dtype=np.float64)
        margin = sit.config.separation_margin_m
        lo, hi = trajectory_boxes(traj, radius + 0.5 * margin)
        return cls(traj, radius, np.ones(len(traj), bool), lo, hi, margin)

    def replace(self, row: int, traj: np.ndarray) -> None:
        """Row ``row`` now flies ``traj`` (K + 1, 3) and is in force."""
        self.traj[row] = traj
        lo, hi = trajectory_boxes(traj[None], self.radius[row:row + 1] + 0.5 * self.margin)
        self.lo[row], self.hi[row] = lo[0], hi[0]
        self.active[row] = True

    def withdraw(self, rows: list[int]) -> tuple:
        """Take ``rows`` out of force; returns what :meth:`restore` puts back."""
        rows = np.asarray(rows, dtype=np.int64)
        saved = (rows, self.traj[rows].copy(), self.lo[rows].copy(), self.hi[rows].copy(),
                 self.active[rows].copy())
        self.active[rows] = False
        return saved

    def restore(self, saved: tuple) -> None:
        rows, traj, lo, hi, active = saved
        self.traj[rows], self.lo[rows], self.hi[rows], self.active[rows] = traj, lo, hi, active

    def first_conflicts(self, trajs: np.ndarray, radius: float) -> np.ndarray:
        """(C,) first conflict interval of each of ``trajs`` (C, K + 1, 3), exclusion
        ``radius`` [m], with the rows in force (-1: none)."""
        return first_conflicts_near(np.ascontiguousarray(trajs), float(radius), self.traj,
                                    self.radius, self.active, self.lo, self.hi, self.margin)


def plan_vehicle(sit: Situation, u: int, obstacles: Obstacles) -> Choice:
    """A* over manoeuvre sequences for vehicle u against fixed obstacle trajectories.

    Nodes are prefixes of actions (one per segment) keyed by their cumulative deviation
    (:func:`sequence_cost`; additive, so a prefix's cost bounds all its completions). A prefix
    whose trajectory (rest of the horizon back on the route) is conflict-free is a solution;
    the first solution popped is the least-deviation one. Children whose first conflict falls
    inside their own prefix window cannot be saved by later segments and are dropped. Ties go
    to the earlier-pushed node: earlier manoeuvres first, and climb before descend.
    """
    cfg = sit.config
    n_act = len(cfg.actions())
    steps_per_seg = cfg.steps / cfg.segments
    evaluated: list[tuple[int, float, tuple[int, ...], np.ndarray]] = []
    heap: list = []
    counter = itertools.count()
    rows: dict = {}  # vehicle u's inputs, gathered once per batch size
    per_action = _action_costs(cfg)  # for sequence_cost, once per search

    def evaluate(seqs: list[tuple[int, ...]]) -> None:
        trajs = _predict_sequences(sit, u, seqs, rows)
        r_terrain = sit.radius if sit.terrain_radius is None else sit.terrain_radius
        hits = terrain_conflicts(sit.collider, trajs, np.full(len(seqs), r_terrain[u])) \
            if sit.collider is not None else np.full(len(seqs), -1)
        ks = obstacles.first_conflicts(trajs, sit.radius[u])
        for r, seq in enumerate(seqs):
            k = int(ks[r])
            if hits[r] >= 0 and (k < 0 or hits[r] < k):
                k = int(hits[r])
            cost = sequence_cost(cfg, seq, per_action)
            evaluated.append((k, cost, seq, trajs[r]))
            window = round(len(seq) * steps_per_seg)
            if k < 0:
                heapq.heappush(heap, (cost, next(counter), seq, trajs[r], True))
            elif len(seq) < cfg.segments and k >= window:
                heapq.heappush(heap, (cost, next(counter), seq, None, False))

    evaluate([()])
    while heap:
        key, _, seq, traj, solved = heapq.heappop(heap)
        if solved:
            return Choice(seq, traj, key, True)
        evaluate([(*seq, a) for a in range(n_act)])
    # no conflict-free sequence: fly the one that meets the conflict latest (then least cost)
    _, total, seq, traj = max(evaluated, key=lambda e: (e[0] if e[0] >= 0 else 1 << 30, -e[1]))
    return Choice(seq, traj, total, False)


def resolve_in_order(sit: Situation, cluster: list[int], order: list[int],
                     obstacles: Obstacles | None = None) -> tuple[dict[int, Choice], int]:
    """Decoupled resolution: each vehicle of ``order`` plans around the fixed trajectories of
    everyone outside the cluster and of the cluster members already planned (higher priority);
    lower-priority members are ignored. Returns the choices and the number of failures.
    ``obstacles`` (default: built from ``sit``) is left as it was given."""
    obstacles = Obstacles.of(sit) if obstacles is None else obstacles
    saved = obstacles.withdraw(cluster)  # members count once planned, with their new path
    choices: dict[int, Choice] = {}
    failures = 0
    try:
        for u in order:
            choice = plan_vehicle(sit, u, obstacles)
            choices[u] = choice
            obstacles.replace(u, choice.traj)
            failures += not choice.ok
    finally:
        obstacles.restore(saved)
    return choices, failures


def candidate_orders(cluster: list[int], failed_first: list[int], limit: int):
    """Priority orders to try after the fixed one fails: vehicles that failed moved to the
    front first, then the remaining permutations in lexicographic order; at most ``limit``."""
    seen = {tuple(cluster)}
    yielded = 0
    front = [*failed_first, *[c for c in cluster if c not in failed_first]]
    for order in itertools.chain([tuple(front)], itertools.permutations(cluster)):
        if yielded >= limit:
            return
        if order in seen:
            continue
        seen.add(order)
        yielded += 1
        yield list(order)


@dataclass(frozen=True)
class Resolution:
    """A cluster's resolution: chosen manoeuvres, failures of the chosen and the fixed order."""

    choices: dict[int, Choice]
    failures: int
    decoupled_failures: int
    orders_tried: int


def resolve_cluster(sit: Situation, cluster: list[int],
                    obstacles: Obstacles | None = None) -> Resolution:
    """Resolve one conflict cluster; the priority order is the cluster's index order.

    In "reorder" mode a failed decoupled pass is retried with other orders (bounded) until one
    has no failures; the best order found is used for this activation only, so the fixed
    priorities are restored for the next one. ``obstacles`` (the cycle's, :meth:`Obstacles.of`;
    default: built from ``sit``) then holds the members' chosen trajectories, for the
    clusters resolved after this one.
    """
    obstacles = Obstacles.of(sit) if obstacles is None else obstacles
    base = sorted(cluster)
    choices, failures = resolve_in_order(sit, base, base, obstacles)
    decoupled = failures
    tried = 1
    if failures and sit.config.mode == "reorder" and len(base) > 1:
        failed = [u for u in base if not choices[u].ok]
        best = (failures, sum(c.cost for c in choices.values()), choices)
        for order in candidate_orders(base, failed, sit.config.max_orders - 1):
            tried += 1
            alt, f = resolve_in_order(sit, base, order, obstacles)
            cost = sum(c.cost for c in alt.values())
            if (f, cost) < best[:2]:
                best = (f, cost, alt)
            if f == 0:
                break
        failures, _, choices = best
    if failures and sit.config.fallback:
        wide = dataclasses.replace(sit, config=sit.config.widened())
        alt, f = resolve_in_order(wide, base, base, obstacles)
        if f < failures:
            failures, choices = f, alt
    for u, choice in choices.items():
        obstacles.replace(u, choice.traj)
    return Resolution(choices, failures, decoupled, tried)

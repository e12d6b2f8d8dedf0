"""The route planner facade: cached maps per altitude, candidates, validation by flight, and
the paper's replan/failure accounting (section 3.2, eqs 11-12).

Accounting (per planning *attempt*, i.e. one mission), as the paper words it: candidate routes
are tried shortest first; a candidate whose validation flight touches the terrain and is
replaced by the next one is a *replan*; when every alternative collides with the terrain the
attempt is a *failure* (``cause`` "collision"). So an attempt with k collided candidates before a
good one has k replans; a failed attempt with k candidates has k - 1 replans and 1 failure.
Two other ways an attempt ends without a route are not the paper's failures and are told
apart: ``cause`` "unreachable" (no candidate at all: start or goal blocked, the goal enclosed
on the roadmap) and "timeout" (no candidate collided with the terrain but one did not finish
in time: the vehicle cannot follow it; such candidates are ``timeouts``, not replans).
``limited`` says a failure ran into the ``alternatives`` limit (more alternatives existed).
"""

from __future__ import annotations

import itertools
import math
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from companion import checks
from companion.model import PHI_MAX, TAU_PHI, G
from companion.planner.obstacles import ObstacleMap, build_obstacle_map
from companion.planner.roadmap import Roadmap, build_roadmap
from companion.planner.route import (
    RouteRequest,
    iter_shortest_paths,
    make_flyable,
    paper_weights,
    polyline_length,
    straighten,
    turn_aware_weights,
)
from companion.planner.validate import fly_routes
from companion.terrain.terrain import Terrain


@dataclass(frozen=True)
class PlannerConfig:
    """Route planner settings.

    Attributes
    ----------
    mode : "paper" or "improved"
        Paper: shortest Voronoi path, every roadmap vertex a waypoint. Improved: chain costs
        grow where clearance < turn radius R, the path is straightened wherever a chord keeps
        R of clearance, and corners the vehicle cannot fly at cruise speed (fly-by distance
        or fillet arc not free) are cut where the chord is free.
    alternatives : int
        At most this many candidate routes per attempt (1 = no replanning); each is searched
        only when the one before it failed its validation flight.
    spacing_m : float
        Boundary sampling of the Voronoi roadmap [m].
    slab_margin_m, inflate_margin_m : float
        Slab half-thickness and obstacle inflation beyond the exclusion radius [m].
    altitude_step_m, radius_step_m : float
        Map cache quanta: maps are built at the rounded altitude with the slab widened by half a
        step, and at the radius rounded up (both conservative).
    cache_size : int
        Maps kept (least recently used are dropped).
    dt_s : float
        Validation flight step [s].
    """

    mode: Literal["paper", "improved"] = "improved"
    alternatives: int = 5
    spacing_m: float = 8.0
    slab_margin_m: float = 2.0
    inflate_margin_m: float = 1.0
    altitude_step_m: float = 1.0
    radius_step_m: float = 0.5
    cache_size: int = 64
    dt_s: float = 0.1

    def __post_init__(self) -> None:
        checks.one_of("planner.mode", self.mode, ("paper", "improved"))
        checks.integer("planner.alternatives", self.alternatives, 1)
        for name in ("spacing_m", "altitude_step_m", "radius_step_m", "dt_s"):
            checks.positive(f"planner.{name}", getattr(self, name))
        for name in ("slab_margin_m", "inflate_margin_m"):
            checks.non_negative(f"planner.{name}", getattr(self, name))


@dataclass(frozen=True)
class PlanResult:
    """One planning attempt.

    Attributes
    ----------
    waypoints : (K, 3) float64 or None
        The route at the mission altitude [m] (None when the attempt failed).
    length_m : float
        Route length [m] (NaN when failed).
    replans : int
        Candidates that collided and were replaced (eq 11's numerator).
    failed : bool
        No candidate was flyable (eq 12's numerator).
    reason : str
        Why it failed ("" on success).
    candidates : int
        Candidate routes searched (tried, or found when there was none to try).
    cause : str
        Why it failed, as counted: "collision" (every alternative collides: eq 12's failure),
        "unreachable" (no candidate route), "timeout" (none collided, one could not be
        followed in time); "" on success.
    timeouts : int
        Candidates that did not finish in time without touching the terrain.
    limited : bool
        It failed with ``alternatives`` candidates tried (the limit, not the city, ended it).
    """

    waypoints: np.ndarray | None
    length_m: float
    replans: int
    failed: bool
    reason: str = ""
    candidates: int = 0
    cause: str = ""
    timeouts: int = 0
    limited: bool = False
    #: How it leaves the ground: "" (not planned from the ground), "vertical", "along its
    #: route" or "climb-out" (:mod:`companion.departure`).
    departure: str = ""
    #: The heading a plane must face to take off [rad, compass] (NaN: any).
    launch_heading: float = math.nan

    def as_dict(self) -> dict:
        """JSON-ready form."""
        wp = None if self.waypoints is None else np.round(self.waypoints, 3).tolist()
        out = {"waypoints": wp,
               "length_m": None if self.waypoints is None else round(self.length_m, 3),
               "replans": self.replans, "failed": self.failed, "reason": self.reason,
               "candidates": self.candidates, "cause": self.cause, "timeouts": self.timeouts,
               "limited": self.limited}
        if self.departure:
            out["departure"] = self.departure
            out["launch_heading_deg"] = None if math.isnan(self.launch_heading) else \
                round(math.degrees(self.launch_heading), 2)
        return out


@dataclass(frozen=True)
class Vehicle:
    """What the planner needs to know about a vehicle: speed, size and model parameters."""

    speed: float  # cruise speed [m/s]
    radius: float  # exclusion radius [m]
    params: np.ndarray  # (8,) model parameters (companion.model.ModelParams row)

    @property
    def turn_radius(self) -> float:
        """Turn radius at cruise speed and full bank, v^2 / (g tan phi_max) [m]."""
        return self.speed**2 / (G * math.tan(float(self.params[PHI_MAX])))


@dataclass
class RoutePlanner:
    """Plans validated routes on one terrain; maps are built once per (altitude, radius)."""

    terrain: Terrain
    config: PlannerConfig = field(default_factory=PlannerConfig)
    _cache: OrderedDict = field(default_factory=OrderedDict, repr=False)
    cold_builds: int = 0

    def map_key(self, altitude: float, radius: float) -> tuple[float, float]:
        """Quantised (altitude, radius) the map for a request is built at."""
        c = self.config
        return (round(altitude / c.altitude_step_m) * c.altitude_step_m,
                math.ceil(radius / c.radius_step_m - 1e-9) * c.radius_step_m)

    def maps(self, altitude: float, radius: float) -> tuple[ObstacleMap, Roadmap]:
        """Obstacle map and roadmap for a request (cached)."""
        key = self.map_key(altitude, radius)
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        c = self.config
        omap = build_obstacle_map(self.terrain, key[0], key[1],
                                  slab_margin=c.slab_margin_m + 0.5 * c.altitude_step_m,
                                  inflate_margin=c.inflate_margin_m)
        entry = (omap, build_roadmap(omap, c.spacing_m))
        self.cold_builds += 1
        self._cache[key] = entry
        while len(self._cache) > c.cache_size:
            self._cache.popitem(last=False)
        return entry

    def candidates(self, start: np.ndarray, goal: np.ndarray, altitude: float,
                   vehicle: Vehicle, count: int | None = None) -> tuple[list[np.ndarray], str]:
        """Raw candidate x/y polylines start -> goal (shortest first), or [] and the reason.

        Use :meth:`finish` to turn a candidate into the flown route (cheap in paper mode);
        the split lets an attempt post-process only the candidates it actually tries.
        """
        source, why = self.candidate_source(start, goal, altitude, vehicle)
        paths = list(itertools.islice(source, count or self.config.alternatives))
        return paths, "" if paths else why

    def candidate_source(self, start: np.ndarray, goal: np.ndarray, altitude: float,
                         vehicle: Vehicle):
        """:meth:`candidates` as an iterator that searches each alternative when asked for
        it (unbounded: the caller applies the limit), and the reason when there is none."""
        start, goal = np.asarray(start, float)[:2], np.asarray(goal, float)[:2]
        omap, roadmap = self.maps(altitude, vehicle.radius)
        free = omap.points_free(np.stack([start, goal]))
        if not free[0]:
            return iter(()), "start is inside an obstacle (or too close) at this altitude"
        if not free[1]:
            return iter(()), "goal is inside an obstacle (or too close) at this altitude"
        if omap.segments_clear(start[None], goal[None])[0]:
            return iter([np.stack([start, goal])]), ""  # open sky or a clear line of sight
        if not len(roadmap.vertices):
            return iter(()), "no roadmap at this altitude"
        req = RouteRequest(start, goal)
        weights = paper_weights(roadmap) if self.config.mode == "paper" else \
            turn_aware_weights(roadmap, vehicle.turn_radius)
        return iter_shortest_paths(roadmap, omap, req, weights), \
            "goal not reachable on the roadmap (enclosed, or no visible roadmap)"

    def finish(self, path: np.ndarray, altitude: float, vehicle: Vehicle) -> np.ndarray:
        """The route flown for a raw candidate: as is (paper) or made flyable (improved)."""
        if self.config.mode == "paper" or len(path) <= 2:
            return path
        omap, _ = self.maps(altitude, vehicle.radius)
        r_turn = vehicle.turn_radius
        lead_in = 2.0 * vehicle.speed * float(vehicle.params[TAU_PHI])
        margin = 2.0 * round(0.5 * r_turn)  # quantised so the grown-obstacle cache stays small
        return make_flyable(omap, straighten(omap, path, margin), 1.2 * r_turn, lead_in)

    def route(self, start, goal, altitude: float, vehicle: Vehicle) -> np.ndarray | None:
        """The first (shortest) route without validation: the warm route query."""
        paths, _ = self.candidates(start, goal, altitude, vehicle, count=1)
        return self.finish(paths[0], altitude, vehicle) if paths else None

    def plan(self, start, goal, altitude: float, vehicle: Vehicle) -> PlanResult:
        """One attempt: candidates, each validated by flight until one is clear."""
        return self.plan_many([start], [goal], [altitude], [vehicle])[0]

    def plan_many(self, starts, goals, altitudes, vehicles: list[Vehicle]) -> list[PlanResult]:
        """Many attempts; validation flights of each round run together (vectorised)."""
        n = len(vehicles)
        limit = self.config.alternatives
        sources, reasons, current = [], [], []
        for s, g, h, v in zip(starts, goals, altitudes, vehicles, strict=True):
            src, why = self.candidate_source(s, g, float(h), v)
            sources.append(src)
            reasons.append(why)  # kept only if the source turns out empty
            current.append(next(src, None))
        tried = np.zeros(n, dtype=int)
        collided = np.zeros(n, dtype=int)
        timeouts = np.zeros(n, dtype=int)
        chosen: list[np.ndarray | None] = [None] * n
        last_collided = np.zeros(n, dtype=bool)
        limited = np.zeros(n, dtype=bool)
        pending = [i for i in range(n) if current[i] is not None]
        while pending:
            routes = [self.finish(current[i], float(altitudes[i]), vehicles[i]) for i in pending]
            check = fly_routes(
                self.terrain.collider, routes,
                np.array([altitudes[i] for i in pending], float),
                np.array([vehicles[i].speed for i in pending]),
                np.array([vehicles[i].radius for i in pending]),
                np.stack([vehicles[i].params for i in pending]), dt=self.config.dt_s)
            nxt = []
            for k, i in enumerate(pending):
                tried[i] += 1
                if check.completed[k]:
                    chosen[i] = routes[k]
                    continue
                hit = bool(check.collided[k])
                collided[i] += hit
                timeouts[i] += not hit
                last_collided[i] = hit
                current[i] = next(sources[i], None) if tried[i] < limit else None
                if current[i] is not None:
                    nxt.append(i)
                else:
                    limited[i] = tried[i] >= limit
            pending = nxt
        results = []
        for i in range(n):
            if chosen[i] is not None:  # every failed candidate before it was replaced
                wp = np.column_stack([chosen[i], np.full(len(chosen[i]), float(altitudes[i]))])
                results.append(PlanResult(wp, polyline_length(chosen[i]), int(collided[i]),
                                          False, "", int(tried[i]), "", int(timeouts[i])))
            elif not tried[i]:
                results.append(PlanResult(None, float("nan"), 0, True, reasons[i], 0,
                                          "unreachable"))
            else:  # the last candidate tried was not replaced
                replans = int(collided[i] - last_collided[i])
                if timeouts[i]:
                    cause, why = "timeout", "route not completed in time (vehicle cannot follow it)"
                else:
                    cause, why = "collision", "every candidate route collides with terrain"
                results.append(PlanResult(None, float("nan"), replans, True, why, int(tried[i]),
                                          cause, int(timeouts[i]), bool(limited[i])))
        return results


def rates(results: list[PlanResult]) -> dict:
    """The paper's metrics over attempts: replan rate (eq 11) and failure rate (eq 12) [%],
    with the paper's counting (:mod:`companion.planner.planner`); attempts that ended without
    a route for another reason are counted beside them, not in them."""
    attempts = len(results)
    replans = sum(r.replans for r in results)
    failures = sum(r.cause == "collision" for r in results)

    def pct(k: int) -> float:
        return 100.0 * k / attempts if attempts else 0.0

    replanned = sum(r.replans > 0 for r in results)
    return {"attempts": attempts, "replans": replans, "failures": failures,
            "replan_rate": pct(replans), "failure_rate": pct(failures),
            "attempts_replanned": replanned, "attempts_replanned_share": pct(replanned),
            "unreachable": sum(r.cause == "unreachable" for r in results),
            "timed_out": sum(r.cause == "timeout" for r in results),
            "timeout_candidates": sum(r.timeouts for r in results),
            "failures_at_the_limit": sum(r.limited for r in results),
            "without_route": sum(r.failed for r in results)}


def vehicle_of(spec, classes) -> Vehicle:
    """:class:`Vehicle` of a mission vehicle spec (``companion.mission.VehicleSpec``)."""
    from companion.model import ModelParams

    return Vehicle(float(spec.cruise_speed_mps), float(spec.exclusion_radius_m),
                   ModelParams.from_classes([classes[spec.vehicle_class]]).array[0])


def plan_mission(planner: RoutePlanner, mission, classes,
                 from_the_ground: bool = False) -> list[PlanResult]:
    """Routes for every vehicle of a mission, in mission order.

    Vehicles with a ``goal`` are planned; vehicles with explicit ``waypoints`` keep their route,
    which is validated by flight like a planned one (no alternatives: a collision is a failure).
    ``from_the_ground``: the vehicles take off from their starts (MAVLink flights), so each
    plane's climb is planned too (:func:`companion.planner.departures.plan_departures`); the
    in-process simulation starts them in the air at the mission altitude.
    """
    vehicles = [vehicle_of(v, classes) for v in mission.vehicles]
    planned = [i for i, v in enumerate(mission.vehicles) if v.waypoints is None]
    given = [i for i, v in enumerate(mission.vehicles) if v.waypoints is not None]
    results: list[PlanResult | None] = [None] * len(vehicles)
    specs = mission.vehicles
    for i, r in zip(planned, planner.plan_many(
            [np.array(specs[i].start) for i in planned], [np.array(specs[i].goal) for i in planned],
            [specs[i].altitude_m for i in planned], [vehicles[i] for i in planned]),
            strict=True):
        results[i] = r
    if given:
        routes = [np.array(specs[i].route, float) for i in given]
        check = fly_routes(planner.terrain.collider, routes,
                           np.array([specs[i].altitude_m for i in given], float),
                           np.array([vehicles[i].speed for i in given]),
                           np.array([vehicles[i].radius for i in given]),
                           np.stack([vehicles[i].params for i in given]),
                           dt=planner.config.dt_s)
        for k, i in enumerate(given):
            wp = np.column_stack([routes[k], np.full(len(routes[k]), specs[i].altitude_m)])
            ok = bool(check.completed[k])
            results[i] = PlanResult(wp, polyline_length(routes[k]), 0, not ok,
                                    "" if ok else "the given waypoints collide with terrain", 1)
    if from_the_ground:
        from companion.planner.departures import plan_departures

        results = plan_departures(planner, mission, classes, vehicles, results)
    return results  # type: ignore[return-value]

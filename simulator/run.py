"""Run a mission file in the fast fleet simulator: file -> checks -> plan -> routes -> fly."""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass

import numpy as np

from companion.mission import check_against_terrain, load_mission, mission_arrays
from companion.planner.planner import PlannerConfig, PlanResult, RoutePlanner, plan_mission
from companion.routes import Routes
from companion.terrain.terrain import load_terrain
from companion.vehicles import load_vehicle_classes
from simulator.fleet import SimConfig, SimResult, simulate


@dataclass(frozen=True)
class MissionRun:
    """A planned and flown mission: the plans (mission order) and the flight of those that
    have a route (vehicles whose planning failed stay on the ground)."""

    plans: list[PlanResult]
    flight: SimResult | None

    def summary(self) -> dict:
        """JSON-ready summary: the flight's figures plus planning counts."""
        out = self.flight.summary() if self.flight is not None else {
            "uavs": 0, "sim_s": 0.0, "steps": 0, "wall_s": 0.0, "realtime_factor": 0.0,
            "uav_steps_per_s": 0, "arrived": 0, "terrain_collisions": 0, "uav_conflicts": 0,
            "losses_of_separation": 0, "activations": 0, "resolution_failures": 0}
        out["planned"] = len(self.plans)
        out["plan_failures"] = sum(p.failed for p in self.plans)
        out["plan_replans"] = sum(p.replans for p in self.plans)
        return out


def routes_from_mission(arrays, plans: list[PlanResult] | None = None) -> Routes:
    """:class:`Routes` from :class:`companion.mission.MissionArrays` (same vehicle order);
    with ``plans``, each vehicle flies its planned waypoints and failed plans are left out."""
    params = np.column_stack([arrays.tau_gamma, arrays.tau_phi, arrays.tau_v, arrays.v_min,
                              arrays.v_max, arrays.phi_max, arrays.gamma_min, arrays.gamma_max])
    n = len(arrays.ids)
    keep = np.arange(n) if plans is None else np.array([i for i in range(n)
                                                        if not plans[i].failed], dtype=int)
    if plans is None:
        waypoints, n_wp = np.asarray(arrays.waypoints, float), np.asarray(arrays.n_waypoints)
    else:
        width = max([len(plans[i].waypoints) for i in keep], default=2)
        waypoints = np.zeros((n, width, 3))
        n_wp = np.full(n, 2, dtype=np.int64)
        for i in keep:
            wp = plans[i].waypoints
            waypoints[i, :len(wp)] = wp
            waypoints[i, len(wp):] = wp[-1]
            n_wp[i] = len(wp)
    return Routes(
        ids=tuple(arrays.ids[i] for i in keep),
        waypoints=np.ascontiguousarray(waypoints[keep], dtype=np.float64),
        n_waypoints=np.asarray(n_wp[keep], dtype=np.int64),
        altitude=np.asarray(arrays.altitude, dtype=np.float64)[keep],
        cruise_speed=np.asarray(arrays.cruise_speed, dtype=np.float64)[keep],
        radius=np.asarray(arrays.radius, dtype=np.float64)[keep],
        departure=np.asarray(arrays.departure, dtype=np.float64)[keep],
        params=np.ascontiguousarray(params[keep], dtype=np.float64),
    )


def run_mission_file(
    path: str | os.PathLike,
    *,
    terrain_override: str | os.PathLike | None = None,
    dt: float = 0.1,
    t_max: float | None = None,
    planner: PlannerConfig | None = None,
    avoidance: bool = True,
) -> MissionRun:
    """Load, check, plan (vehicles with a goal) and fly a mission file's vehicles.

    ``avoidance=False`` flies without collision avoidance whatever the mission says.

    Raises
    ------
    UserError
        Bad mission file, unknown vehicle class, unreadable terrain, or a start/goal inside or
        too close to a building.
    """
    classes = load_vehicle_classes()
    mission = load_mission(path, classes)
    terrain_path = terrain_override if terrain_override is not None else \
        mission.resolved_terrain(path)
    terrain = load_terrain(terrain_path, seed=mission.seed)
    check_against_terrain(mission, terrain, str(path))
    avoid = mission.avoidance.config()
    if not avoidance:
        avoid = dataclasses.replace(avoid, enabled=False)
    config = SimConfig(dt=dt, t_max=t_max, seed=mission.seed, avoidance=avoid)
    plans = plan_mission(RoutePlanner(terrain, planner or PlannerConfig()), mission, classes)
    routes = routes_from_mission(mission_arrays(mission, classes), plans)
    flight = simulate(routes, terrain, config) if len(routes) else None
    return MissionRun(plans, flight)

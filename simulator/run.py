"""Run a mission file in the fast fleet simulator: file -> checks -> plan -> routes -> fly."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from companion.planner.planner import PlannerConfig, PlanResult
from companion.prepare import prepare_mission
from companion.telemetry.static import log_scene
from simulator.fleet import SimConfig, SimResult, simulate


@dataclass(frozen=True)
class MissionRun:
    """A planned and flown mission: the plans (mission order) and the flight of those that
    have a route (vehicles whose planning failed stay on the ground)."""

    plans: list[PlanResult]
    flight: SimResult | None
    recording: Path | None = None  # the .rrd written, if a view recorded one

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


def run_mission_file(
    path: str | os.PathLike,
    *,
    terrain_override: str | os.PathLike | None = None,
    dt: float = 0.1,
    t_max: float | None = None,
    planner: PlannerConfig | None = None,
    avoidance: bool = True,
    view: Callable[[Sequence[str]], object] | None = None,
) -> MissionRun:
    """Load, check, plan (vehicles with a goal) and fly a mission file's vehicles.

    ``avoidance=False`` flies without collision avoidance whatever the mission says.
    ``view``: a factory of a :class:`companion.telemetry.rerun_view.FleetView` for the flown
    vehicles' ids (e.g. ``functools.partial(FleetView.open, record="out.rrd")``); the scene
    (terrain, obstacle maps and roadmaps at the mission altitudes, routes) and the flight are
    logged, and the view is closed at the end (a recording appears only when all went well).

    Raises
    ------
    UserError
        Bad mission file, unknown vehicle class, unreadable terrain, or a start/goal inside or
        too close to a building.
    """
    prepared = prepare_mission(path, terrain_override)
    mission, terrain = prepared.mission, prepared.terrain
    avoid = mission.avoidance.config()
    if not avoidance:
        avoid = dataclasses.replace(avoid, enabled=False)
    config = SimConfig(dt=dt, t_max=t_max, seed=mission.seed, avoidance=avoid)
    route_planner, plans = prepared.plan(planner or PlannerConfig())
    routes = prepared.routes(plans)
    if view is None:
        return MissionRun(plans, simulate(routes, terrain, config) if len(routes) else None)
    fleet_view = view(routes.ids)
    try:
        log_scene(fleet_view, routes, terrain, route_planner,
                  [(v.altitude_m, v.exclusion_radius_m) for v in mission.vehicles])
        flight = simulate(routes, terrain, config, view=fleet_view) if len(routes) else None
    except BaseException:
        fleet_view.abort()
        raise
    return MissionRun(plans, flight, fleet_view.close())

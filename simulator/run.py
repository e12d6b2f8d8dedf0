"""Run a mission file in the fast fleet simulator: file -> checks -> routes -> simulate."""

from __future__ import annotations

import os

import numpy as np

from companion.mission import check_against_terrain, load_mission, mission_arrays
from companion.terrain.terrain import load_terrain
from companion.vehicles import load_vehicle_classes
from simulator.fleet import Routes, SimConfig, SimResult, simulate


def routes_from_mission(arrays) -> Routes:
    """:class:`Routes` from :class:`companion.mission.MissionArrays` (same vehicle order)."""
    params = np.column_stack([arrays.tau_gamma, arrays.tau_phi, arrays.tau_v, arrays.v_min,
                              arrays.v_max, arrays.phi_max, arrays.gamma_min, arrays.gamma_max])
    return Routes(
        ids=tuple(arrays.ids),
        waypoints=np.ascontiguousarray(arrays.waypoints, dtype=np.float64),
        n_waypoints=np.asarray(arrays.n_waypoints, dtype=np.int64),
        altitude=np.asarray(arrays.altitude, dtype=np.float64),
        cruise_speed=np.asarray(arrays.cruise_speed, dtype=np.float64),
        radius=np.asarray(arrays.radius, dtype=np.float64),
        departure=np.asarray(arrays.departure, dtype=np.float64),
        params=np.ascontiguousarray(params, dtype=np.float64),
    )


def run_mission_file(
    path: str | os.PathLike,
    *,
    terrain_override: str | os.PathLike | None = None,
    dt: float = 0.1,
    t_max: float | None = None,
) -> SimResult:
    """Load, check against the terrain, and fly a mission file's vehicles along their routes.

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
    routes = routes_from_mission(mission_arrays(mission, classes))
    return simulate(routes, terrain, SimConfig(dt=dt, t_max=t_max, seed=mission.seed))

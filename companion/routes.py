"""A fleet's routes as struct-of-arrays: what the autonomy flies and the simulator checks."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion import model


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


def routes_from_mission(arrays, plans: list | None = None) -> Routes:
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

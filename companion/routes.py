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

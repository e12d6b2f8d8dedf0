"""A fleet's routes as struct-of-arrays: what the autonomy flies and the simulator checks."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from companion import model
from companion.errors import UserError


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


def pad_routes(routes: Sequence[np.ndarray], width: int | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """Routes of different lengths as one array: ``routes`` N arrays (k_i, D) of waypoints
    (k_i >= 1) → ((N, W, D) float64 with each route's last point repeated to W = the longest
    (or ``width``, at least that), (N,) int64 lengths k_i)."""
    n = np.array([len(w) for w in routes], dtype=np.int64)
    dim = np.asarray(routes[0]).shape[1] if len(routes) else 3
    out = np.zeros((len(routes), max(int(n.max(initial=0)), width or 0, 1), dim))
    for i, w in enumerate(routes):
        out[i, :n[i]] = w
        out[i, n[i]:] = np.asarray(w)[-1]
    return out, n


def routes_from_mission(mission, classes: dict, plans: Sequence | None = None) -> Routes:
    """:class:`Routes` of a :class:`companion.mission.Mission`'s vehicles (mission order;
    ``classes`` by name, see :func:`companion.vehicles.load_vehicle_classes`): each flies
    its mission route at its altitude, or with ``plans`` (one per vehicle) its planned
    waypoints, vehicles whose plans failed left out."""
    vs = list(mission.vehicles)
    for i, v in enumerate(vs):
        if v.vehicle_class not in classes:
            raise UserError(f"vehicles[{i}].vehicle_class: unknown vehicle class "
                            f"{v.vehicle_class!r} (known: {', '.join(sorted(classes))})")
    keep = [i for i in range(len(vs)) if plans is None or not plans[i].failed]
    if plans is None:
        legs = [np.array([(*xy, vs[i].altitude_m) for xy in vs[i].route]) for i in keep]
    else:
        legs = [np.asarray(plans[i].waypoints, float) for i in keep]
    waypoints, n_wp = pad_routes(legs, width=2)
    kept = [vs[i] for i in keep]
    return Routes(
        ids=tuple(v.id for v in kept),
        waypoints=np.ascontiguousarray(waypoints, dtype=np.float64),
        n_waypoints=n_wp,
        altitude=np.array([v.altitude_m for v in kept], dtype=np.float64),
        cruise_speed=np.array([v.cruise_speed_mps for v in kept], dtype=np.float64),
        radius=np.array([v.exclusion_radius_m for v in kept], dtype=np.float64),
        departure=np.array([v.departure_s for v in kept], dtype=np.float64),
        params=np.ascontiguousarray(model.ModelParams.from_classes(
            [classes[v.vehicle_class] for v in kept]).array.reshape(-1, 8)),
    )

"""Route validation by flight (paper section 2.4/3.2): fly each candidate route with the
vehicle model and its controllers, checking the swept exclusion sphere against the terrain.

Pure companion code (no simulator truth effects): this is the planner's own prediction.
Vectorised over many routes at once so a campaign validates thousands per second.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion import guidance, model
from companion.terrain.collision import TerrainCollider

ACCEPT_RADIUS_M = 5.0


@dataclass(frozen=True)
class FlightCheck:
    """Outcome of validation flights, one entry per route.

    Attributes
    ----------
    collided : (M,) bool
        The swept sphere touched the terrain.
    completed : (M,) bool
        The route was flown to its end without contact within the time limit.
    t_contact : (M,) float64
        Simulated time of first contact [s] (NaN if none).
    contact : (M, 3) float64
        Centre position at first contact [m] (NaN if none).
    """

    collided: np.ndarray
    completed: np.ndarray
    t_contact: np.ndarray
    contact: np.ndarray


def fly_routes(
    collider: TerrainCollider,
    waypoints: list[np.ndarray],
    altitude: np.ndarray,
    speed: np.ndarray,
    radius: np.ndarray,
    params: np.ndarray,
    dt: float = 0.1,
    anticipation: float = 1.0,
    wind: np.ndarray | None = None,
) -> FlightCheck:
    """Fly M routes (each (K_i, 2) or (K_i, 3) waypoints [m]) at their altitudes.

    Parameters
    ----------
    altitude, speed, radius : (M,) float64
        Mission altitude [m], cruise speed [m/s], exclusion radius [m].
    params : (M, 8) float64
        Model parameters (:class:`companion.model.ModelParams` array).
    dt : float
        Integration and collision-check step [s].
    anticipation : float
        Turn anticipation of the route follower (see :class:`companion.guidance.Gains`).
    wind : (M, 3) float64 or None
        Air-mass velocity drifting each route's vehicle, ENU [m/s] (a forecast, or what
        :mod:`companion.identification` estimated in flight); None: still air.
    """
    m = len(waypoints)
    width = max(len(w) for w in waypoints)
    wp = np.zeros((m, width, 3))
    n_wp = np.empty(m, dtype=np.int64)
    for i, w in enumerate(waypoints):
        k = len(w)
        wp[i, :k, :2] = w[:, :2]
        wp[i, k:, :2] = w[-1, :2]
        wp[i, :, 2] = altitude[i]
        n_wp[i] = k
    length = np.array([np.linalg.norm(np.diff(w[:, :2], axis=0), axis=1).sum()
                       for w in waypoints])
    t_limit = 1.5 * length / speed + 60.0
    gains = guidance.design_gains(params, speed, anticipation).array
    start = wp[:, 0].copy()
    state = model.initial_state(start, guidance.initial_heading(wp), speed)
    leg = np.zeros(m, dtype=np.int64)
    active = np.ones(m, dtype=bool)
    collided = np.zeros(m, dtype=bool)
    completed = np.zeros(m, dtype=bool)
    t_contact = np.full(m, np.nan)
    contact = np.full((m, 3), np.nan)
    accept = np.full(m, ACCEPT_RADIUS_M)
    wind = np.zeros((m, 3)) if wind is None else np.ascontiguousarray(wind, dtype=np.float64)
    t = 0.0
    while active.any():
        idx = np.flatnonzero(active)
        s = state[idx]
        new, leg[idx], done, _ = guidance.closed_loop_step(
            s, model.velocity(s) + wind[idx], wp[idx], n_wp[idx], leg[idx], altitude[idx],
            speed[idx], np.zeros(len(idx)), gains[idx], params[idx], accept[idx], dt,
            wind[idx])
        hit = collider.sweep_hits(np.ascontiguousarray(s[:, :3]), np.ascontiguousarray(new[:, :3]),
                                  np.ascontiguousarray(radius[idx]), check=False)
        if hit.any():
            j = np.flatnonzero(hit)
            frac, _ = collider.first_hits(s[j, :3], new[j, :3], radius[idx[j]])
            t_contact[idx[j]] = t + frac * dt
            contact[idx[j]] = s[j, :3] + frac[:, None] * (new[j, :3] - s[j, :3])
            collided[idx[j]] = True
        state[idx] = new
        t += dt
        completed[idx] = done & ~hit
        active[idx] = ~(hit | done) & (t < t_limit[idx])
    return FlightCheck(collided, completed, t_contact, contact)

"""Route validation by flight (paper section 2.4/3.2): fly each candidate route with the
vehicle model and its controllers, checking the swept exclusion sphere against the terrain.

Pure companion code (no simulator truth effects): this is the planner's own prediction.
Vectorised over many routes at once so a campaign validates thousands per second.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from companion import guidance, model
from companion.guidance import follow_one
from companion.model import GAMMA, PHI, PSI, TAU_GAMMA, TAU_PHI, TAU_V, V, rk4_one
from companion.routes import pad_routes
from companion.terrain.bvh import sweep_any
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
    wp, n_wp = pad_routes([np.column_stack([w[:, :2], np.full(len(w), float(altitude[i]))])
                           for i, w in enumerate(waypoints)])
    length = np.array([np.linalg.norm(np.diff(w[:, :2], axis=0), axis=1).sum()
                       for w in waypoints])
    t_limit = 1.5 * length / speed + 60.0
    gains = guidance.design_gains(params, speed, anticipation).array
    start = wp[:, 0].copy()
    state = model.initial_state(start, guidance.initial_heading(wp), speed)
    collided = np.zeros(m, dtype=bool)
    completed = np.zeros(m, dtype=bool)
    t_contact = np.full(m, np.nan)
    contact = np.full((m, 3), np.nan)
    accept = np.full(m, ACCEPT_RADIUS_M)
    wind = np.zeros((m, 3)) if wind is None else np.ascontiguousarray(wind, dtype=np.float64)
    hit_from = np.full((m, 3), np.nan)
    hit_to = np.full((m, 3), np.nan)
    hit_t = np.full(m, np.nan)
    b = collider.bvh
    _fly(state, wp, n_wp, np.ascontiguousarray(altitude, dtype=np.float64),
         np.ascontiguousarray(speed, dtype=np.float64), gains, params, accept, float(dt), wind,
         t_limit, np.ascontiguousarray(radius, dtype=np.float64), b.node_lo, b.node_hi,
         b.node_left, b.node_right, b.node_start, b.node_count, b.tris, b.tri_lo, b.tri_hi,
         collided, completed, hit_from, hit_to, hit_t)
    j = np.flatnonzero(collided)
    if len(j):  # where on its last step each one touched
        frac, _ = collider.first_hits(hit_from[j], hit_to[j], radius[j])
        t_contact[j] = hit_t[j] + frac * dt
        contact[j] = hit_from[j] + frac[:, None] * (hit_to[j] - hit_from[j])
    return FlightCheck(collided, completed, t_contact, contact)


@njit(cache=True, nogil=True)
def _fly(state, wp, n_wp, altitude, speed, gains, params, accept, dt, wind, t_limit, radius,
         bvh_lo, bvh_hi, left, right, nstart, ncount, tris, tlo, thi,
         collided, completed, hit_from, hit_to, hit_t):
    """The validation flights, vehicle by vehicle (they are independent): the closed loop of
    :func:`companion.guidance.closed_loop_step` step by step (the same numbers, kept in
    registers), each step's swept sphere against the terrain BVH, until the route's end, a
    contact or ``t_limit`` [s]. Writes ``collided``/``completed`` and, for a contact, the
    step's ends ``hit_from``/``hit_to`` [m] and start time ``hit_t`` [s]."""
    a = np.empty((1, 3))
    e = np.empty((1, 3))
    r = np.empty(1)
    out = np.empty(1, dtype=np.bool_)
    for i in range(state.shape[0]):
        x, y, z, psi, gamma, phi, v = (state[i, 0], state[i, 1], state[i, 2], state[i, PSI],
                                       state[i, GAMMA], state[i, PHI], state[i, V])
        route, row_gains, row_params = wp[i], gains[i], params[i]
        wx, wy, wz = wind[i, 0], wind[i, 1], wind[i, 2]
        r[0] = radius[i]
        lg = 0
        t = 0.0
        while True:
            vc = v * np.cos(gamma)
            gamma_ref, phi_ref, v_ref, lg, done, _ = follow_one(
                route, n_wp[i], lg, x, y, z, psi, v, vc * np.sin(psi) + wx,
                vc * np.cos(psi) + wy, v * np.sin(gamma) + wz, altitude[i], speed[i], 0.0,
                row_gains, row_params, accept[i])
            nx, ny, nz, psi, gamma, phi, v = rk4_one(
                x, y, z, psi, gamma, phi, v, gamma_ref, phi_ref, v_ref,
                row_params[TAU_GAMMA], row_params[TAU_PHI], row_params[TAU_V], dt)
            nx += wx * dt
            ny += wy * dt
            nz += wz * dt
            a[0, 0], a[0, 1], a[0, 2] = x, y, z
            e[0, 0], e[0, 1], e[0, 2] = nx, ny, nz
            sweep_any(bvh_lo, bvh_hi, left, right, nstart, ncount, tris, tlo, thi, a, e, r,
                      out)
            if out[0]:
                collided[i] = True
                hit_from[i, 0], hit_from[i, 1], hit_from[i, 2] = x, y, z
                hit_to[i, 0], hit_to[i, 1], hit_to[i, 2] = nx, ny, nz
                hit_t[i] = t
                break
            x, y, z = nx, ny, nz
            t += dt
            if done:
                completed[i] = True
                break
            if not t < t_limit[i]:
                break

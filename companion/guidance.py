"""Route following: cross-track (eq 9) and altitude (eq 10) controllers with leg switching.

Conventions as in :mod:`companion.model`. For a leg from waypoint a to b with unit direction u
(x/y plane), the cross-track error n is the signed distance to the right of the leg [m] and
n' = (ground velocity) . right(u). The paper's laws are

    phi_ref   = -K_n n - K_n' n'                      (eq 9)
    gamma_ref =  K_h h_e - K_h' h'   with h_e = h_ref - z  (eq 10; the damping acts on the
                                                       climb rate h', the vertical velocity)

Beyond the paper, the n term is saturated so the intercept angle to a distant leg is at most
``INTERCEPT_DEG`` (the linear law alone makes a far-off vehicle orbit at full bank), and legs are
switched early by the turn-anticipation distance R tan(dpsi / 2) with R = v^2 / (g tan phi_max).

Gain design (linearised, speed-independent for the lateral loop since n'' = g phi):
lateral  tau_phi s^3 + s^2 + g K_n' s + g K_n = tau_phi (s + p)(s^2 + 2 zeta w s + w^2);
vertical tau_gamma h_e'' + (1 + v K_h') h_e' + v K_h h_e = 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from companion.model import (
    PHI_MAX,
    PSI,
    TAU_GAMMA,
    TAU_PHI,
    G,
    V,
    X,
    Y,
    Z,
    clamp_one,
)
from companion.model import step as _model_step

INTERCEPT_DEG = 45.0
LATERAL_ZETA = 0.7
VERTICAL_ZETA = 1.0
# gains columns
K_N, K_NDOT, K_H, K_HDOT, N_LIMIT, ANTICIPATE = range(6)


@dataclass(frozen=True)
class Gains:
    """Per-vehicle controller gains, ``(N, 6)``: K_n [rad/m], K_n' [rad s/m], K_h [rad/m],
    K_h' [rad s/m], n_limit [m] (cross-track saturation that caps the intercept angle),
    anticipation [-] (fraction of the fly-by distance R tan(dpsi/2) used; 0 = switch legs
    only when the waypoint is reached, as a fly-over waypoint)."""

    array: np.ndarray


def design_gains(params: np.ndarray, cruise_speed: np.ndarray, anticipation: float = 1.0
                 ) -> Gains:
    """Gains for a balanced response (see module docstring for the pole placement).

    Parameters
    ----------
    params : (N, 8) float64
        Model parameters (:class:`companion.model.ModelParams` array).
    cruise_speed : (N,) float64
        Speed the altitude loop is designed at [m/s].
    """
    tau_phi, tau_gamma = params[:, TAU_PHI], params[:, TAU_GAMMA]
    v = np.asarray(cruise_speed, dtype=np.float64)
    w = np.minimum(0.25 / tau_phi, 0.8)  # lateral bandwidth [rad/s], well inside the roll lag
    p = 1.0 / tau_phi - 2 * LATERAL_ZETA * w
    k_ndot = tau_phi * (w**2 + 2 * LATERAL_ZETA * w * p) / G
    k_n = tau_phi * p * w**2 / G
    wh = np.minimum(1.0 / (2.0 * tau_gamma), 1.0)  # vertical bandwidth [rad/s]
    k_h = wh**2 * tau_gamma / v
    k_hdot = np.maximum(0.0, (2 * VERTICAL_ZETA * wh * tau_gamma - 1.0) / v)
    n_limit = k_ndot * v * np.sin(np.deg2rad(INTERCEPT_DEG)) / k_n
    anticipate = np.full(len(v), float(anticipation))
    return Gains(np.ascontiguousarray(np.column_stack([k_n, k_ndot, k_h, k_hdot, n_limit,
                                                       anticipate])))


@njit(cache=True, nogil=True)
def follow_routes(state, velocity, waypoints, n_waypoints, leg, alt_ref, speed_ref, lateral_offset,
                  gains, params, accept_radius):
    """References that fly each vehicle along its route; advances legs.

    Parameters
    ----------
    state : (N, 7) float64
        Vehicle states (as the autonomy sees them).
    velocity : (N, 3) float64
        Ground velocity in ENU [m/s] as measured (GNSS); n' and h' use it, so a steady wind
        leaves no cross-track offset (the air-relative rate would settle at n = K_n'/K_n w).
        Without wind this equals :func:`companion.model.velocity` of the state.
    waypoints : (N, W, 3) float64
        Routes [m]; row i uses waypoints[i, :n_waypoints[i]] (z ignored: altitude is alt_ref).
    n_waypoints : (N,) int64
        Waypoints per route (>= 2).
    leg : (N,) int64
        Current leg (from waypoint leg to leg+1).
    alt_ref, speed_ref : (N,) float64
        Reference altitude [m] and speed [m/s].
    lateral_offset : (N,) float64
        Fly parallel to each leg this far to its right [m] (0 = on the route; avoidance
        manoeuvres use it).
    gains : (N, 5) float64
    params : (N, 8) float64
    accept_radius : (N,) float64
        Distance before the final waypoint at which the route counts as flown [m].

    Returns
    -------
    refs : (N, 3) float64 (saturated to the vehicle limits)
    new_leg : (N,) int64
    arrived : (N,) bool
    cross_track : (N,) float64 signed cross-track error n [m] on the (new) leg
    """
    n = state.shape[0]
    refs = np.empty((n, 3))
    new_leg = np.empty(n, dtype=np.int64)
    arrived = np.zeros(n, dtype=np.bool_)
    xtrack = np.empty(n)
    for i in range(n):
        s = state[i]
        out = follow_one(waypoints[i], n_waypoints[i], leg[i], s[X], s[Y], s[Z], s[PSI], s[V],
                         velocity[i, 0], velocity[i, 1], velocity[i, 2], alt_ref[i],
                         speed_ref[i], lateral_offset[i], gains[i], params[i], accept_radius[i])
        refs[i, 0], refs[i, 1], refs[i, 2], new_leg[i], arrived[i], xtrack[i] = out
    return refs, new_leg, arrived, xtrack


@njit(cache=True, nogil=True, inline="always")
def follow_one(waypoints, n_waypoints, leg, x, y, z, psi, v, vx, vy, vz, alt_ref, speed_ref,
               lateral_offset, gains, params, accept_radius):
    """:func:`follow_routes` for one vehicle, scalars in and out (so a prediction can keep a
    vehicle's whole loop in registers): waypoints (W, 3), gains (6,), params (8,) of that
    vehicle; its position [m], heading [rad], speed [m/s] and ground velocity (vx, vy, vz)
    [m/s]. Returns (gamma_ref, phi_ref, v_ref) saturated to its limits, the new leg, arrived
    and the cross-track error [m]."""
    k = leg
    last = n_waypoints - 2
    arrived = False
    # leg switching (loop: a short leg can be consumed within one step)
    while True:
        ax, ay = waypoints[k, 0], waypoints[k, 1]
        bx, by = waypoints[k + 1, 0], waypoints[k + 1, 1]
        lx, ly = bx - ax, by - ay
        length = np.hypot(lx, ly)
        ux, uy = (lx / length, ly / length) if length > 0 else (np.sin(psi), np.cos(psi))
        along = (x - ax) * ux + (y - ay) * uy
        remaining = length - along
        if k >= last:
            if remaining <= accept_radius:
                arrived = True
            break
        cx, cy = waypoints[k + 2, 0] - bx, waypoints[k + 2, 1] - by
        turn = abs(np.arctan2(ux * cy - uy * cx, ux * cx + uy * cy))
        radius = v * v / (G * np.tan(params[PHI_MAX]))
        # fly-by distance, capped by half of both legs so a short leg is never skipped
        anticipate = gains[ANTICIPATE] * min(radius * np.tan(0.5 * min(turn, 2.8)),
                                             0.5 * length, 0.5 * np.hypot(cx, cy))
        if remaining <= anticipate:
            k += 1
        else:
            break
    # cross-track error (positive right of the leg) and its rate
    rx, ry = uy, -ux
    e = (x - ax) * rx + (y - ay) * ry - lateral_offset
    edot = vx * rx + vy * ry
    lim = gains[N_LIMIT]
    e_sat = min(max(e, -lim), lim)
    phi_ref = -gains[K_N] * e_sat - gains[K_NDOT] * edot
    # altitude
    h_err = alt_ref - z
    gamma_ref = gains[K_H] * h_err - gains[K_HDOT] * vz
    gamma_ref, phi_ref, v_ref = clamp_one(gamma_ref, phi_ref, speed_ref, params)
    return gamma_ref, phi_ref, v_ref, k, arrived, e


@njit(cache=True, nogil=True)
def closed_loop_step(state, velocity, waypoints, n_waypoints, leg, alt_ref, speed_ref,
                     lateral_offset, gains, params, accept_radius, dt, wind):
    """One step of the companion's closed loop: :func:`follow_routes` references, then
    :func:`companion.model.step` of the model drifted by the wind — the one copy of that loop,
    shared by route validation (:mod:`companion.planner.validate`) and prediction
    (:mod:`companion.avoidance.prediction`).

    Arguments as :func:`follow_routes` (state (N, 7) is both what the controllers see and what
    is integrated, against the air; params (N, 8) both the controllers' limits and the
    model's; velocity (N, 3) the ground velocity, i.e. the air velocity of the state plus
    ``wind``) plus ``dt`` [s] and ``wind`` (N, 3), the air-mass velocity ENU [m/s] that
    drifts each vehicle over the step (zeros: still air, as the class model assumes;
    :mod:`companion.identification` estimates it), as the simulator's truth drifts its own.
    Returns the new state (N, 7), new legs (N,), arrived (N,) bool and the references (N, 3).
    """
    refs, new_leg, arrived, _ = follow_routes(state, velocity, waypoints, n_waypoints, leg,
                                              alt_ref, speed_ref, lateral_offset, gains,
                                              params, accept_radius)
    new = _model_step(state, refs, params, dt)
    for i in range(new.shape[0]):
        for j in range(3):
            new[i, j] += wind[i, j] * dt
    return new, new_leg, arrived, refs


def initial_heading(waypoints: np.ndarray) -> np.ndarray:
    """(N,) compass heading [rad] of each route's first leg; waypoints (N, W, 3)."""
    d = waypoints[:, 1, :2] - waypoints[:, 0, :2]
    return np.arctan2(d[:, 0], d[:, 1])



"""Forward prediction of intended trajectories: the route-following closed loop with the model.

An *intent* is the route plus temporary manoeuvre segments, struct-of-arrays ``(N, S)``: segment
j of vehicle i adds an altitude offset dh [m], a lateral route offset dlat [m] and a speed change
dv [m/s] during [t0, t1) (absolute simulated time [s]). Outside all segments the vehicle flies
its route: manoeuvres are temporary by construction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from companion.guidance import follow_one
from companion.model import GAMMA, PHI, PSI, TAU_GAMMA, TAU_PHI, TAU_V, V, rk4_one


@dataclass
class Intent:
    """Manoeuvre segments of N vehicles (mutable: the autonomy rewrites them)."""

    t0: np.ndarray  # (N, S) segment start [s]
    t1: np.ndarray  # (N, S) segment end [s]
    dh: np.ndarray  # (N, S) altitude offset [m]
    dlat: np.ndarray  # (N, S) lateral offset, right of the route [m]
    dv: np.ndarray  # (N, S) speed change [m/s]

    @classmethod
    def none(cls, n: int, segments: int) -> Intent:
        """No manoeuvres: every vehicle on its route."""
        z = np.zeros((n, segments))
        return cls(z.copy(), z.copy(), z.copy(), z.copy(), z.copy())

    def offsets(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(N,) altitude, lateral and speed offsets in force at time t."""
        on = (self.t0 <= t) & (t < self.t1)
        return ((self.dh * on).sum(axis=1), (self.dlat * on).sum(axis=1),
                (self.dv * on).sum(axis=1))

    def active(self, t: float) -> np.ndarray:
        """(N,) bool: a manoeuvre is in force now or later."""
        return (self.t1 > t).any(axis=1) & ((self.dh != 0) | (self.dlat != 0) |
                                            (self.dv != 0)).any(axis=1)


# one numba kernel, one loop over vehicles and steps (79 lines): split, it would pay a call
# per vehicle-step in the avoidance's hottest path
@njit(cache=True, nogil=True)
def predict(state, waypoints, n_waypoints, leg, altitude, speed, gains, params, accept,
            seg_t0, seg_t1, seg_dh, seg_dlat, seg_dv, t0, dt, steps, wind, substeps):
    """Predicted centre positions of N vehicles flying their intents.

    Parameters
    ----------
    state : (N, 7) float64
        Estimated states at time ``t0``.
    waypoints, n_waypoints, leg : routes and current legs (see
        :func:`companion.guidance.follow_routes`).
    altitude, speed : (N,) float64
        Mission altitude [m] and cruise speed [m/s] (before manoeuvre offsets).
    gains, params, accept : controller gains, model parameters, arrival radius [m].
    seg_t0, seg_t1, seg_dh, seg_dlat, seg_dv : (N, S) float64
        Intent segments (see :class:`Intent`).
    t0, dt : float
        Start time and sample step [s].
    steps : int
        Samples to predict (the horizon is ``steps * dt``).
    wind : (N, 3) float64
        Air-mass velocity ENU [m/s] drifting each vehicle (zeros: still air); ``state`` is
        then against the air (:func:`companion.identification.air_state`).
    substeps : int
        Controller steps per sample: the closed loop runs at ``dt / substeps``, the
        vehicle's own control period (see ``AvoidanceConfig.control_dt_s``).

    Returns
    -------
    traj : (N, steps + 1, 3) float64
        Positions at t0 + k dt [m]; NaN once a vehicle has arrived (it leaves the airspace).
    end_state : (N, 7) float64
        Predicted states at t0 + steps dt (to extend the prediction later).
    end_leg : (N,) int64
        Predicted legs at that time.
    """
    n = state.shape[0]
    h = dt / substeps  # the control step [s]
    traj = np.full((n, steps + 1, 3), np.nan)
    end = np.empty((n, 7))
    end_leg = np.empty(n, dtype=np.int64)
    # vehicle by vehicle (they are independent here): one vehicle's whole loop stays in
    # registers, the same numbers as the fleet step of closed_loop_step
    for i in range(n):
        x, y, z, psi, gamma, phi, v = (state[i, 0], state[i, 1], state[i, 2], state[i, PSI],
                                       state[i, GAMMA], state[i, PHI], state[i, V])
        route, row_gains, row_params = waypoints[i], gains[i], params[i]
        wx, wy, wz = wind[i, 0], wind[i, 1], wind[i, 2]
        lg = leg[i]
        gone = False
        traj[i, 0, 0], traj[i, 0, 1], traj[i, 0, 2] = x, y, z
        for k in range(steps):
            for m in range(substeps):
                t = t0 + (k * substeps + m) * h
                dh = 0.0
                dl = 0.0
                dv = 0.0
                for j in range(seg_t0.shape[1]):
                    if seg_t0[i, j] <= t < seg_t1[i, j]:
                        dh += seg_dh[i, j]
                        dl += seg_dlat[i, j]
                        dv += seg_dv[i, j]
                vc = v * np.cos(gamma)  # ground velocity: the air velocity plus the wind
                gamma_ref, phi_ref, v_ref, lg, done, _ = follow_one(
                    route, n_waypoints[i], lg, x, y, z, psi, v, vc * np.sin(psi) + wx,
                    vc * np.cos(psi) + wy, v * np.sin(gamma) + wz, altitude[i] + dh,
                    speed[i] + dv, dl, row_gains, row_params, accept[i])
                x, y, z, psi, gamma, phi, v = rk4_one(
                    x, y, z, psi, gamma, phi, v, gamma_ref, phi_ref, v_ref,
                    row_params[TAU_GAMMA], row_params[TAU_PHI], row_params[TAU_V], h)
                x += wx * h
                y += wy * h
                z += wz * h
                gone = gone or done
            if not gone:
                traj[i, k + 1, 0], traj[i, k + 1, 1], traj[i, k + 1, 2] = x, y, z
        end[i, 0], end[i, 1], end[i, 2], end[i, PSI] = x, y, z, psi
        end[i, GAMMA], end[i, PHI], end[i, V] = gamma, phi, v
        end_leg[i] = lg
    return traj, end, end_leg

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

from companion.guidance import closed_loop_step
from companion.model import velocity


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


@njit(cache=True, nogil=True)
def predict(state, waypoints, n_waypoints, leg, altitude, speed, gains, params, accept,
            seg_t0, seg_t1, seg_dh, seg_dlat, seg_dv, t0, dt, steps, wind):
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
        Start time and step [s].
    steps : int
        Steps to predict (the horizon is ``steps * dt``).
    wind : (N, 3) float64
        Air-mass velocity ENU [m/s] drifting each vehicle (zeros: still air); ``state`` is
        then against the air (:func:`companion.identification.air_state`).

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
    traj = np.full((n, steps + 1, 3), np.nan)
    s = state.copy()
    lg = leg.copy()
    gone = np.zeros(n, dtype=np.bool_)
    alt_ref = np.empty(n)
    spd = np.empty(n)
    lat = np.empty(n)
    for i in range(n):
        traj[i, 0] = s[i, :3]
    for k in range(steps):
        t = t0 + k * dt
        for i in range(n):
            dh = 0.0
            dl = 0.0
            dv = 0.0
            for j in range(seg_t0.shape[1]):
                if seg_t0[i, j] <= t < seg_t1[i, j]:
                    dh += seg_dh[i, j]
                    dl += seg_dlat[i, j]
                    dv += seg_dv[i, j]
            alt_ref[i] = altitude[i] + dh
            spd[i] = speed[i] + dv
            lat[i] = dl
        s, lg, done, _ = closed_loop_step(s, velocity(s) + wind, waypoints, n_waypoints, lg,
                                          alt_ref, spd, lat, gains, params, accept, dt, wind)
        for i in range(n):
            gone[i] = gone[i] or done[i]
            if not gone[i]:
                traj[i, k + 1] = s[i, :3]
    return traj, s, lg

"""State estimation: one Kalman filter (filterpy) per vehicle, fusing telemetry into the fleet
estimate the autonomy predicts from.

Constant-velocity model in local ENU (state x, y, z, vx, vy, vz), measurements of position and
velocity (GLOBAL_POSITION_INT: GNSS-like, noisy, sometimes late or missing). Time comes from the
measurement timestamps (the vehicle's clock), never from arrival time; out-of-order samples are
dropped. A track not updated for ``stale_s`` is flagged stale: the autonomy then treats the
vehicle conservatively (it keeps the last intent and is not given new manoeuvres).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from filterpy.kalman import KalmanFilter


@dataclass
class Track:
    """One vehicle's filter and bookkeeping."""

    kf: KalmanFilter
    t: float  # time of the filter state [s, vehicle clock]
    updates: int = 0
    attitude: np.ndarray = field(default_factory=lambda: np.zeros(3))  # roll, pitch, yaw [rad]
    airspeed: float = 0.0  # [m/s]


def _filter(p: np.ndarray, v: np.ndarray, pos_sigma: float, vel_sigma: float) -> KalmanFilter:
    kf = KalmanFilter(dim_x=6, dim_z=6)
    kf.x = np.r_[p, v].astype(float)
    kf.H = np.eye(6)
    kf.P = np.diag([pos_sigma**2] * 3 + [vel_sigma**2] * 3)
    kf.R = np.diag([pos_sigma**2] * 3 + [vel_sigma**2] * 3)
    return kf


class FleetEstimator:
    """Kalman tracks for N vehicles.

    Parameters
    ----------
    n : int
        Vehicles.
    pos_sigma, vel_sigma : float
        Measurement noise, position [m] and velocity [m/s] (1 sigma).
    accel_sigma : float
        Process noise: unmodelled acceleration [m/s^2] (turns, climbs).
    stale_s : float
        A track without updates for this long is stale [s].
    """

    def __init__(self, n: int, pos_sigma: float = 1.5, vel_sigma: float = 0.5,
                 accel_sigma: float = 2.0, stale_s: float = 2.0) -> None:
        self.tracks: list[Track | None] = [None] * n
        self.pos_sigma, self.vel_sigma = pos_sigma, vel_sigma
        self.accel_sigma = accel_sigma
        self.stale_s = stale_s

    def _predict(self, tr: Track, t: float) -> None:
        dt = t - tr.t
        if dt <= 0:
            return
        f = np.eye(6)
        f[:3, 3:] = dt * np.eye(3)
        q1 = self.accel_sigma**2
        q = np.zeros((6, 6))  # white-acceleration (piecewise) noise
        q[:3, :3] = q1 * dt**4 / 4 * np.eye(3)
        q[:3, 3:] = q[3:, :3] = q1 * dt**3 / 2 * np.eye(3)
        q[3:, 3:] = q1 * dt**2 * np.eye(3)
        tr.kf.F, tr.kf.Q = f, q
        tr.kf.predict()
        tr.t = t

    def update(self, i: int, t: float, position: np.ndarray, velocity: np.ndarray) -> bool:
        """Fuse one position/velocity measurement taken at vehicle time ``t`` [s].

        Returns False (and ignores it) for a non-finite or out-of-order sample.
        """
        p, v = np.asarray(position, float), np.asarray(velocity, float)
        if not (np.isfinite(p).all() and np.isfinite(v).all() and np.isfinite(t)):
            return False
        tr = self.tracks[i]
        if tr is None:
            self.tracks[i] = Track(_filter(p, v, self.pos_sigma, self.vel_sigma), t, 1)
            return True
        if t < tr.t:
            return False  # late sample: the filter is already past it
        self._predict(tr, t)
        tr.kf.update(np.r_[p, v])
        tr.updates += 1
        return True

    def set_attitude(self, i: int, roll: float, pitch: float, yaw: float) -> None:
        """Latest attitude (used for bank and flight-path angle of the model state)."""
        tr = self.tracks[i]
        if tr is not None and np.isfinite([roll, pitch, yaw]).all():
            tr.attitude = np.array([roll, pitch, yaw])

    def position_sigma(self, t: float) -> np.ndarray:
        """(N,) 1-sigma uncertainty [m] of each track's position extrapolated to time ``t``
        [s] (its largest axis: the filter's covariance carried forward by the extrapolation
        :meth:`state` makes; 0 for a vehicle never heard)."""
        out = np.zeros(len(self.tracks))
        for i, tr in enumerate(self.tracks):
            if tr is None:
                continue
            dt = max(0.0, t - tr.t)
            p = tr.kf.P
            k = np.arange(3)
            var = p[k, k] + 2.0 * dt * p[k, k + 3] + dt * dt * p[k + 3, k + 3]
            out[i] = float(np.sqrt(max(float(var.max()), 0.0)))
        return out

    def state(self, i: int, t: float) -> tuple[np.ndarray, bool] | None:
        """(7,) model state of vehicle i extrapolated to time t, and whether it is stale.

        None if the vehicle was never heard. Heading and flight-path angle come from the
        estimated velocity; bank from the last attitude.
        """
        tr = self.tracks[i]
        if tr is None:
            return None
        dt = max(0.0, t - tr.t)
        x = tr.kf.x
        p = x[:3] + dt * x[3:]
        v = x[3:]
        speed = float(np.linalg.norm(v))
        horizontal = float(np.hypot(v[0], v[1]))
        psi = float(np.arctan2(v[0], v[1])) if horizontal > 0.5 else float(tr.attitude[2])
        gamma = float(np.arctan2(v[2], horizontal)) if speed > 0.5 else 0.0
        state = np.array([p[0], p[1], p[2], psi, gamma, tr.attitude[0], max(speed, 0.5)])
        return state, dt > self.stale_s

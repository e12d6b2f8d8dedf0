"""Traffic the companion does not control: what it knows of it and where it will be.

Non-cooperative aircraft are vehicles a pilot or ground station switched out of GUIDED
(released by the companion) and aircraft reported by ADS-B (ADSB_VEHICLE). They do not
manoeuvre for anyone, so the autonomy predicts them from their state alone and every
cooperative vehicle plans around those predictions as fixed obstacles (with a wider
margin: their future is a guess, not an intent the autonomy validated).

Prediction is constant turn rate and velocity (a coordinated turn keeps its bank: a plane
released into LOITER circles, a straight-flying intruder keeps flying straight), in the
autonomy's ENU frame (x east, y north, z up), heading psi clockwise from north.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: A turn rate below this is flown as a straight line [rad/s] (no 1/omega blow-up).
STRAIGHT_RAD_S = 1e-4


@dataclass(frozen=True)
class Traffic:
    """M non-cooperative aircraft at one time (struct-of-arrays).

    Attributes
    ----------
    position : (M, 3) float64
        ENU position [m].
    velocity : (M, 3) float64
        ENU velocity [m/s].
    turn_rate : (M,) float64
        Heading rate, clockwise positive [rad/s].
    radius : (M,) float64
        Exclusion radius (the aircraft's size plus what its report may be off by) [m].
    ids : tuple of str
        Who they are ("sysid 3 (released)", "ADS-B 0xA1B2C3 N123AB").
    """

    position: np.ndarray
    velocity: np.ndarray
    turn_rate: np.ndarray
    radius: np.ndarray
    ids: tuple[str, ...] = ()

    @classmethod
    def none(cls) -> Traffic:
        return cls(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0), ())

    def __len__(self) -> int:
        return len(self.radius)


def predict_traffic(traffic: Traffic, dt: float, steps: int) -> np.ndarray:
    """(M, steps + 1, 3) positions [m] at 0, dt, ..., steps dt [s] from now.

    The horizontal velocity turns at the constant ``turn_rate`` (a circle of radius
    v / omega), the vertical velocity is held.
    """
    m = len(traffic)
    t = dt * np.arange(steps + 1)  # (K + 1,)
    if m == 0:
        return np.zeros((0, steps + 1, 3))
    vx, vy, vz = traffic.velocity.T  # (M,) each [m/s]
    w = traffic.turn_rate[:, None]  # (M, 1) [rad/s]
    psi0 = np.arctan2(vx, vy)[:, None]  # heading, clockwise from north
    vh = np.hypot(vx, vy)[:, None]
    straight = np.abs(w) < STRAIGHT_RAD_S
    w_safe = np.where(straight, 1.0, w)
    # x' = vh sin(psi0 + w t), y' = vh cos(psi0 + w t), integrated from 0
    dx_turn = vh / w_safe * (np.cos(psi0) - np.cos(psi0 + w_safe * t))
    dy_turn = vh / w_safe * (np.sin(psi0 + w_safe * t) - np.sin(psi0))
    dx = np.where(straight, vx[:, None] * t, dx_turn)
    dy = np.where(straight, vy[:, None] * t, dy_turn)
    out = np.empty((m, steps + 1, 3))
    out[:, :, 0] = traffic.position[:, 0, None] + dx
    out[:, :, 1] = traffic.position[:, 1, None] + dy
    out[:, :, 2] = traffic.position[:, 2, None] + vz[:, None] * t
    return out


def from_states(state: np.ndarray, radius: np.ndarray, ids: tuple[str, ...]) -> Traffic:
    """Traffic from model states (M, 7) of released vehicles (see :mod:`companion.model`):
    velocity from speed, heading and flight path angle; turn rate g tan(phi) / v (eq 1)."""
    from companion import model

    v = np.maximum(state[:, model.V], 0.1)
    gam, psi = state[:, model.GAMMA], state[:, model.PSI]
    vel = np.stack([v * np.cos(gam) * np.sin(psi), v * np.cos(gam) * np.cos(psi),
                    v * np.sin(gam)], axis=1)
    rate = model.G * np.tan(state[:, model.PHI]) / v
    return Traffic(np.ascontiguousarray(state[:, :3]), vel, rate,
                   np.asarray(radius, dtype=np.float64), tuple(ids))


def join(*parts: Traffic) -> Traffic:
    """One Traffic of several (released vehicles and ADS-B reports)."""
    parts = tuple(p for p in parts if len(p))
    if not parts:
        return Traffic.none()
    return Traffic(np.concatenate([p.position for p in parts]),
                   np.concatenate([p.velocity for p in parts]),
                   np.concatenate([p.turn_rate for p in parts]),
                   np.concatenate([p.radius for p in parts]),
                   tuple(i for p in parts for i in p.ids))

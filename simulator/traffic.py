"""Uncontrolled aircraft the simulator flies (a mission's ``traffic:``), and the ADS-B
reports its vehicles forward of them.

As SITL's simulated ADS-B traffic (``libraries/SITL/SIM_ADSB.cpp``) reaches the GCS through
the vehicle's ADS-B library (``libraries/AP_ADSB/AP_ADSB.cpp`` ``send_adsb_vehicle``), each
simulated vehicle sends one ADSB_VEHICLE per aircraft within ``ADSB_RANGE_M`` every
``ADSB_PERIOD_S``. The aircraft fly a constant turn rate at constant speed and height from
their ``appear_s`` on: a pure function of simulator time, so every worker process of a
split fleet computes the same sky.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: A vehicle forwards each aircraft this often [s, simulator time] ...
ADSB_PERIOD_S = 1.0
#: ... when it is within this range [m] (ArduPilot's ADSB_LIST_RADIUS filter).
ADSB_RANGE_M = 10_000.0
#: ICAO addresses of aircraft that give none: 0xA00000 + index.
ICAO_BASE = 0xA00000


@dataclass(frozen=True)
class Intruders:
    """M aircraft (struct-of-arrays): start (M, 3) ENU [m] at ``appear`` (M,) [s], heading
    (M,) clockwise from north [rad], speed (M,) [m/s], turn_rate (M,) [rad/s], radius (M,)
    [m], ICAO addresses and callsigns."""

    start: np.ndarray
    appear: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    turn_rate: np.ndarray
    radius: np.ndarray
    icao: tuple[int, ...]
    callsign: tuple[str, ...]

    @classmethod
    def from_mission(cls, specs) -> Intruders | None:
        """From a mission's ``traffic`` (:class:`companion.mission.TrafficSpec`); None if
        there is none."""
        if not specs:
            return None
        return cls(np.array([[*s.start, s.altitude_m] for s in specs], float),
                   np.array([s.appear_s for s in specs], float),
                   np.radians([s.heading_deg for s in specs]),
                   np.array([s.speed_mps for s in specs], float),
                   np.radians([s.turn_rate_dps for s in specs]),
                   np.array([s.radius_m for s in specs], float),
                   tuple(s.icao if s.icao is not None else ICAO_BASE + k
                         for k, s in enumerate(specs)),
                   tuple(s.id for s in specs))

    def __len__(self) -> int:
        return len(self.speed)

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions (M, 3) [m], velocities (M, 3) [m/s] and which are flying (M,) at time
        ``t`` [s]."""
        dt = np.maximum(t - self.appear, 0.0)
        w, v, psi0 = self.turn_rate, self.speed, self.heading
        psi = psi0 + w * dt
        straight = np.abs(w) < 1e-9
        ws = np.where(straight, 1.0, w)
        dx = np.where(straight, v * np.sin(psi0) * dt, v / ws * (np.cos(psi0) - np.cos(psi)))
        dy = np.where(straight, v * np.cos(psi0) * dt, v / ws * (np.sin(psi) - np.sin(psi0)))
        pos = self.start + np.stack([dx, dy, np.zeros_like(dx)], axis=1)
        vel = np.stack([v * np.sin(psi), v * np.cos(psi), np.zeros_like(v)], axis=1)
        return pos, vel, t >= self.appear


def too_close(vehicles: np.ndarray, radius: np.ndarray, flying: np.ndarray,
              aircraft: np.ndarray, aircraft_radius: np.ndarray, present: np.ndarray
              ) -> set[tuple[int, int]]:
    """(vehicle, aircraft) index pairs closer than the sum of their radii: vehicles (N, 3)
    [m] with radius (N,) [m] and flying (N,) mask; aircraft (M, 3) [m], (M,) [m], present
    (M,) mask."""
    if not len(aircraft) or not flying.any() or not present.any():
        return set()
    d = np.linalg.norm(vehicles[:, None, :] - aircraft[None, :, :], axis=2)
    close = (d < radius[:, None] + aircraft_radius[None, :]) & flying[:, None] & present[None]
    return {(int(a), int(b)) for a, b in zip(*np.nonzero(close), strict=True)}


def in_range(vehicle: np.ndarray, aircraft: np.ndarray, present: np.ndarray) -> np.ndarray:
    """Indices of the present aircraft (M, 3) within ADSB_RANGE_M of ``vehicle`` (3,) [m]."""
    d = np.linalg.norm(aircraft[:, :2] - vehicle[:2], axis=1)
    return np.flatnonzero(present & (d <= ADSB_RANGE_M))


__all__ = ["ADSB_PERIOD_S", "Intruders", "in_range", "too_close"]

"""What a vehicle does once it reaches its goal: land there, or hold clear of the city.

The autonomy (like the paper) takes an arrived vehicle out of the airspace. Over a MAVLink
autopilot that has to be made true: a VTOL vehicle lands vertically over its goal when the column
below it is clear of buildings; any other vehicle (or a VTOL over a blocked column) holds on a
circle chosen so that the circle, and the straight path to it, keep clear of the terrain and of
the circles already taken by other holding vehicles. Pure geometry on numpy arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.terrain.collision import TerrainCollider

G = 9.80665
#: Extra clearance around a holding circle or landing spiral beyond the exclusion radius [m].
MARGIN_M = 5.0
#: A VTOL's landing spiral (the kinematic model cannot hover): this many minimum turn radii at
#: minimum speed, and at least QLAND_MIN_RADIUS_M.
QLAND_TURN_RADII = 2.0
QLAND_MIN_RADIUS_M = 4.0
#: Holding centres are searched on a grid of this spacing around the goal [m] ...
GRID_STEP_M = 10.0
#: ... up to this far from it [m].
SEARCH_RADIUS_M = 400.0


@dataclass(frozen=True)
class Hold:
    """A holding circle: centre (3,) ENU [m] (z = altitude), radius [m]."""

    centre: np.ndarray
    radius: float


def turn_radius(speed: float, bank_max: float) -> float:
    """Minimum turn radius [m] at ``speed`` [m/s] and bank limit ``bank_max`` [rad]."""
    return speed * speed / (G * np.tan(bank_max))


def landing_spiral_radius(v_min: float, bank_max: float) -> float:
    """Radius [m] of the descent spiral a VTOL flies in QLAND (see the simulator's autopilot)."""
    return max(QLAND_TURN_RADII * turn_radius(v_min, bank_max), QLAND_MIN_RADIUS_M)


def column_clear(collider: TerrainCollider | None, xy: np.ndarray, top: float, ground: float,
                 radius: float) -> bool:
    """True if a vertical cylinder of ``radius`` [m] over ``xy`` from ``ground`` to ``top`` [m]
    touches no terrain (a sphere of that radius swept down the axis)."""
    if collider is None:
        return True
    a = np.array([[xy[0], xy[1], top]])
    b = np.array([[xy[0], xy[1], ground + radius]])
    return not bool(collider.sweep_hits(a, b, np.array([radius]))[0])


def holding_circle(collider: TerrainCollider | None, here: np.ndarray, radius: float,
                   exclusion: float, taken: list[tuple[Hold, float]],
                   heading: float | None = None, turn: float = 0.0) -> Hold | None:
    """The holding circle to fly from ``here`` (3,) [m], at its altitude.

    First choice: the clockwise circle the vehicle is already on, tangent to its ``heading``
    (compass [rad]), so no transition is flown. Otherwise the nearest centre on a grid: it
    qualifies when the terrain is at least ``radius + exclusion + MARGIN_M`` from it (the whole
    circle keeps the exclusion sphere plus margin clear) plus ``2 turn`` [m] (the joining turn
    may swing that far outside the circle), the straight path from ``here`` to it is clear for
    a sphere of ``exclusion + MARGIN_M``, and its circle keeps ``exclusion`` plus margin from
    every circle in ``taken`` (pairs of hold and its vehicle's exclusion radius) at a similar
    altitude. None if no centre within SEARCH_RADIUS_M does.
    """
    here = np.asarray(here, float)
    if heading is not None:
        right = np.array([np.cos(heading), -np.sin(heading)])  # compass heading: x east
        tangent = np.r_[here[:2] + radius * right, here[2]]
        if _fits(collider, tangent, radius, exclusion, taken, 0.0):
            return Hold(tangent, float(radius))
    n = int(SEARCH_RADIUS_M // GRID_STEP_M)
    g = np.arange(-n, n + 1) * GRID_STEP_M
    gx, gy = np.meshgrid(g, g)
    offs = np.column_stack([gx.ravel(), gy.ravel()])
    offs = offs[np.hypot(offs[:, 0], offs[:, 1]) <= SEARCH_RADIUS_M]
    offs = offs[np.argsort(np.hypot(offs[:, 0], offs[:, 1]), kind="stable")]
    centres = np.column_stack([here[:2] + offs, np.full(len(offs), here[2])])
    need = radius + exclusion + MARGIN_M + 2.0 * turn
    ok = np.ones(len(centres), dtype=bool)
    for hold, other in taken:
        vertical = abs(hold.centre[2] - here[2]) >= exclusion + other + MARGIN_M
        if vertical:
            continue
        d = np.hypot(*(centres[:, :2] - hold.centre[:2]).T)
        ok &= d >= radius + hold.radius + exclusion + other + MARGIN_M
    if collider is not None:
        cand = np.flatnonzero(ok)
        dist, _ = collider.clearance(centres[cand], max_distance=need + 1.0)
        ok[cand[dist < need]] = False
    for k in np.flatnonzero(ok):  # nearest first
        if collider is None or not collider.sweep_hits(
                here[None], centres[k][None], np.array([exclusion + MARGIN_M]))[0]:
            return Hold(centres[k], float(radius))
    return None


def _fits(collider, centre: np.ndarray, radius: float, exclusion: float,
          taken: list[tuple[Hold, float]], extra: float) -> bool:
    for hold, other in taken:
        if abs(hold.centre[2] - centre[2]) >= exclusion + other + MARGIN_M:
            continue
        if np.hypot(*(centre[:2] - hold.centre[:2])) < \
                radius + hold.radius + exclusion + other + MARGIN_M:
            return False
    if collider is None:
        return True
    need = radius + exclusion + MARGIN_M + extra
    dist, _ = collider.clearance(centre[None], max_distance=need + 1.0)
    return bool(dist[0] >= need)


__all__ = ["Hold", "column_clear", "holding_circle", "landing_spiral_radius",
           "turn_radius"]

"""What a vehicle does once it reaches its goal: land there, or hold clear of the city.

The autonomy (like the paper) takes an arrived vehicle out of the airspace. Over a MAVLink
autopilot that has to be made true: a VTOL vehicle lands vertically over its goal when the column
below it is clear of buildings; any other vehicle (or a VTOL over a blocked column) holds on a
circle chosen so that the circle, and the straight path to it, keep clear of the terrain and of
the circles already taken by other holding vehicles. Pure geometry on numpy arrays.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from companion.terrain.collision import TerrainCollider

G = 9.80665
#: Extra clearance around a holding circle beyond the exclusion radius [m] (wing-borne
#: tracking error in wind, the joining turn).
MARGIN_M = 5.0
#: Extra clearance around a VTOL's vertical take-off or landing column beyond the exclusion
#: radius [m]: a hovering QuadPlane holds position to about a metre, and it starts down only
#: within 1 m of its landing point.
VTOL_MARGIN_M = 2.0
#: A holding circle's radius: this many turn radii at cruise speed, and at least HOLD_MIN_M.
HOLD_TURN_RADII = 1.5
#: A wing's holding centre is at most this far off its heading [deg].
AHEAD_DEG = 60.0
HOLD_MIN_M = 10.0
#: Holding centres are searched on a grid of this spacing around the goal [m] ...
GRID_STEP_M = 10.0
#: ... up to this far from it [m].
SEARCH_RADIUS_M = 400.0


@dataclass(frozen=True)
class Hold:
    """Airspace taken by an arrived vehicle: a holding circle (centre (3,) ENU [m], z = its
    altitude; radius [m] > 0) or a vertical landing column (radius 0). ``floor`` [m] is the
    bottom of the band it occupies: the ground under a landing column, the altitude a circle
    is climbed from (None: the circle's altitude alone)."""

    centre: np.ndarray
    radius: float
    floor: float | None = None

    @property
    def column(self) -> bool:
        """A vertical landing column, not a holding circle."""
        return self.radius == 0.0

    def vertical_gap(self, z: float, z_top: float | None = None) -> float:
        """Height [m] between the band ``z`` .. ``z_top`` (default: altitude ``z`` alone) and
        the band this hold occupies (0 where they overlap)."""
        top = float(self.centre[2])
        bottom = top if self.floor is None else float(self.floor)
        return max(bottom - (z if z_top is None else z_top), z - top, 0.0)


def column_free(xy: np.ndarray, top: float, floor: float, exclusion: float,
                taken: list[tuple[Hold, float]]) -> bool:
    """True if a vertical descent over ``xy`` from ``top`` to ``floor`` [m] keeps
    ``exclusion`` + the other vehicle's exclusion + MARGIN_M from every circle and column in
    ``taken`` whose band it crosses."""
    for hold, other in taken:
        if hold.vertical_gap(floor, top) >= exclusion + other + MARGIN_M:
            continue  # far enough above or below
        d = float(np.hypot(*(np.asarray(xy[:2], float) - hold.centre[:2])))
        if abs(d - hold.radius) < exclusion + other + MARGIN_M:
            return False
    return True


def holding_level(altitudes: np.ndarray, radii: np.ndarray, climb_m: float) -> float:
    """The lowest altitude [m] a holding circle can be flown at clear of every vehicle still
    cruising: the highest route altitude of the fleet (``altitudes``, any shape [m]) plus the
    avoidance's climb manoeuvre ``climb_m`` [m], plus two of the largest exclusion ``radii``
    [m] and MARGIN_M.

    Holds are out of the autonomy's airspace (it ends each prediction at the goal, as the
    paper does), so one flown at the cruise altitudes is met by the traffic still en route:
    over Midtown, planes passing 30-80 m from a plane holding near its goal, at about its
    altitude, lost separation about once a run. Held above the band the traffic cruises and
    manoeuvres in, a holder shares it only while it climbs to its circle, inside the circle."""
    return float(np.max(altitudes)) + climb_m + 2.0 * float(np.max(radii)) + MARGIN_M


def turn_radius(speed: float, bank_max: float) -> float:
    """Minimum turn radius [m] at ``speed`` [m/s] and bank limit ``bank_max`` [rad]."""
    return speed * speed / (G * np.tan(bank_max))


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
                   heading: float | None = None, turn: float = 0.0,
                   ahead_deg: float | None = None, top: float | None = None) -> Hold | None:
    """The holding circle to fly from ``here`` (3,) [m], at its altitude or, with ``top``
    [m] above it, at ``top``: climbed to on the circle, which then takes the band from
    ``here``'s altitude up (its ``floor``).

    First choice: the clockwise circle the vehicle is already on, tangent to its ``heading``
    (compass [rad]), so no transition is flown. Otherwise the nearest centre on a grid: it
    qualifies when the terrain is at least ``radius + exclusion + MARGIN_M`` from it (the whole
    circle keeps the exclusion sphere plus margin clear) plus ``2 turn`` [m] (the joining turn
    may swing that far outside the circle), the straight path from ``here`` to it is clear for
    a sphere of ``exclusion + MARGIN_M``, and its circle keeps ``exclusion`` plus margin from
    every circle in ``taken`` (pairs of hold and its vehicle's exclusion radius) at a similar
    altitude (over the band, for a climbed circle, whose whole column must be clear). None
    if no centre within SEARCH_RADIUS_M does. ``ahead_deg`` (with a ``heading``): only
    centres within that angle of the heading, for an aircraft that cannot turn round on the
    spot — a plane in a street sent to a circle behind it turns back into
    the buildings, whatever the straight line to the circle clears.
    """
    here = np.asarray(here, float)
    low = float(here[2])
    high = low if top is None else max(float(top), low)
    floor = None if high == low else low
    if heading is not None:
        right = np.array([np.cos(heading), -np.sin(heading)])  # compass heading: x east
        tangent = np.r_[here[:2] + radius * right, high]
        if _fits(collider, tangent, radius, exclusion, taken, 0.0, low):
            return Hold(tangent, float(radius), floor)
    n = int(SEARCH_RADIUS_M // GRID_STEP_M)
    g = np.arange(-n, n + 1) * GRID_STEP_M
    gx, gy = np.meshgrid(g, g)
    offs = np.column_stack([gx.ravel(), gy.ravel()])
    offs = offs[np.hypot(offs[:, 0], offs[:, 1]) <= SEARCH_RADIUS_M]
    offs = offs[np.argsort(np.hypot(offs[:, 0], offs[:, 1]), kind="stable")]
    if ahead_deg is not None and heading is not None:
        fwd = np.array([np.sin(heading), np.cos(heading)])
        dist = np.hypot(offs[:, 0], offs[:, 1])
        offs = offs[(dist < 1e-9) | (offs @ fwd >= np.cos(np.radians(ahead_deg)) * dist)]
    centres = np.column_stack([here[:2] + offs, np.full(len(offs), low)])
    need = radius + exclusion + MARGIN_M + 2.0 * turn
    ok = np.ones(len(centres), dtype=bool)
    for hold, other in taken:
        if hold.vertical_gap(low, high) >= exclusion + other + MARGIN_M:
            continue
        d = np.hypot(*(centres[:, :2] - hold.centre[:2]).T)
        ok &= d >= radius + hold.radius + exclusion + other + MARGIN_M
    if collider is not None:
        cand = np.flatnonzero(ok)
        dist, _ = collider.clearance(centres[cand], max_distance=need + 1.0)
        ok[cand[dist < need]] = False
    for k in np.flatnonzero(ok):  # nearest first
        if collider is not None and (collider.sweep_hits(
                here[None], centres[k][None], np.array([exclusion + MARGIN_M]))[0] or
                not _band_clear(collider, centres[k], high, need)):
            continue
        return Hold(np.r_[centres[k][:2], high], float(radius), floor)
    return None


def _band_clear(collider, centre: np.ndarray, high: float, need: float) -> bool:
    """The column of radius ``need`` [m] over ``centre`` (3,) [m], from its altitude up to
    ``high`` [m], touches no terrain (a climbed circle's whole band)."""
    if high <= centre[2]:
        return True
    return not bool(collider.sweep_hits(centre[None], np.array([[*centre[:2], high]]),
                                        np.array([need]))[0])


def _fits(collider, centre: np.ndarray, radius: float, exclusion: float,
          taken: list[tuple[Hold, float]], extra: float, low: float) -> bool:
    """The circle about ``centre`` (3,) [m], climbed to from ``low`` [m], keeps clear of the
    holds ``taken`` and (radius + exclusion + MARGIN_M + ``extra``) of the terrain."""
    for hold, other in taken:
        if hold.vertical_gap(low, float(centre[2])) >= exclusion + other + MARGIN_M:
            continue
        if np.hypot(*(centre[:2] - hold.centre[:2])) < \
                radius + hold.radius + exclusion + other + MARGIN_M:
            return False
    if collider is None:
        return True
    need = radius + exclusion + MARGIN_M + extra
    bottom = np.r_[centre[:2], low]
    dist, _ = collider.clearance(bottom[None], max_distance=need + 1.0)
    return bool(dist[0] >= need) and _band_clear(collider, bottom, float(centre[2]), need)


def vertical_departure(collider: TerrainCollider | None, start_xy: np.ndarray,
                       altitude: float, ground: float, exclusion: float, vtol: bool) -> bool:
    """Whether a vehicle takes off straight up over ``start_xy`` to ``altitude`` [m]: a VTOL
    whose column (exclusion radius + VTOL_MARGIN_M) is clear of the terrain down to ``ground``
    (otherwise it climbs a little and then along its route, under the autonomy)."""
    return vtol and column_clear(collider, start_xy, altitude, ground,
                                 exclusion + VTOL_MARGIN_M)


def remaining_route_m(waypoints: np.ndarray, n_waypoints: np.ndarray, legs: np.ndarray,
                      positions: np.ndarray) -> np.ndarray:
    """(n,) horizontal distance [m] still to fly: from ``positions`` (n, 2+) to the end of
    each vehicle's leg ``legs`` (n,), then along its remaining legs (``waypoints`` (n, W, 2+),
    the first ``n_waypoints`` (n,) used)."""
    wp = np.asarray(waypoints, float)[:, :, :2]
    n = len(wp)
    seg = np.hypot(*np.diff(wp, axis=1).transpose(2, 0, 1))  # (n, W - 1)
    k = np.arange(seg.shape[1])[None]
    legs = np.asarray(legs, np.int64)
    later = (k > legs[:, None]) & (k < np.asarray(n_waypoints)[:, None] - 1)
    to_end = np.hypot(*(wp[np.arange(n), legs + 1] - np.asarray(positions, float)[:, :2]).T)
    return to_end + np.where(later, seg, 0.0).sum(axis=1)


def arriving_columns(goals: np.ndarray, altitudes: np.ndarray, radii: np.ndarray,
                     remaining_m: np.ndarray, speeds: np.ndarray, within_s: float
                     ) -> list[tuple[Hold, float]]:
    """Landing columns over the goals (n, 2) [m] of the vehicles that reach them within
    ``within_s`` [s] (``remaining_m`` (n,) [m] to fly at ``speeds`` (n,) [m/s]), from their
    ``altitudes`` (n,) [m] down, with their exclusion ``radii`` (n,) [m].

    The autonomy's prediction of a vehicle ends at its goal (out of the airspace, as in the
    paper), but it lands or holds there: a QuadPlane 11 m from another's goal took off 46 s
    before that one arrived and was still climbing through its altitude when it came in to
    land (Midtown-50, uav028 and uav024). A vertical departure's column is checked against
    these, for the time its climb takes, as against the holds already taken."""
    eta = np.asarray(remaining_m, float) / np.maximum(np.asarray(speeds, float), 0.5)
    return [(Hold(np.array([goals[j][0], goals[j][1], float(altitudes[j])]), 0.0, floor=0.0),
             float(radii[j])) for j in np.flatnonzero(eta <= within_s)]


def climb_clear(xy: np.ndarray, ground: float, top: float, climb_rate: float,
                exclusion: float, predicted: np.ndarray, radii: np.ndarray, dt: float,
                delay: float = 0.0, margin: float = MARGIN_M) -> bool:
    """Whether a vertical climb over ``xy`` from ``ground`` to ``top`` [m] at ``climb_rate``
    [m/s] keeps clear of the airborne vehicles' predicted trajectories.

    ``predicted`` (n, K, 3) [m] samples every ``dt`` [s] from a cycle ``delay`` [s] ago (NaN
    where absent), ``radii`` (n,) their exclusion radii [m]. The climbing vehicle (exclusion
    ``exclusion``) is where it would be at each sample's time, and hovers at ``top`` after the
    climb; a pair closer than both radii plus ``margin`` horizontally and vertically at once
    is a conflict. Cheap, pure; the caller waits (a ground hold) while it is False.
    """
    traj = np.asarray(predicted, float)
    if traj.ndim != 3 or not traj.shape[0]:
        return True
    t = np.arange(traj.shape[1]) * dt - delay  # sample times from now [s]
    z = np.clip(ground + climb_rate * np.maximum(t, 0.0), ground, top)  # (K,)
    reach = np.asarray(radii, float)[:, None] + exclusion + margin  # (n, 1)
    horizontal = np.hypot(traj[:, :, 0] - xy[0], traj[:, :, 1] - xy[1])
    near = (horizontal < reach) & (np.abs(traj[:, :, 2] - z[None]) < reach) & (t >= 0)[None]
    return not bool(near.any())


def way_out(collider: TerrainCollider | None, here: np.ndarray, ground: float,
            exclusion: float, vtol: bool, taken: list[tuple[Hold, float]], cruise: float,
            bank_max: float, heading: float, wing: bool = False,
            level: float | None = None) -> Hold | None:
    """Where a vehicle at its goal ``here`` (3,) [m] leaves the airspace.

    A VTOL lands straight down (a :class:`Hold` with ``floor`` = ``ground``, radius 0) when the
    column is clear of the terrain and of the circles and columns already ``taken``; otherwise
    the vehicle holds on a circle of HOLD_TURN_RADII turn radii at ``cruise`` [m/s] and bank
    limit ``bank_max`` [rad] (:func:`holding_circle`, tangent to ``heading`` first; a
    ``wing``, which flies its circles on the wing, only ahead: AHEAD_DEG). None if no circle
    fits. With ``level`` [m] (:func:`holding_level`) the circle is flown there, climbed to
    from ``here``, when ``here`` is lower. The caller adds the result to ``taken``.
    """
    here = np.asarray(here, float)
    if vtol and column_clear(collider, here[:2], here[2], ground, exclusion + VTOL_MARGIN_M) \
            and column_free(here[:2], here[2], ground, exclusion, taken):
        return Hold(here.copy(), 0.0, floor=ground)
    turn = turn_radius(cruise, bank_max)
    radius = max(HOLD_TURN_RADII * turn, HOLD_MIN_M)
    return holding_circle(collider, here, radius, exclusion, taken, heading, turn,
                          AHEAD_DEG if wing else None, top=level)


class Exit(enum.Enum):
    """How an arrived vehicle leaves the airspace."""

    LAND = "land"  # its vertical landing mode, straight down the checked column
    HOLD = "hold"  # a holding circle clear of the terrain and of the others' circles
    LOITER = "loiter"  # no clear circle: loiter where it is


@dataclass(frozen=True)
class WayOut:
    """An arrived vehicle's way out: ``kind`` and, for LAND and HOLD, the column or circle
    it takes (``Hold``; its ``floor`` is the ground for a landing)."""

    kind: Exit
    hold: Hold | None = None

    @classmethod
    def of(cls, hold: Hold | None) -> WayOut:
        """The way out :func:`way_out` found (None: no circle fits)."""
        if hold is None:
            return cls(Exit.LOITER)
        return cls(Exit.LAND if hold.column else Exit.HOLD, hold)


__all__ = [
    "Exit",
    "Hold",
    "WayOut",
    "climb_clear",
    "column_clear",
    "column_free",
    "holding_circle",
    "holding_level",
    "turn_radius",
    "vertical_departure",
    "way_out",
]

"""Fixed-wing departures from the ground: the climb a plane flies before it is on its route.

A copter, or a QuadPlane whose column is clear, climbs straight up over its start to the
mission altitude (:func:`companion.arrival.vertical_departure`). A plane cannot: ArduPlane's
TAKEOFF mode climbs straight ahead along the heading it has when it enters the mode
(``ArduPlane/mode_takeoff.cpp`` ``ModeTakeoff::update``), and under GUIDED it then climbs along
its route at what TECS gives it. The route was planned and validated at the mission altitude,
so over a street start the climb below that altitude is checked here, as a sphere of the
exclusion radius swept along the climb:

1. along the planned route itself, rising at the planning gradient from the ground until it
   reaches the mission altitude (a start on an avenue that the route follows);
2. otherwise a straight climb-out: the heading nearest the route's first leg along which a
   straight climb at that gradient reaches the mission altitude clear of the terrain; the
   route is then planned from the climb-out's end (an instrument departure's shape).

The plane must face the departure heading before it takes off (ardupilot.md §2: TAKEOFF holds
the heading of the moment it starts); the operator points it there (``skylane plan`` prints it)
and the companion refuses to launch a plane that faces elsewhere.

Pure functions on numpy arrays; compass headings in radians clockwise from north, positions in
metres local ENU.
"""

from __future__ import annotations

import math

import numpy as np

#: The planning gradient is this share of tan(gamma_max): the margin for a tailwind (3 m/s on
#: 10 m/s airspeed costs a quarter of the ground gradient) and TECS' speed-first climb.
CLIMB_GRADIENT_SHARE = 0.7
#: Headings tried for a straight climb-out, this far apart [deg]: a 20 m street seen from
#: 700 m away is 1.6 deg wide.
HEADING_STEP_DEG = 0.25
#: Lateral clearance a climb-out keeps beyond the exclusion radius [m].
CLEARANCE_M = 2.0
#: The sphere's centre starts this far above the ground plus its radius [m] (it rests on the
#: ground otherwise, which a swept sphere touches).
LIFT_M = 0.5
#: A plane facing more than this away from its departure heading is not launched [deg]: the
#: take-off stage runs straight ahead for about 30 m, 1 m off its line at this angle, within
#: CLEARANCE_M.
HEADING_TOLERANCE_DEG = 2.0


def climb_gradient(gamma_max: float) -> float:
    """Ground gradient [m/m] a departure is planned at, for a climb limit ``gamma_max`` [rad]."""
    return CLIMB_GRADIENT_SHARE * math.tan(gamma_max)


def climb_profile(route_xy: np.ndarray, ground: float, top: float, radius: float,
                  gradient: float) -> np.ndarray:
    """The climb along ``route_xy`` (K, 2) [m]: (M, 3) points of the sphere's centre from the
    start, rising ``gradient`` [m/m] from the ``ground`` [m] along the path until ``top``
    [m], and ending where it gets there (or at the route's end, still climbing). Where the
    climb is still lower than radius + LIFT_M above the ground (its first metres) the centre
    is held there, lest the sphere touch the ground it takes off from; above, the profile is
    the climb itself. (Checked from radius + LIFT_M up all the way, it ran 3.5 m above the
    plane, and a climb-out checked clear over Midtown met a roof 80 m out at 19 m.)"""
    xy = np.asarray(route_xy, float)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    z0 = ground + radius + LIFT_M
    reach = max(top - ground, 0.0) / gradient  # path length of the climb [m]
    floor = min((z0 - ground) / gradient, reach)  # where the climb rises above z0 [m]
    at = np.unique(np.concatenate([s[s < reach], [floor, min(reach, s[-1])]]))
    out = _climb_at(xy, s, at, z0, ground, top, gradient)
    return out if len(out) >= 2 else np.vstack([out, out])


def _climb_at(xy: np.ndarray, s: np.ndarray, d: np.ndarray, z0: float, ground: float,
              top: float, gradient: float) -> np.ndarray:
    """(M, 3) points of the climb at path distances ``d`` (M,) [m] along ``xy`` (K, 2) with
    cumulative lengths ``s`` (K,): on the path, at the climb's height, never below z0."""
    d = np.clip(np.asarray(d, float), 0.0, s[-1])
    k = np.clip(np.searchsorted(s, d, side="right") - 1, 0, len(xy) - 2)
    f = (d - s[k]) / np.maximum(s[k + 1] - s[k], 1e-12)
    z = np.clip(ground + gradient * d, z0, max(top, z0))
    return np.column_stack([xy[k] + f[:, None] * (xy[k + 1] - xy[k]), z])


def profile_clear(collider, profile: np.ndarray, radius: float) -> bool:
    """Whether a sphere of ``radius`` [m] swept along the polyline ``profile`` (M, 3) [m]
    touches no terrain (always, without terrain)."""
    if collider is None:
        return True
    p = np.asarray(profile, float)
    return not bool(np.any(collider.sweep_hits(p[:-1], p[1:], np.full(len(p) - 1, radius))))


def climb_outs(collider, start_xy: np.ndarray, ground: float, top: float, radius: float,
               gradient: float, preferred: float) -> list[tuple[float, np.ndarray]]:
    """Straight climb-outs from ``start_xy`` [m]: (heading [rad], end (2,) [m]) of clear
    straight climbs at ``gradient`` [m/m] to ``top`` [m], nearest ``preferred`` [rad] first;
    [] when none is clear (no take-off there).

    Headings are swept every HEADING_STEP_DEG with the sphere grown by CLEARANCE_M. A run
    of neighbouring clear headings gives its middle when it is narrow (the first clear
    heading next to a wall only grazes it: a crosswind or a degree of misalignment is then
    a collision); a wide one (open water, a square) gives every heading at least
    HEADING_TOLERANCE_DEG inside its edges that is nearest ``preferred`` or on a
    RUN_SAMPLE_DEG grid, so a climb-out whose end the route cannot start from (off the map,
    against a tower) has neighbours to fall back on."""
    start = np.asarray(start_xy, float)
    z0 = ground + radius + LIFT_M
    length = max(top - ground, 0.0) / gradient  # as climb_profile: from the ground
    floor = min((z0 - ground) / gradient, length)
    n = round(360.0 / HEADING_STEP_DEG)
    step = math.radians(HEADING_STEP_DEG)
    headings = step * np.arange(n)
    if collider is None:
        clear = np.ones(n, bool)
    else:
        unit = np.column_stack([np.sin(headings), np.cos(headings)])
        a = np.repeat(np.array([[start[0], start[1], z0]]), n, axis=0)
        f = np.column_stack([start + floor * unit, np.full(n, z0)])
        b = np.column_stack([start + length * unit, np.full(n, max(top, z0))])
        r = np.full(n, radius + CLEARANCE_M)
        clear = ~(np.asarray(collider.sweep_hits(a, f, r), bool) |
                  np.asarray(collider.sweep_hits(f, b, r), bool))
    found = [float(preferred) % (2 * math.pi)] if clear.all() else [
        h for lo, count in _clear_runs(clear) for h in _run_headings(
            lo * step, count * step, float(preferred))]
    found.sort(key=lambda h: heading_error(h, preferred))
    return [(h, start + length * np.array([math.sin(h), math.cos(h)])) for h in found]


#: A wide run of clear climb-out headings is also offered every this many degrees [deg].
RUN_SAMPLE_DEG = 5.0


def _clear_runs(clear: np.ndarray) -> list[tuple[int, int]]:
    """(first index, length) of each run of True in the circular ``clear`` (n,), which
    has at least one False."""
    n = len(clear)
    first = int(np.flatnonzero(~clear)[0])
    order = (first + np.arange(n)) % n
    runs, k = [], 0
    while k < n:
        if not clear[order[k]]:
            k += 1
            continue
        j = k
        while j < n and clear[order[j]]:
            j += 1
        runs.append((int(order[k]), j - k))
        k = j
    return runs


def _run_headings(lo: float, width: float, preferred: float) -> list[float]:
    """Headings [rad] offered from a run of clear ones from ``lo`` spanning ``width`` [rad]
    (its last clear heading at lo + width - one step): the middle of a narrow run; in a
    wide one, inside HEADING_TOLERANCE_DEG of each edge, the heading nearest ``preferred``
    and a RUN_SAMPLE_DEG grid."""
    span = width - math.radians(HEADING_STEP_DEG)  # first to last clear heading
    margin = math.radians(HEADING_TOLERANCE_DEG)
    if span <= 2 * margin:
        return [(lo + 0.5 * span) % (2 * math.pi)]
    inner = span - 2 * margin
    into = (preferred - lo - margin) % (2 * math.pi)  # preferred, measured from the inside edge
    nearest = into if into <= inner else (inner if into - inner < 2 * math.pi - into else 0.0)
    grid = np.arange(0.0, inner + 1e-12, math.radians(RUN_SAMPLE_DEG))
    return [float((lo + margin + d) % (2 * math.pi)) for d in np.unique([nearest, *grid])]


def leg_heading(route_xy: np.ndarray) -> float:
    """Compass heading of a route's first leg of non-zero length [rad] (0 for a point)."""
    xy = np.asarray(route_xy, float)
    d = np.diff(xy, axis=0)
    moving = np.flatnonzero(np.hypot(d[:, 0], d[:, 1]) > 1e-6)
    if not len(moving):
        return 0.0
    dx, dy = d[moving[0]]
    return math.atan2(dx, dy) % (2 * math.pi)


def heading_error(a: float, b: float) -> float:
    """Smallest angle between two headings [rad], in [0, pi]."""
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi)


#: Vehicles starting nearer each other than this take off one at a time [m].
DEPARTURE_SPACING_M = 150.0


def climbing_near(starts: np.ndarray, climbing: np.ndarray, i: int,
                  spacing: float = DEPARTURE_SPACING_M) -> bool:
    """Another vehicle than ``i`` that is ``climbing`` (N,) bool starts within ``spacing`` [m]
    of vehicle i's start (``starts`` (N, 2) ENU [m]).

    Departures near each other go one at a time: a climb is flown by the autopilot alone
    (TAKEOFF, NAV_TAKEOFF) and the autonomy takes each vehicle over only at its top, so two
    climbing together reach their routes together, too close to resolve (rush-hour-20:
    starts 36 m apart, routes crossing 30 m out, separation lost on every frame). One at a
    time, the first is on its route and keeps clear of the second's climb and hand-over."""
    others = np.asarray(climbing, bool).copy()
    others[i] = False
    d = np.hypot(*(np.asarray(starts, float)[:, :2] - np.asarray(starts, float)[i, :2]).T)
    return bool((others & (d < spacing)).any())


#: A plane's carrot runs about this far ahead [s of flight]: two L1 times at ArduPlane's
#: NAVL1_PERIOD 17 s and NAVL1_DAMPING 0.75 (``PlaneDriver.capture_reach``), so it cuts
#: a corner of its route by a chord of up to that length on either side.
CORNER_CUT_S = 8.1


def corners_clear(collider, route_xy: np.ndarray, ground: float, top: float, radius: float,
                  gradient: float, cut: float) -> bool:
    """Whether the climb along ``route_xy`` (K, 2) [m] stays clear of the terrain at the
    corners it turns below ``top`` [m], flown as a pursuit of a target ``cut`` [m] ahead
    flies them: the chord from ``cut`` before each such corner to ``cut`` after it, at the
    climb's heights there (:func:`climb_profile`), swept with a sphere of ``radius`` [m]."""
    xy = np.asarray(route_xy, float)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    z0 = ground + radius + LIFT_M
    corners = s[1:-1][ground + gradient * s[1:-1] < top]  # turned while still climbing
    if collider is None or not len(corners):
        return True
    a = _climb_at(xy, s, corners - cut, z0, ground, top, gradient)
    b = _climb_at(xy, s, corners + cut, z0, ground, top, gradient)
    return not bool(np.any(collider.sweep_hits(a, b, np.full(len(corners), radius))))

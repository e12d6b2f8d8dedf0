"""Guided targets on a route: the carrot a GUIDED autopilot chases (pure geometry)."""

from __future__ import annotations

import numpy as np


def route_carrot(waypoints: np.ndarray, n_waypoints: int, leg: int, p: np.ndarray,
                 offset: float, ahead: float, past_the_end: bool = False) -> np.ndarray:
    """Guided target (2,) [m] ``ahead`` m along the route past the projection of position
    p (2,) on leg ``leg`` (``waypoints`` (W, 2+), the first ``n_waypoints`` used), carried
    onto the next legs, at most the route's end (``past_the_end``: on along the last leg's
    line); shifted ``offset`` m right of its leg.

    A plane needs ``past_the_end``: GUIDED flies a circle round its target
    (``Plane::update_loiter``), and a target at the goal, nearer than L1 plus the circle's
    radius, is joined as that circle rather than flown to, with a swing wide of the route;
    a target on past the goal keeps it on the last leg's line through the goal, where the
    companion takes it to its way out.

    It does not stop at the current leg's end: a plane's carrot runs
    an L1 distance ahead, so its leg counter can trail behind it near the end of a route, and
    a target clipped to that leg's end is behind the aircraft (a GUIDED plane turns back for
    it: over Midtown, into a building 40 m from its goal)."""
    wp = np.asarray(waypoints, float)[:n_waypoints, :2]
    k = leg
    a, b = wp[k], wp[k + 1]
    length = max(float(np.hypot(*(b - a))), 1e-9)
    along = max(float(np.dot(p - a, (b - a) / length)), 0.0) + ahead
    while along > length and k + 2 < len(wp):
        along -= length
        k += 1
        a, b = wp[k], wp[k + 1]
        length = max(float(np.hypot(*(b - a))), 1e-9)
    u = (b - a) / length
    return a + offset * np.array([u[1], -u[0]]) + (along if past_the_end else
                                                   min(along, length)) * u


def beyond_capture(target: np.ndarray, position: np.ndarray, reach: float) -> np.ndarray:
    """(2,) ``target`` [m] moved out along its bearing from ``position`` (2,) [m] to at least
    ``reach`` [m] from it (unchanged if already that far, or if on the position itself).

    A GUIDED plane heads for a target by its bearing alone while outside its loiter capture
    (:meth:`companion.mavlink.drivers.PlaneDriver.capture_reach`): moved out along that
    bearing, the target asks for the same heading and is flown in capture, never joined as
    a circle."""
    target, position = np.asarray(target, float), np.asarray(position, float)
    d = target - position
    chord = float(np.hypot(*d))
    if chord >= reach or chord < 1e-6:
        return target.copy()
    return position + d * (reach / chord)


def along_path_to_capture(target: np.ndarray, direction: np.ndarray, position: np.ndarray,
                          reach: float) -> np.ndarray:
    """(2,) ``target`` [m], a point on the path the autonomy checked, moved on along that
    path's ``direction`` there (2,) until at least ``reach`` [m] from ``position`` (2,)
    (unchanged if already that far; moved along its bearing, as :func:`beyond_capture`, if
    ``direction`` is not finite or zero).

    GUIDED heads for a target by its bearing (``AP_L1_Control::update_loiter`` capture:
    lateral acceleration 4 zeta^2 v^2 sin(nu) / L1, whatever the distance). Pushed out along
    its bearing from the plane, a target some seconds ahead on the path sets the plane on the
    chord to it, and every corner is cut by that chord (Midtown-50 planes: into the corner
    building 60 m inside a turn). Pushed on along the path's tangent, the bearing is the
    path's heading a short lead ahead: the plane turns with the path, not across it."""
    target, position = np.asarray(target, float), np.asarray(position, float)
    u = np.asarray(direction, float)
    norm = float(np.hypot(*u)) if np.isfinite(u).all() else 0.0
    if norm < 1e-9:
        return beyond_capture(target, position, reach)
    u = u / norm
    d = target - position
    dist2 = float(d @ d)
    if dist2 >= reach * reach:
        return target.copy()
    along = float(d @ u)  # |d + s u| = reach, s >= 0
    s = -along + np.sqrt(max(along * along - dist2 + reach * reach, 0.0))
    return target + s * u

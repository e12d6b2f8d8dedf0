"""A mission flown from the ground: which vehicles climb straight up, the climb every other one
flies onto its route (:mod:`companion.departure`), and whether a plane can stop at its goal."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np

from companion import model
from companion.arrival import VTOL_MARGIN_M, column_clear, holding_level, way_out
from companion.departure import (
    CLEARANCE_M,
    CORNER_CUT_S,
    climb_gradient,
    climb_outs,
    climb_profile,
    corners_clear,
    leg_heading,
    profile_clear,
)
from companion.planner.route import polyline_length
from companion.planner.validate import fly_routes

#: The reason of every plan that failed at its departure starts with this...
DEPARTURE = "departure: "
#: ... and of every plan whose goal has no way out for its aircraft.
ARRIVAL = "arrival: "
GROUNDING = (DEPARTURE, ARRIVAL)


def grounded_plan(spec):
    """The plan of a vehicle kept on the ground: its start, twice (it never flies it)."""
    from companion.planner.planner import PlanResult

    here = np.array([[*spec.start, spec.altitude_m]] * 2, float)
    return PlanResult(here, 0.0, 0, False, "", 0, departure="not launched")


#: A vehicle that cannot climb vertically to its mission altitude climbs straight up this far
#: [m] (or to the mission altitude, if lower), then along its route under the autonomy.
HANDOFF_HEIGHT_M = 10.0


def takes_off_vertically(collider, frame: str, start_xy, altitude: float,
                         radius: float) -> bool:
    """A copter, or a QuadPlane whose column over its start is clear (the runtime's rule,
    :func:`companion.arrival.vertical_departure`, at ground 0)."""
    return frame == "copter" or (frame == "quadplane" and column_clear(
        collider, np.asarray(start_xy, float), altitude, 0.0, radius + VTOL_MARGIN_M))


#: A climb-out whose top is too near the terrain for the planner's map flies on straight at
#: the mission altitude, up to this far, to the first point the route can start from [m].
EXTEND_M = 300.0


def _into_the_open(collider, omap, heading: float, end: np.ndarray, alt: float,
                   radius: float) -> tuple[float, np.ndarray] | None:
    """(heading, the first point at or beyond ``end`` on the climb-out's line that the
    obstacle map calls free and that a straight level flight from ``end`` reaches clear)."""
    d = np.array([np.sin(heading), np.cos(heading)])
    pts = end + np.arange(0.0, EXTEND_M + 1e-9, 10.0)[:, None] * d
    free = np.flatnonzero(omap.points_free(pts))
    if not len(free):
        return None
    target = pts[free[0]]
    if free[0] and collider is not None and collider.sweep_hits(
            np.array([*end, alt]), np.array([*target, alt]), radius + CLEARANCE_M):
        return None
    return heading, target


def plan_departures(planner, mission, classes, vehicles, results: list) -> list:
    """``results`` (mission order) with each vehicle's departure and, for a plane or a
    QuadPlane, its way out at the goal (:func:`check_ways_out`): vertical ones as they are; a
    plane keeps its route when the climb along it is clear, otherwise it gets a straight
    climb-out and its route is planned again from the climb-out's end (explicit waypoints
    cannot be re-planned: that vehicle fails with the reason). The joined route is validated
    by flight at the mission altitude like any other (the turn onto the route included), and its
    departure in the mission's design wind (``companion.design_wind_mps``,
    :func:`_departure_blocked`); when it fails, the
    next climb-out is tried, up to CLIMB_OUTS_TRIED."""
    collider = planner.terrain.collider
    out = list(results)
    rerouted = {}  # index -> [(climb-out heading, end xy)], best first
    for i, (spec, r) in enumerate(zip(mission.vehicles, results, strict=True)):
        if r.failed:
            continue
        alt, radius = float(spec.altitude_m), float(spec.exclusion_radius_m)
        frame = classes[spec.vehicle_class].frame
        if frame == "copter" and not column_clear(
                collider, np.asarray(spec.start, float), min(HANDOFF_HEIGHT_M, alt), 0.0,
                radius):
            # its take-off point is inside or right under a structure: even its short climb
            # hits it (reorder-3's uav3 starts over the solid block under its tunnel, and a
            # copter launched there crashed on lifting off)
            out[i] = dataclasses.replace(
                r, waypoints=None, length_m=float("nan"), failed=True, reason=DEPARTURE + (
                    f"its take-off point is inside or under terrain (no clear climb of "
                    f"{min(HANDOFF_HEIGHT_M, alt):g} m from the ground)"))
            continue
        if takes_off_vertically(collider, frame, spec.start, alt, radius):
            # a QuadPlane's transition to the wing runs straight ahead from the top of its
            # climb: it faces its first leg (a copter turns where it hovers)
            out[i] = dataclasses.replace(r, departure="vertical", launch_heading=math.nan
                                         if frame == "copter" else leg_heading(r.waypoints[:, :2]))
            continue
        gradient = climb_gradient(float(vehicles[i].params[model.GAMMA_MAX]))
        xy = r.waypoints[:, :2]
        heading = leg_heading(xy)
        # along the route when it is clear, corners included as the plane flies them: its
        # carrot runs two L1 distances ahead and cuts every corner, low among the buildings
        climb = climb_profile(xy, 0.0, alt, radius, gradient)
        cut = CORNER_CUT_S * float(vehicles[i].speed)
        if profile_clear(collider, climb, radius + CLEARANCE_M) and corners_clear(
                collider, xy, 0.0, alt, radius + CLEARANCE_M, gradient, cut):
            out[i] = dataclasses.replace(r, departure="along its route", launch_heading=heading)
            continue
        omap, _ = planner.maps(alt, radius)  # the route is planned from the climb-out's end
        found = list(itertools.islice(
            (joined for h, end in climb_outs(collider, xy[0], 0.0, alt, radius, gradient,
                                             heading)
             if (joined := _into_the_open(collider, omap, h, end, alt, radius))),
            CLIMB_OUTS_TRIED))
        if not found or spec.waypoints is not None:
            why = "no straight climb from its start to the mission altitude is clear" \
                if not found else "the climb along its given waypoints hits terrain"
            out[i] = dataclasses.replace(r, waypoints=None, length_m=float("nan"),
                                         failed=True, reason=DEPARTURE + why)
            continue
        rerouted[i] = found
    for k, plan in _routes_from_climb_outs(planner, mission, vehicles, rerouted).items():
        out[k] = plan
    return check_ways_out(collider, mission, classes, vehicles, out)


#: Climb-outs tried per plane, nearest its route's first leg first: the route planned from
#: one's end may not be flyable (the turn onto it, a goal out of reach from there).
CLIMB_OUTS_TRIED = 8


def _routes_from_climb_outs(planner, mission, vehicles, climb_outs_of: dict) -> dict:
    """{mission index: plan} for each vehicle of ``climb_outs_of`` ({index: [(heading,
    end xy)], best first}): the route planned from the end of its first climb-out whose
    joined route (start, then the route from the end) is validated by flight at the mission
    altitude, in still air and in the design wind (:func:`_departure_blocked`), or the
    failure of its last one. Each round plans and flies the next climb-out
    of every vehicle still without a route together."""
    out, why, tried = {}, {}, dict.fromkeys(climb_outs_of, 0)
    while tried:
        idx = list(tried)
        legs = planner.plan_many([climb_outs_of[k][tried[k]][1] for k in idx],
                                 [np.array(mission.vehicles[k].goal, float) for k in idx],
                                 [float(mission.vehicles[k].altitude_m) for k in idx],
                                 [vehicles[k] for k in idx])
        joined = {}
        for k, leg in zip(idx, legs, strict=True):
            if leg.failed:
                why[k] = dataclasses.replace(leg, reason=f"{DEPARTURE}after its climb-out, "
                                                         f"{leg.reason}")
            else:
                start = np.array([[*mission.vehicles[k].start, leg.waypoints[0, 2]]])
                joined[k] = (np.vstack([start, leg.waypoints]), leg)
        if joined:
            ks = list(joined)
            blocked = _departure_blocked(planner, mission.companion.design_wind_mps,
                                         [joined[k][0][:, :2] for k in ks],
                                         [mission.vehicles[k].altitude_m for k in ks],
                                         [vehicles[k] for k in ks])
            for k, wind_from in zip(ks, blocked, strict=True):
                wp, leg = joined[k]
                if wind_from is None:
                    out[k] = dataclasses.replace(
                        leg, waypoints=wp, length_m=polyline_length(wp[:, :2]),
                        departure="climb-out", launch_heading=climb_outs_of[k][tried[k]][0])
                else:
                    why[k] = dataclasses.replace(
                        leg, waypoints=None, length_m=float("nan"), failed=True,
                        reason=DEPARTURE + "the turn from its climb-out onto the route hits "
                                           "terrain" + wind_from)
        for k in idx:
            tried[k] += 1
            if k in out or tried[k] == len(climb_outs_of[k]):
                del tried[k]
                out.setdefault(k, why.get(k))
    return out


#: The departure flown in the design wind: the climb-out, then this much of the route [m]
#: (the turn onto it and its first streets; beyond, the companion flies with the wind it
#: has identified and avoidance watches the terrain).
DEPARTURE_CHECK_M = 300.0
#: Directions the design wind blows from [deg], every 45.
WIND_FROM_DEG = tuple(range(0, 360, 45))


def _departure_part(xy: np.ndarray) -> np.ndarray:
    """The start, the climb-out's end and the route's waypoints up to the first one
    DEPARTURE_CHECK_M beyond it, of a joined route's (K, 2) waypoints [m]."""
    along = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(xy[1:], axis=0), axis=1))]
    return xy[:int(np.searchsorted(along, DEPARTURE_CHECK_M)) + 2]


def _departure_blocked(planner, wind: float, routes: list, altitudes: list,
                       vehicles: list) -> list:
    """For each joined route ((K, 2) waypoints [m], climb-out first): None when it is flown
    clear at its altitude in still air and its departure (:func:`_departure_part`) also in
    ``wind`` [m/s] from every direction of WIND_FROM_DEG; otherwise
    the text of the first case that hits terrain ("" for still air)."""
    collider, m = planner.terrain.collider, len(routes)
    speed = np.array([v.speed for v in vehicles])
    radius = np.array([v.radius for v in vehicles])
    params = np.stack([v.params for v in vehicles])
    alt = np.asarray(altitudes, float)
    still = fly_routes(collider, routes, alt, speed, radius, params, dt=planner.config.dt_s)
    out: list = [None if ok else "" for ok in still.completed]
    w = float(wind)
    if w == 0.0 or all(o is not None for o in out):
        return out
    frm = np.radians(WIND_FROM_DEG)
    # a wind from bearing b blows towards b + 180 deg: ENU (-w sin b, -w cos b, 0)
    blowing = np.column_stack([-w * np.sin(frm), -w * np.cos(frm), np.zeros(len(frm))])
    n = len(frm)
    parts = [_departure_part(r) for r in routes]
    windy = fly_routes(collider, [p for p in parts for _ in range(n)], np.repeat(alt, n),
                       np.repeat(speed, n), np.repeat(radius, n), np.repeat(params, n, axis=0),
                       dt=planner.config.dt_s, wind=np.tile(blowing, (m, 1)))
    for j in range(m):
        if out[j] is None:
            bad = np.flatnonzero(~windy.completed[j * n:(j + 1) * n])
            if len(bad):
                out[j] = f" in a {w:g} m/s wind from {WIND_FROM_DEG[bad[0]]} deg"
    return out


def check_ways_out(collider, mission, classes, vehicles, results: list) -> list:
    """``results`` with every plane and QuadPlane that could not leave the airspace at its
    goal failed (ARRIVAL): no vertical landing there (a QuadPlane) and no clear holding
    circle near it (:func:`companion.arrival.way_out`, tangent to the last leg, at the
    holding level the runtime flies: :func:`companion.arrival.holding_level` of the routes
    planned). A copter can always hover where it stops."""
    out = list(results)
    flown = [r for r in results if not r.failed]
    if not flown:
        return out
    level = holding_level(np.concatenate([r.waypoints[:, 2] for r in flown]),
                          np.array([s.exclusion_radius_m for s in mission.vehicles]),
                          mission.avoidance.config().climb_m)
    for i, (spec, r) in enumerate(zip(mission.vehicles, results, strict=True)):
        frame = classes[spec.vehicle_class].frame
        if r.failed or frame == "copter":
            continue
        wp = r.waypoints
        d = wp[-1, :2] - wp[-2, :2]
        heading = float(np.arctan2(d[0], d[1]))
        exit_ = way_out(collider, wp[-1], 0.0, float(spec.exclusion_radius_m),
                        frame == "quadplane", [], float(spec.cruise_speed_mps),
                        float(vehicles[i].params[model.PHI_MAX]), heading, wing=True,
                        level=level)
        if exit_ is None:
            out[i] = dataclasses.replace(r, waypoints=None, length_m=float("nan"), failed=True,
                                         reason=ARRIVAL + "no landing column or clear holding "
                                                          "circle at its goal for a " + frame)
    return out

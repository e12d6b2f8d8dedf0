"""The guided carrot: a point on the route, a look-ahead past the vehicle, never behind it."""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from companion.setpoints import route_carrot

coords = st.floats(-300, 300, allow_nan=False)


def _point_at(route: np.ndarray, s: float) -> np.ndarray:
    """The point at path distance s [m] from the route's start (at most its end)."""
    for a, b in itertools.pairwise(route):
        length = float(np.hypot(*(b - a)))
        if s <= length:
            return a + (b - a) * (s / length)
        s -= length
    return route[-1]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(coords, coords), min_size=2, max_size=6, unique=True),
       st.tuples(coords, coords), st.floats(0, 200), st.data())
def test_the_carrot_is_on_the_route_ahead_of_the_vehicle(points, p, ahead, data):
    route = np.array(points)
    legs = np.hypot(*np.diff(route, axis=0).T)
    assume(legs.min() > 1.0)
    leg = data.draw(st.integers(0, len(route) - 2))
    p = np.array(p)
    target = route_carrot(route, len(route), leg, p, 0.0, ahead)
    a, b = route[leg], route[leg + 1]
    proj = max(float(np.dot(p - a, (b - a) / legs[leg])), 0.0)  # past the leg's end: onward
    expected = _point_at(route, legs[:leg].sum() + proj + ahead)
    assert np.allclose(target, expected, atol=1e-6)


def test_a_vehicle_past_its_legs_end_chases_the_next_leg_not_the_corner_behind_it():
    """The Midtown case: the leg counter trails a plane that cut a corner; the carrot must be
    ahead on the next legs, not the corner 14 m behind it."""
    route = np.array([[3.6, 662.0], [30.8, 702.1], [65.7, 707.1], [106.6, 694.1]])
    plane = np.array([36.7, 689.4])
    target = route_carrot(route, 4, 0, plane, 0.0, 60.0)
    assert target[0] > plane[0] + 30 and np.linalg.norm(target - route[1]) > 40


def test_a_planes_carrot_runs_on_past_the_goal_along_the_last_leg():
    route = np.array([[0.0, 0.0], [100.0, 0.0]])
    here = np.array([80.0, 2.0])
    assert np.allclose(route_carrot(route, 2, 0, here, 0.0, 60.0), [100.0, 0.0])
    assert np.allclose(route_carrot(route, 2, 0, here, 0.0, 60.0, past_the_end=True),
                       [140.0, 0.0])


def test_a_wing_handed_its_route_from_the_hover_gets_a_target_beyond_its_loiter_capture():
    """A QuadPlane whose vertical climb ends hovers, ground speed 0. Predicted from that
    standstill, its guided target fell about 31 m ahead: nearer than L1 plus the target's
    loiter radius, where GUIDED joins the circle round the target instead of heading for
    it and swings to the left of the route (rush-hour-20 as QuadPlanes: two vehicles into
    walls 2.5 s after their transitions). Predicted at AIRSPEED_MIN, which its transition
    leaves at, and pushed on along the predicted path to the capture reach, the target lies
    beyond that distance on the route's heading; a hovering copter's stays near."""
    from companion import guidance, model
    from companion.avoidance.prediction import Intent
    from companion.control import lookahead_targets
    from companion.identification import air_state
    from companion.mavlink.drivers import CARROT_RADIUS_M, L1_TIME_PER_PERIOD, plane_lead_s
    from companion.routes import straight_routes
    from companion.setpoints import along_path_to_capture
    from companion.vehicles import load_vehicle_classes

    classes = load_vehicle_classes()
    routes = straight_routes([[0.0, 0.0, 80.0]] * 2, [[800.0, -400.0, 80.0]] * 2, [10.0] * 2,
                             [3.0] * 2,
                             [classes["quadplane-small"], classes["multirotor-delivery"]])
    hover = model.initial_state(routes.waypoints[:, 0], np.full(2, 2.0), np.full(2, 0.5))
    v_min = np.array([routes.params[0, model.V_MIN], 0.0])
    state = air_state(hover, np.zeros((2, 3)), np.zeros((2, 3)), v_min)
    gains = guidance.design_gains(routes.params, routes.cruise_speed, 1.0).array
    lead = np.array([plane_lead_s(17.0, 0.75), 2.0])
    ahead, tangent = lookahead_targets(state, np.zeros(2, np.int64), routes.cruise_speed,
                                       routes, gains, routes.params, np.full(2, 5.0),
                                       Intent.none(2, 2), 0.0, np.arange(2), lead,
                                       tangents=True)
    start = routes.waypoints[0, 0, :2]
    l1 = L1_TIME_PER_PERIOD * 0.75 * 17.0 * routes.cruise_speed[0]
    reach = 2.0 * l1 + CARROT_RADIUS_M  # PlaneDriver.capture_reach
    target = along_path_to_capture(ahead[0, :2], tangent[0], start, reach)
    assert np.hypot(*(target - start)) >= reach - 1e-6
    route_dir = np.array([800.0, -400.0]) / np.hypot(800.0, 400.0)
    assert (target - start) @ route_dir / np.hypot(*(target - start)) > np.cos(np.radians(5))
    assert np.hypot(*(ahead[1, :2] - start)) < 25.0  # the copter's stays near
    slow = lookahead_targets(hover, np.zeros(2, np.int64), routes.cruise_speed, routes, gains,
                             routes.params, np.full(2, 5.0), Intent.none(2, 2), 0.0,
                             np.arange(2), lead)
    assert np.hypot(*(slow[0, :2] - routes.waypoints[0, 0, :2])) < l1 + CARROT_RADIUS_M


@settings(max_examples=200, deadline=None)
@given(st.tuples(coords, coords), st.tuples(coords, coords), st.floats(0, 150))
def test_a_planes_target_moved_out_keeps_its_bearing_and_clears_the_capture(target, here, reach):
    """beyond_capture moves a near target out to ``reach`` along the same bearing (the one
    thing GUIDED's capture steers by) and leaves a far one where it is."""
    from companion.setpoints import beyond_capture

    target, here = np.array(target), np.array(here)
    moved = beyond_capture(target, here, reach)
    chord = np.hypot(*(target - here))
    assume(chord > 1e-3)
    assert np.hypot(*(moved - here)) >= reach - 1e-6
    if chord >= reach:
        assert np.array_equal(moved, target)
    else:
        assert abs(np.hypot(*(moved - here)) - reach) < 1e-6
        d0, d1 = (target - here) / chord, (moved - here) / reach
        assert np.allclose(d0, d1, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(st.tuples(coords, coords), st.floats(-np.pi, np.pi), st.tuples(coords, coords),
       st.floats(0, 150))
def test_a_planes_target_pushed_along_its_path_stays_on_the_tangent_and_clears_the_capture(
        target, heading, here, reach):
    """along_path_to_capture moves a near target on along the path's direction to exactly
    ``reach`` from the vehicle (never backwards), and leaves a far one where it is."""
    from companion.setpoints import along_path_to_capture

    target, here = np.array(target), np.array(here)
    u = np.array([np.sin(heading), np.cos(heading)])
    out = along_path_to_capture(target, 3.0 * u, here, reach)
    moved = out - target
    if np.hypot(*(target - here)) >= reach:
        assert np.allclose(out, target)
    else:
        assert abs(np.hypot(*(out - here)) - reach) < 1e-6 * max(1.0, reach)
        assert abs(moved[0] * u[1] - moved[1] * u[0]) < 1e-6 * max(1.0, reach)  # on the line
        assert moved @ u >= -1e-9  # forwards

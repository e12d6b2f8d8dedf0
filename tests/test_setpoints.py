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

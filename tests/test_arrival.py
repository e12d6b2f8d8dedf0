"""Where an arrived vehicle goes: land over a clear column, or hold on a clear circle."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.arrival import (
    MARGIN_M,
    Hold,
    column_clear,
    holding_circle,
    landing_spiral_radius,
    turn_radius,
)
from tests.test_planner import boxes_terrain

TOWER = boxes_terrain([(0, 0, 20, 20, 80)])


def test_turn_and_spiral_radii():
    assert math.isclose(turn_radius(10.0, math.radians(45)), 100 / 9.80665)
    assert landing_spiral_radius(3.0, math.radians(30)) == 4.0  # the floor
    assert landing_spiral_radius(9.0, math.radians(45)) > 2 * 8.0


def test_column_over_a_tower_is_blocked_beside_it_clear():
    c = TOWER.collider
    assert not column_clear(c, np.array([10.0, 10.0]), 120.0, 0.0, 5.0)
    assert not column_clear(c, np.array([24.0, 10.0]), 120.0, 0.0, 5.0)  # 4 m from the wall
    assert column_clear(c, np.array([30.0, 10.0]), 120.0, 0.0, 5.0)
    assert column_clear(c, np.array([10.0, 10.0]), 120.0, 90.0, 5.0)  # above the roof


@settings(max_examples=40, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(10.0, 40.0))
def test_tangent_circle_in_open_sky(heading, radius):
    here = np.array([500.0, 500.0, 50.0])
    hold = holding_circle(TOWER.collider, here, radius, 3.0, [], heading, 5.0)
    assert hold is not None
    rel = here[:2] - hold.centre[:2]
    assert math.isclose(float(np.hypot(*rel)), radius, rel_tol=1e-9)
    # clockwise motion at the vehicle's position is along its heading
    motion = np.array([-rel[1], rel[0]]) * -1.0  # rotate rel by -90 deg (clockwise)
    assert np.dot(motion / radius, [math.sin(heading), math.cos(heading)]) > 0.999


def test_hold_next_to_a_tower_keeps_clear_of_it_and_of_other_holds():
    here = np.array([30.0, 10.0, 50.0])
    heading = math.pi  # flying south: the tangent circle (centre west) cuts the tower
    hold = holding_circle(TOWER.collider, here, 20.0, 3.0, [], heading, 10.0)
    assert hold is not None
    d, _ = TOWER.collider.clearance(hold.centre[None], 200.0)
    assert d[0] >= 20.0 + 3.0 + MARGIN_M + 20.0
    other = holding_circle(TOWER.collider, here, 20.0, 3.0, [(hold, 3.0)], heading, 10.0)
    assert other is not None
    gap = float(np.hypot(*(other.centre[:2] - hold.centre[:2])))
    assert gap >= 20.0 + 20.0 + 3.0 + 3.0 + MARGIN_M
    # a hold 50 m higher does not constrain it
    high = Hold(np.r_[hold.centre[:2], 100.0], 20.0)
    same = holding_circle(TOWER.collider, here, 20.0, 3.0, [(high, 3.0)], heading, 10.0)
    assert np.allclose(same.centre, hold.centre)

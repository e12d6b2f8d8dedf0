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
    turn_radius,
)
from tests.conftest import boxes_terrain

TOWER = boxes_terrain([(0, 0, 20, 20, 80)])


def test_turn_radius():
    assert math.isclose(turn_radius(10.0, math.radians(45)), 100 / 9.80665)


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


def test_landing_columns_and_holding_circles_keep_clear_of_each_other():
    from companion.arrival import column_free

    ring = Hold(np.array([0.0, 0.0, 60.0]), 30.0)
    taken = [(ring, 3.0)]
    # a descent from 60 m through the ring's altitude: clear only well inside or outside it
    assert not column_free(np.array([30.0, 0.0]), 60.0, 0.0, 3.0, taken)
    assert not column_free(np.array([20.0, 0.0]), 60.0, 0.0, 3.0, taken)  # 10 m from the ring
    assert column_free(np.array([0.0, 0.0]), 60.0, 0.0, 3.0, taken)  # its centre: 30 m away
    assert column_free(np.array([50.0, 0.0]), 60.0, 0.0, 3.0, taken)
    assert column_free(np.array([30.0, 0.0]), 40.0, 0.0, 3.0, taken)  # wholly below it
    # a landing column is airspace taken: a later holding circle at its altitudes avoids it
    column = Hold(np.array([100.0, 0.0, 60.0]), 0.0, floor=0.0)
    here = np.array([100.0, 0.0, 45.0])
    hold = holding_circle(None, here, 20.0, 3.0, [(column, 3.0)])
    assert np.hypot(*(hold.centre[:2] - column.centre[:2])) >= 20.0 + 3 + 3 + MARGIN_M
    assert column.vertical_gap(45.0) == 0.0 and column.vertical_gap(70.0) == 10.0
    free = holding_circle(None, np.array([100.0, 0.0, 90.0]), 20.0, 3.0, [(column, 3.0)])
    assert np.allclose(free.centre, [100.0, 0.0, 90.0])  # 30 m above the column's top


def test_way_out_lands_a_vtol_over_a_clear_column_else_holds():
    from companion.arrival import VTOL_MARGIN_M, vertical_departure, way_out

    c = TOWER.collider
    bank = math.radians(30)
    # in the open beside the tower: a VTOL lands straight down, a fixed wing holds
    land = way_out(c, np.array([60.0, 10.0, 50.0]), 0.0, 3.0, True, [], 12.0, bank, 0.0)
    assert land.floor == 0.0 and land.radius == 0.0 and np.allclose(land.centre[:2], [60, 10])
    hold = way_out(c, np.array([60.0, 10.0, 50.0]), 0.0, 3.0, False, [], 12.0, bank, 0.0)
    assert hold.floor is None and hold.radius >= 10.0
    # over the roof's edge the column is blocked: the VTOL holds instead
    edge = way_out(c, np.array([21.0, 10.0, 100.0]), 0.0, 3.0, True, [], 12.0, bank, 0.0)
    assert edge.floor is None
    # a second VTOL landing right next to the first keeps clear of its column
    near = way_out(c, np.array([64.0, 10.0, 50.0]), 0.0, 3.0, True, [(land, 3.0)], 12.0,
                   bank, 0.0)
    assert near.floor is None
    # departures: straight up only for a VTOL with exclusion + margin of clear column
    gap = 20.0 + 3.0 + VTOL_MARGIN_M  # the wall is at x = 20
    assert vertical_departure(c, np.array([gap + 0.1, 10.0]), 60.0, 0.0, 3.0, True)
    assert not vertical_departure(c, np.array([gap - 0.5, 10.0]), 60.0, 0.0, 3.0, True)
    assert not vertical_departure(c, np.array([60.0, 10.0]), 60.0, 0.0, 3.0, False)


def test_a_vertical_climb_waits_for_traffic_crossing_its_column():
    from companion.arrival import climb_clear

    dt, k = 0.25, np.arange(81)
    # one vehicle crossing over the start (0, 0) at 40 m, eastbound at 10 m/s, there at 10 s
    cross = np.stack([-100.0 + 10.0 * k * dt, np.zeros(81), np.full(81, 40.0)], axis=1)
    traj, radii = cross[None], np.array([3.0])
    # climbing at 2.5 m/s from the ground, the vehicle is at 25 m when the other passes:
    # 15 m apart vertically, clear; at 4 m/s it would be at 40 m: a conflict
    assert climb_clear(np.zeros(2), 0.0, 60.0, 2.5, 3.0, traj, radii, dt)
    assert not climb_clear(np.zeros(2), 0.0, 60.0, 4.0, 3.0, traj, radii, dt)
    # hovering at the top (40 m) by the time the other passes: a conflict
    assert not climb_clear(np.zeros(2), 0.0, 40.0, 10.0, 3.0, traj, radii, dt)
    # the same crossing 30 m to the north is clear; and one already past (an old cycle) too
    assert climb_clear(np.zeros(2), 0.0, 40.0, 10.0, 3.0, traj + [0, 30.0, 0], radii, dt)
    assert climb_clear(np.zeros(2), 0.0, 40.0, 10.0, 3.0, traj, radii, dt, delay=12.0)
    # vehicles that left the airspace (NaN) and an empty fleet never block
    assert climb_clear(np.zeros(2), 0.0, 40.0, 10.0, 3.0, np.full((1, 81, 3), np.nan), radii,
                       dt)
    assert climb_clear(np.zeros(2), 0.0, 40.0, 10.0, 3.0, np.zeros((0, 81, 3)), radii[:0], dt)


def test_a_wing_holds_ahead_never_behind_it():
    """A plane flying north with a block on its right (the tangent circle is blocked) and
    open space behind it: a copter may take the nearest circle anywhere, a wing only one
    within AHEAD_DEG of its heading (turning back in a street is what hit a building in
    Midtown)."""
    from companion.arrival import AHEAD_DEG

    # a street north between two blocks, open beyond y = 200 and behind (south-west)
    terrain = boxes_terrain([(12, -300, 300, 200, 100), (-300, 40, -12, 200, 100),
                             (-300, -300, -300 + 1, -300 + 1, 5)])
    here, heading = np.array([0.0, 0.0, 50.0]), 0.0
    anywhere = holding_circle(terrain.collider, here, 15.0, 3.0, [], heading, 10.0)
    ahead = holding_circle(terrain.collider, here, 15.0, 3.0, [], heading, 10.0, AHEAD_DEG)
    assert anywhere is not None and anywhere.centre[1] < 0  # the open space behind
    assert ahead is not None and ahead.centre[1] > 200  # up the street, in the open
    off = ahead.centre[:2] - here[:2]
    assert off[1] >= math.cos(math.radians(AHEAD_DEG)) * np.hypot(*off) - 1e-9


def test_a_vehicle_arriving_during_a_climb_keeps_its_goal_column_from_that_departure():
    """Its prediction ends at its goal, but it lands or holds there: a departure 11 m from
    that goal waits while the other arrives within the climb's time (Midtown-50 uav028
    climbed into uav024 landing next to it); a column 40 m off, or a vehicle still far from
    its goal, does not."""
    from companion.arrival import arriving_columns, column_free, remaining_route_m

    wp = np.array([[[0.0, -600.0], [0.0, -100.0], [0.0, 0.0]],
                   [[500.0, 2000.0], [500.0, 100.0], [500.0, 0.0]]])
    here = np.array([[0.0, -300.0], [500.0, 1800.0]])
    rem = remaining_route_m(wp, np.array([3, 3]), np.array([0, 0]), here)
    assert np.allclose(rem, [300.0, 1800.0])
    taken = arriving_columns(wp[:, -1], np.array([120.0, 120.0]), np.array([3.0, 3.0]), rem,
                             np.array([12.0, 12.0]), within_s=60.0)  # 25 s and 150 s away
    assert len(taken) == 1 and np.allclose(taken[0][0].centre, [0.0, 0.0, 120.0])
    assert not column_free(np.array([9.3, 5.8]), 120.0, 0.0, 3.0, taken)  # 11 m away
    assert column_free(np.array([40.0, 0.0]), 120.0, 0.0, 3.0, taken)
    assert column_free(np.array([500.0, 0.0]), 120.0, 0.0, 3.0, taken)  # 150 s off


def test_holds_are_flown_above_the_band_the_fleet_cruises_and_manoeuvres_in():
    from companion.arrival import holding_level, way_out

    level = holding_level(np.array([[80.0, 95.0], [120.0, 100.0]]), np.array([3.0, 5.0]),
                          15.0)
    assert level == 120.0 + 15.0 + 2 * 5.0 + MARGIN_M
    bank = math.radians(30)
    here = np.array([60.0, 10.0, 50.0])
    hold = way_out(TOWER.collider, here, 0.0, 3.0, False, [], 12.0, bank, 0.0, level=level)
    # the circle is at the level, and takes the band it is climbed through
    assert hold.centre[2] == level and hold.floor == 50.0 and not hold.column
    assert hold.vertical_gap(50.0) == 0.0 and hold.vertical_gap(level + 10.0) == 10.0
    # already above the level: the circle stays where the vehicle is
    up = way_out(TOWER.collider, np.array([60.0, 10.0, 200.0]), 0.0, 3.0, False, [], 12.0,
                 bank, 0.0, level=level)
    assert up.centre[2] == 200.0 and up.floor is None


def test_a_climbed_circle_keeps_its_whole_band_clear_of_terrain_and_of_other_holds():
    # beside the 80 m tower: a circle at 50 m fits where the vehicle is, but one climbed
    # from 90 m (above the roof) to 100 m is checked there too, and one climbed from 50 m to
    # 100 m must keep the tower's wall clear over the whole band
    here = np.array([50.0, 10.0, 50.0])
    low = holding_circle(TOWER.collider, here, 12.0, 3.0, [], 0.0, 5.0, top=100.0)
    assert low is not None and low.floor == 50.0
    d, _ = TOWER.collider.clearance(np.r_[low.centre[:2], 50.0][None], 200.0)
    assert d[0] >= 12.0 + 3.0 + MARGIN_M + 10.0
    # a hold taken higher up, in the band this one climbs through, is kept clear of
    above = Hold(np.r_[low.centre[:2], 80.0], 12.0)
    other = holding_circle(TOWER.collider, here, 12.0, 3.0, [(above, 3.0)], 0.0, 5.0,
                           top=100.0)
    assert other is not None
    assert np.hypot(*(other.centre[:2] - above.centre[:2])) >= 12 + 12 + 3 + 3 + MARGIN_M
    # ... but not when the vehicle holds where it is, below that band
    level = holding_circle(TOWER.collider, here, 12.0, 3.0, [(Hold(
        np.r_[low.centre[:2], 100.0], 12.0), 3.0)], 0.0, 5.0)
    assert level is not None and level.floor is None

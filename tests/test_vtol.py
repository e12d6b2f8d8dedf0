"""QuadPlane VTOL flight in the simulator's truth: straight up, hover, transition, straight
down (no sockets: the autopilot and airframe of one vehicle, stepped directly)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.mavlink import codec
from companion.model import ModelParams
from companion.terrain.mesh import Frame
from companion.vehicles import load_vehicle_classes
from simulator.mavlink.airframe import Airframe
from simulator.mavlink.autopilot import Autopilot
from simulator.mavlink.params import default_params

DT = 0.02
VTOL = load_vehicle_classes()["quadplane-small"]  # a QuadPlane (Q_ENABLE=1)


def vehicle(home=(100.0, 200.0, 0.0)):
    homes = np.array([home])
    params = ModelParams.from_classes([VTOL]).array
    air = Airframe(homes, np.zeros(1), params, np.array([3.0]), None)
    pilot = Autopilot(0, 1, air, codec.GeoFrame.from_frame(Frame()),
                      default_params(1, VTOL, 1.3 * VTOL.v_min), homes[0])
    pilot.armed = True
    return air, pilot


def fly(air, pilot, seconds, t0=0.0, record=None):
    t = t0
    for _ in range(round(seconds / DT)):
        air.step(DT)
        t += DT
        pilot.last_control = t  # a companion is there: no failsafe
        pilot.tick(t)
        if record is not None:
            record.append(air.state[0, :3].copy())
    return t


def test_vtol_take_off_climbs_straight_up_and_hovers():
    air, pilot = vehicle()
    pilot.start_vtol_takeoff(60.0)
    path = []
    t = fly(air, pilot, 40.0, record=path)
    path = np.array(path)
    assert np.abs(path[:, :2] - [100.0, 200.0]).max() < 1e-9  # not a metre off the column
    assert path[-1, 2] == pytest.approx(60.0, abs=0.5)
    assert pilot.mode == codec.PlaneMode.LOITER and air.hover[0]  # hovering at the top
    climb = np.diff(path[:, 2]) / DT
    assert climb.max() <= 2.5 * 1.05  # Q_WP_SPEED_UP (the rate loop overshoots by a few %)
    # a guided target: forward transition towards it, then wing-borne flight
    pilot.set_mode(codec.PlaneMode.GUIDED, t)
    assert air.hover[0]  # GUIDED without a target keeps hovering
    pilot.go_to(codec.Target(position_enu=np.array([100.0, 700.0, 60.0])))
    assert not air.hover[0]
    assert air.state[0, 6] == pytest.approx(VTOL.v_min) and air.state[0, 3] == pytest.approx(0)
    fly(air, pilot, 10.0, t)
    assert air.state[0, 1] > 200.0 + 8 * VTOL.v_min and abs(air.state[0, 0] - 100.0) < 1.0


def test_vtol_landing_stops_over_its_point_and_descends_vertically():
    air, pilot = vehicle(home=(0.0, 0.0, 0.0))
    pilot.start_vtol_takeoff(50.0)
    t = fly(air, pilot, 30.0)
    pilot.go_to(codec.Target(position_enu=np.array([0.0, 1000.0, 50.0])))
    t = fly(air, pilot, 20.0, t)
    here = air.state[0, :3].copy()
    assert here[1] > 50.0 and not air.hover[0]
    centre = here + [0.0, 3.0, 0.0]
    assert pilot.set_mode(codec.PlaneMode.QLAND, t)
    pilot.start_vertical_landing(centre)
    path = []
    v0 = float(np.hypot(*air.velocity[0, :2]))
    fly(air, pilot, 150.0, t, record=path)
    path = np.array(path)
    assert not air.flying[0] and not pilot.armed  # landed and disarmed
    low = path[:, 2] < 49.0  # once it descends, it is over its point
    assert np.abs(path[low, :2] - centre[:2]).max() < 1.0
    assert np.linalg.norm(air.state[0, :2] - centre[:2]) < 1.0
    # it stops within Q_WP_ACCEL (100 cm/s^2, `AC_PosControl` shaping): v^2 / 2a and a margin
    assert np.linalg.norm(path[:, :2] - here[:2], axis=1).max() < 1.3 * v0**2 / 2.0 + 10.0


@settings(max_examples=30, deadline=None)
@given(st.floats(-20, 20), st.floats(-20, 20), st.floats(-12, 12), st.floats(-12, 12),
       st.floats(0, 120))
def test_hover_converges_without_exceeding_its_limits(dx, dy, vx, vy, alt):
    """The multirotor position controller (`AC_PosControl`) holds a point from any start, the
    vertical rates within Q_WP_SPEED_UP / _DN (a few % of overshoot allowed: the rate loop
    follows its limited demand through the tilt lag)."""
    homes = np.array([[0.0, 0.0, 50.0]])
    air = Airframe(homes, np.zeros(1), ModelParams.from_classes([VTOL]).array,
                   np.array([3.0]), None)
    air.flying[0] = True
    air.hover_at(0, np.array([dx, dy]), alt, 2.5, 1.5, 5.0)
    air.velocity[0] = vx, vy, 0.0
    p = air.state[0, :3].copy()
    for _ in range(3000):  # 60 s
        air.step(DT)
        p_new = air.state[0, :3].copy()
        assert p_new[2] - p[2] <= 2.5 * 1.05 * DT + 1e-9
        assert p[2] - p_new[2] <= 1.5 * 1.05 * DT + 1e-9
        p = p_new
    assert np.linalg.norm(p[:2] - [dx, dy]) < 0.05 and p[2] == pytest.approx(alt, abs=0.1)

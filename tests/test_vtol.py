"""QuadPlane VTOL flight in the simulator's truth: straight up, hover, transition, straight
down (no sockets: the autopilot and airframe of one vehicle, stepped directly)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink import codec
from companion.mavlink.frames import Frame as FirmwareFrame
from companion.model import ModelParams
from companion.terrain.mesh import Frame
from companion.vehicles import load_vehicle_classes
from simulator.mavlink.airframe import Airframe, hover_step
from simulator.mavlink.autopilot import make_autopilot
from simulator.mavlink.params import default_params

DT = 0.02
QUADPLANE = load_vehicle_classes()["quadplane-small"]


def vehicle(home=(100.0, 200.0, 0.0)):
    homes = np.array([home])
    params = ModelParams.from_classes([QUADPLANE]).array
    air = Airframe(homes, np.zeros(1), params, np.array([3.0]), None)
    pilot = make_autopilot(0, 1, air, codec.GeoFrame.from_frame(Frame()),
                           default_params(1, QUADPLANE, 1.3 * QUADPLANE.v_min),
                           homes[0], FirmwareFrame.QUADPLANE)
    return air, pilot


def command(pilot, t, command, *params):
    p = list(params) + [0.0] * (7 - len(params))
    msg = mav.MAVLink_command_long_message(1, 1, command, 0, *p)
    msg.pack(mav.MAVLink(None, srcSystem=255, srcComponent=190))
    (ack,) = [r for r in pilot.handle(msg, t) if r.get_type() == "COMMAND_ACK"]
    return ack.result


def fly(air, pilot, seconds, t0=0.0, record=None):
    t = t0
    for _ in range(round(seconds / DT)):
        ev = air.step(DT)
        t += DT
        if len(ev.route_done):
            pilot.route_done(t)
        pilot.tick(t)
        if record is not None:
            record.append(air.state[0, :3].copy())
    return t


def take_off(air, pilot, climb):
    """GUIDED, arm, NAV_TAKEOFF (``QuadPlane::do_user_takeoff``)."""
    assert command(pilot, 0.0, mav.MAV_CMD_DO_SET_MODE, 1, codec.PlaneMode.GUIDED) == 0
    assert command(pilot, 0.0, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    assert command(pilot, 0.0, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, climb) == 0


def test_vtol_take_off_climbs_straight_up_and_hovers():
    """``QuadPlane::do_user_takeoff``: GUIDED + NAV_TAKEOFF climbs vertically from the current
    altitude and then hovers; a DO_REPOSITION then flies it wing-borne (``set_guided_WP``)."""
    air, pilot = vehicle()
    take_off(air, pilot, 60.0)
    path = []
    t = fly(air, pilot, 40.0, record=path)
    path = np.array(path)
    assert np.abs(path[:, :2] - [100.0, 200.0]).max() < 1e-9  # not a metre off the column
    assert path[-1, 2] == pytest.approx(60.0, abs=0.5)
    assert pilot.mode == codec.PlaneMode.GUIDED and air.hover[0]  # hovering at the top
    climb = np.diff(path[:, 2]) / DT
    assert climb.max() <= 2.5 + 1e-6  # Q_WP_SPEED_UP
    lat, lon, alt = pilot.geo.enu_to_geodetic(100.0, 700.0, 60.0)
    msg = mav.MAVLink_command_int_message(1, 1, mav.MAV_FRAME_GLOBAL_INT,
                                          mav.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0, 0,
                                          int(lat * 1e7), int(lon * 1e7), alt)
    msg.pack(mav.MAVLink(None, srcSystem=255, srcComponent=190))
    assert pilot.handle(msg, t)[0].result == mav.MAV_RESULT_ACCEPTED
    assert not air.hover[0]
    fly(air, pilot, 10.0, t)
    assert air.state[0, 1] > 200.0 + 8 * QUADPLANE.v_min and abs(air.state[0, 0] - 100.0) < 2.0


def test_vtol_landing_stops_ahead_and_descends_vertically():
    """QLAND from forward flight stops on the rotors v²/(2 Q_TRANS_DECEL) ahead, then
    descends vertically and disarms (``QuadPlane::init_qland``)."""
    air, pilot = vehicle(home=(0.0, 0.0, 0.0))
    take_off(air, pilot, 50.0)
    t = fly(air, pilot, 30.0)
    pilot.fly_to(np.array([0.0, 1000.0, 50.0]))
    t = fly(air, pilot, 20.0, t)
    here = air.state[0, :3].copy()
    assert here[1] > 50.0 and not air.hover[0]
    v = air.state[0, 6]
    centre = here[:2] + [0.0, v * v / (2 * pilot.p("Q_TRANS_DECEL"))]
    assert command(pilot, t, mav.MAV_CMD_DO_SET_MODE, 1, codec.PlaneMode.QLAND) == 0
    path = []
    fly(air, pilot, 60.0, t, record=path)
    path = np.array(path)
    assert not air.flying[0] and not pilot.armed  # landed and disarmed
    low = path[:, 2] < 49.0  # once it descends, it is over its point
    assert np.abs(path[low, :2] - centre).max() < 1.0
    assert np.linalg.norm(air.state[0, :2] - centre) < 1.0


@settings(max_examples=60, deadline=None)
@given(st.floats(-20, 20), st.floats(-20, 20), st.floats(-12, 12), st.floats(-12, 12),
       st.floats(0, 120))
def test_hover_converges_without_exceeding_its_limits(dx, dy, vx, vy, alt):
    p = np.array([[0.0, 0.0, 50.0]])
    v = np.array([[vx, vy, 0.0]])
    xy = np.array([[dx, dy]])
    limits = np.array([[2.5, 1.5]])
    for _ in range(3000):  # 60 s
        p_new, v = hover_step(p, v, xy, np.array([alt]), limits, np.array([5.0]), DT)
        assert p_new[0, 2] - p[0, 2] <= 2.5 * DT + 1e-9
        assert p[0, 2] - p_new[0, 2] <= 1.5 * DT + 1e-9
        p = p_new
    assert np.linalg.norm(p[0, :2] - xy[0]) < 0.05 and p[0, 2] == pytest.approx(alt, abs=0.1)

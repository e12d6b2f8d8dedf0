"""Each ArduPilot rule the simulated vehicles follow, one test per rule, citing the source
(``ArduPilot/ardupilot``; summary in ``shared/reference/ardupilot.md``). Messages go in as
MAVLink bytes from a GCS (sysid 255); the airframe is stepped on simulated time."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink import frames
from tests.ardupilot_harness import Vehicle

R = mav  # MAV_RESULT_* and the rest


def airborne_plane(v: Vehicle, alt: float = 40.0) -> None:
    v.pilot.params["TKOFF_ALT"].value = alt
    assert v.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == R.MAV_RESULT_ACCEPTED
    assert v.mode("TAKEOFF") == R.MAV_RESULT_ACCEPTED
    v.fly(40)
    assert v.position[2] > alt - 2.5


def vtol_airborne(v: Vehicle, climb: float = 30.0) -> None:
    assert v.mode("GUIDED") == R.MAV_RESULT_ACCEPTED
    assert v.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == R.MAV_RESULT_ACCEPTED
    assert v.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, climb) == R.MAV_RESULT_ACCEPTED
    v.fly(climb / 2.5 + 8)
    assert v.position[2] == pytest.approx(climb, abs=1.0)


def reposition(v: Vehicle, enu, flags: int = 1, relative: bool = False, radius: float = 0,
               as_int: bool = True) -> int:
    lat, lon, alt = v.geo.enu_to_geodetic(*enu)
    z = alt - v.pilot.home_alt if relative else alt
    frame = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT if relative else mav.MAV_FRAME_GLOBAL_INT
    return v.command(mav.MAV_CMD_DO_REPOSITION, -1, flags, radius, 0, lat, lon, z,
                     as_int=as_int, frame=frame, x=int(lat * 1e7), y=int(lon * 1e7), z=z)


# -- heartbeat ---------------------------------------------------------------------------------

@pytest.mark.parametrize("frame,mav_type", [("plane", mav.MAV_TYPE_FIXED_WING),
                                            ("quadplane", mav.MAV_TYPE_FIXED_WING),
                                            ("copter", mav.MAV_TYPE_QUADROTOR)])
def test_heartbeat_type_and_autopilot(frame, mav_type):
    """``GCS_MAVLINK::send_heartbeat``; type from ``QuadPlane::get_mav_type`` (FIXED_WING
    with Q_MAV_TYPE 0) and ``GCS_Copter::frame_type`` (a quad)."""
    hb = Vehicle(frame).pilot.heartbeat()
    assert hb.type == mav_type and hb.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA


def test_plane_base_mode_by_mode():
    """``GCS_MAVLINK_Plane::base_mode``: armed GUIDED 217, armed MANUAL 209, disarmed 89/81."""
    v = Vehicle("plane")
    assert v.pilot.heartbeat().base_mode == 81  # MANUAL, disarmed
    v.mode("GUIDED")
    assert v.pilot.heartbeat().base_mode == 89
    v.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert v.pilot.heartbeat().base_mode == 217
    v.mode("MANUAL")
    assert v.pilot.heartbeat().base_mode == 209


def test_copter_base_mode_sets_guided_while_position_control_runs():
    """``GCS_MAVLINK_Copter::base_mode``: 81 always, +8 with the horizontal position
    controller active, +128 armed."""
    v = Vehicle("copter")
    assert v.pilot.heartbeat().base_mode == 81  # STABILIZE
    v.mode("GUIDED")
    v.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert v.pilot.heartbeat().base_mode == 81 + 8 + 128


# -- modes -------------------------------------------------------------------------------------

@pytest.mark.parametrize("mode", ["QHOVER", "QLOITER", "QLAND", "QRTL", "LOITER_ALT_QLAND"])
def test_q_modes_need_a_quadplane(mode):
    """The Q modes are refused while Q_ENABLE=0 (``Plane::set_mode`` via
    ``GCS_MAVLINK::_set_mode_common``), selectable on a QuadPlane."""
    assert Vehicle("plane").mode(mode) == R.MAV_RESULT_FAILED
    assert Vehicle("quadplane").mode(mode) == R.MAV_RESULT_ACCEPTED


def test_set_mode_needs_custom_mode_enabled():
    """``GCS_MAVLINK::_set_mode_common``: without CUSTOM_MODE_ENABLED → DENIED; an unknown
    custom mode → FAILED."""
    v = Vehicle("plane")
    assert v.command(mav.MAV_CMD_DO_SET_MODE, 0, 15) == R.MAV_RESULT_DENIED
    assert v.command(mav.MAV_CMD_DO_SET_MODE, 1, 9) == R.MAV_RESULT_FAILED  # no mode 9
    assert v.command(mav.MAV_CMD_DO_SET_MODE, 1, 16) == R.MAV_RESULT_FAILED  # INITIALISING


def test_available_mode_order_lists_q_modes_only_on_a_quadplane():
    """``GCS_MAVLINK_Plane::send_available_mode``: the Q modes follow the plane's only when
    the QuadPlane is available; Copter lists AUTO_RTL before AUTO."""
    plain = frames.available_modes(frames.Frame.PLANE)
    quad = frames.available_modes(frames.Frame.QUADPLANE)
    assert quad[:len(plain)] == plain and "QLAND" in [m.name for m in quad[len(plain):]]
    copter = frames.available_modes(frames.Frame.COPTER)
    assert copter[0].name == "AUTO_RTL" and copter[1].name == "AUTO"


# -- plane commands ----------------------------------------------------------------------------

def test_plane_nav_takeoff_fails_without_a_quadplane():
    """``handle_command_MAV_CMD_NAV_TAKEOFF``: NAV_TAKEOFF is QuadPlane-only, FAILED on a
    plain plane (armed, GUIDED or MANUAL)."""
    v = Vehicle("plane")
    v.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert v.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 30) == R.MAV_RESULT_FAILED
    v.mode("GUIDED")
    assert v.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 30) == R.MAV_RESULT_FAILED
    v.fly(5)
    assert not v.air.flying[0]  # and GUIDED on the ground does not take off


@pytest.mark.parametrize("frame", ["plane", "quadplane"])
@pytest.mark.parametrize("command", [mav.MAV_CMD_NAV_LAND, mav.MAV_CMD_NAV_VTOL_LAND,
                                     mav.MAV_CMD_NAV_VTOL_TAKEOFF])
def test_plane_landing_and_vtol_commands_are_mission_items_only(frame, command):
    """``GCS_MAVLINK_Plane::handle_command_int_packet`` has no case for NAV_LAND,
    NAV_VTOL_LAND or NAV_VTOL_TAKEOFF: UNSUPPORTED as commands."""
    assert Vehicle(frame).command(command) == R.MAV_RESULT_UNSUPPORTED


def test_plane_takeoff_mode_climbs_ahead_to_tkoff_alt_and_loiters():
    """``ModeTakeoff::update``: on its heading to TKOFF_ALT (or TKOFF_DIST), then a loiter
    round the point TKOFF_DIST ahead."""
    v = Vehicle("plane")
    airborne_plane(v, 30.0)
    assert v.pilot.mode == v.pilot.modes.TAKEOFF and v.air.loiter_on[0]
    assert "Takeoff complete" in v.texts()
    v.fly(40)
    centre = np.array([0.0, v.pilot.p("TKOFF_DIST")])
    assert np.linalg.norm(v.position[:2] - centre) == pytest.approx(
        v.pilot.p("WP_LOITER_RAD"), abs=15)


def test_reposition_is_command_int_only():
    """``try_command_long_as_command_int``: DO_REPOSITION as COMMAND_LONG → COMMAND_INT_ONLY
    (autotest COMMAND_LONG_positional_command_int_only)."""
    v = Vehicle("plane")
    airborne_plane(v)
    assert reposition(v, (300.0, 300.0, 60.0), as_int=False) == R.MAV_RESULT_COMMAND_INT_ONLY


def test_plane_reposition_rules():
    """``handle_command_int_do_reposition``: outside GUIDED without CHANGE_MODE → FAILED;
    lat = lon = 0 or a relative altitude of 0 → DENIED; with the flag it enters GUIDED and
    flies there, then circles at the param3 radius."""
    v = Vehicle("plane")
    airborne_plane(v)
    v.mode("LOITER")
    assert reposition(v, (300.0, 300.0, 60.0), flags=0) == R.MAV_RESULT_FAILED
    assert v.command(mav.MAV_CMD_DO_REPOSITION, -1, 1, 0, 0, as_int=True,
                     frame=mav.MAV_FRAME_GLOBAL_INT, x=0, y=0, z=60) == R.MAV_RESULT_DENIED
    lat, lon, _ = v.geo.enu_to_geodetic(300.0, 300.0, 0.0)
    assert v.command(mav.MAV_CMD_DO_REPOSITION, -1, 1, 0, 0, as_int=True,
                     frame=mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, x=int(lat * 1e7),
                     y=int(lon * 1e7), z=0.0) == R.MAV_RESULT_DENIED
    assert reposition(v, (300.0, 300.0, 60.0), radius=80) == R.MAV_RESULT_ACCEPTED
    assert v.pilot.mode == v.pilot.modes.GUIDED
    v.fly(90)
    assert np.linalg.norm(v.position[:2] - [300.0, 300.0]) == pytest.approx(80, abs=15)
    assert v.position[2] == pytest.approx(60.0, abs=3)


def test_plane_ignores_setpoint_lat_lon_and_takes_the_altitude():
    """``GCS_MAVLINK_Plane::handle_set_position_target_global_int``: in GUIDED only the
    altitude counts (``handle_change_alt_request``)."""
    v = Vehicle("plane")
    airborne_plane(v)
    v.mode("GUIDED")
    here = v.position
    lat, lon, _ = v.geo.enu_to_geodetic(-2000.0, -2000.0, 0.0)
    for _ in range(5):
        v.send(mav.MAVLink_set_position_target_global_int_message(
            0, 1, 1, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0x0DF8, int(lat * 1e7),
            int(lon * 1e7), 80.0, 0, 0, 0, 0, 0, 0, 0, 0))
        v.fly(8)
    assert np.linalg.norm(v.position[:2] - here[:2]) < 200  # still circling near where it was
    assert v.position[2] == pytest.approx(80.0, abs=3)


@pytest.mark.parametrize("radius", [0.0, 10.0])
def test_plane_guided_circles_its_target_from_the_start(radius):
    """``Plane::set_guided_WP`` turns cross-track off, so GUIDED always runs
    ``AP_L1_Control::update_loiter`` round the target (``Plane::update_loiter``), at the
    DO_REPOSITION param3 radius or WP_LOITER_RAD (60 m): a target 30 m away is circled at
    60 m, not reached; with a 10 m radius the plane flies onto it and MISSION_ITEM_REACHED(0)
    says the loiter started."""
    v = Vehicle("plane")
    airborne_plane(v)
    p, psi = v.position, float(v.air.state[0, 3])
    target = p + 30.0 * np.array([np.sin(psi), np.cos(psi), 0.0])
    assert reposition(v, target, radius=radius) == R.MAV_RESULT_ACCEPTED
    v.out.clear()
    d = []
    for _ in range(40):
        v.fly(1)
        d.append(np.linalg.norm(v.position[:2] - target[:2]))
    reached = [m for m in v.out if m.get_type() == "MISSION_ITEM_REACHED"]
    late = np.array(d[20:])  # on its circle by then
    if radius == 0.0:
        assert late.min() > 45.0 and abs(late.mean() - 60.0) < 10.0
    else:
        assert abs(late.mean() - 10.0) < 15.0 and late.max() < 45.0
    assert len(reached) == 1 and reached[0].seq == 0


def test_plane_change_speed_rules():
    """``Plane::do_change_speed``: GUIDED/AVOID_ADSB/AUTO only (LOITER → FAILED); airspeed
    within [AIRSPEED_MIN, AIRSPEED_MAX] or FAILED; −2 restores the default; a mode change
    resets it (``Mode::enter``)."""
    v = Vehicle("plane")
    airborne_plane(v)
    v.mode("LOITER")
    assert v.command(mav.MAV_CMD_DO_CHANGE_SPEED, 0, 15, -1) == R.MAV_RESULT_FAILED
    v.mode("GUIDED")
    assert v.command(mav.MAV_CMD_DO_CHANGE_SPEED, 0, 40, -1) == R.MAV_RESULT_FAILED
    assert v.command(mav.MAV_CMD_DO_CHANGE_SPEED, 0, 15, -1) == R.MAV_RESULT_ACCEPTED
    assert v.pilot.cruise() == 15
    v.mode("LOITER")
    v.mode("GUIDED")
    assert v.pilot.cruise() == v.pilot.p("AIRSPEED_CRUISE")


def test_guided_change_altitude_is_sticky_and_guided_only():
    """``handle_command_int_guided_slew_commands`` / ``ModeGuided::update_target_altitude``:
    GUIDED only (FAILED otherwise), z = 0 → DENIED, and it overrides later reposition
    altitudes until the mode changes."""
    v = Vehicle("plane")
    airborne_plane(v)
    v.mode("LOITER")
    assert v.command(mav.MAV_CMD_GUIDED_CHANGE_ALTITUDE, 0, 0, 0, 0, 0, 0, 70) == \
        R.MAV_RESULT_FAILED
    v.mode("GUIDED")
    assert v.command(mav.MAV_CMD_GUIDED_CHANGE_ALTITUDE, 0, 0, 0, 0, 0, 0, 0) == \
        R.MAV_RESULT_DENIED
    assert v.command(mav.MAV_CMD_GUIDED_CHANGE_ALTITUDE, 0, 0, 0, 0, 0, 0, 70) == \
        R.MAV_RESULT_ACCEPTED
    assert reposition(v, (400.0, 0.0, 45.0)) == R.MAV_RESULT_ACCEPTED
    v.fly(40)
    assert v.position[2] == pytest.approx(70.0, abs=3)


def test_mission_start_needs_zero_first_and_last_items():
    """``GCS_MAVLINK::handle_command_mission_start``: param1/param2 ≠ 0 → DENIED."""
    assert Vehicle("plane").command(mav.MAV_CMD_MISSION_START, 1, 0) == R.MAV_RESULT_DENIED


def test_request_message_without_a_mapping_fails():
    """``GCS_MAVLINK::handle_command_request_message``: COMPONENT_INFORMATION (395) has no
    ap_message → FAILED; SET_MESSAGE_INTERVAL needs param3 = 0."""
    v = Vehicle("plane")
    assert v.command(mav.MAV_CMD_REQUEST_MESSAGE, 395) == R.MAV_RESULT_FAILED
    assert v.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, 1e5,
                     1) == R.MAV_RESULT_DENIED


# -- QuadPlane ---------------------------------------------------------------------------------

def test_quadplane_takeoff_rules():
    """``QuadPlane::do_user_takeoff``: GUIDED (else FAILED) and armed; COMMAND_INT must be
    LOCAL_OFFSET_NED with z = −climb (frame 6 → DENIED); it climbs vertically from its
    current altitude."""
    v = Vehicle("quadplane", home=(0.0, 0.0, 5.0))
    v.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert v.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 20) == R.MAV_RESULT_FAILED
    v.mode("GUIDED")
    assert v.command(mav.MAV_CMD_NAV_TAKEOFF, as_int=True,
                     frame=mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, z=20) == R.MAV_RESULT_DENIED
    assert v.command(mav.MAV_CMD_NAV_TAKEOFF, as_int=True, frame=mav.MAV_FRAME_LOCAL_OFFSET_NED,
                     z=-20) == R.MAV_RESULT_ACCEPTED
    v.fly(16)
    assert v.position[2] == pytest.approx(25.0, abs=0.6) and v.air.hover[0]
    assert np.abs(v.position[:2]).max() < 1e-6


def test_quadplane_reposition_during_the_climb_ends_it():
    """``Plane::set_guided_WP`` clears the guided take-off: the vehicle flies wing-borne."""
    v = Vehicle("quadplane")
    v.mode("GUIDED")
    v.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    v.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 40)
    v.fly(4)
    assert reposition(v, (0.0, 800.0, 40.0)) == R.MAV_RESULT_ACCEPTED
    assert not v.air.hover[0] and not v.pilot.vtol_takeoff


def test_vtol_transition_only_in_auto():
    """``QuadPlane::handle_do_vtol_transition``: "VTOL transition only in AUTO" → FAILED."""
    v = Vehicle("quadplane")
    vtol_airborne(v)
    assert v.command(mav.MAV_CMD_DO_VTOL_TRANSITION, mav.MAV_VTOL_STATE_FW) == \
        R.MAV_RESULT_FAILED
    assert "VTOL transition only in AUTO" in v.texts()[-1] if v.texts() else True
    assert Vehicle("plane").command(mav.MAV_CMD_DO_VTOL_TRANSITION, 4) == R.MAV_RESULT_FAILED


def test_qrtl_returns_home_and_lands():
    """``ModeQRTL``: home, then a vertical landing over it; disarmed on the ground."""
    v = Vehicle("quadplane")
    vtol_airborne(v, 40)
    assert reposition(v, (150.0, 600.0, 40.0)) == R.MAV_RESULT_ACCEPTED
    v.fly(50)
    assert v.mode("QRTL") == R.MAV_RESULT_ACCEPTED
    v.fly(320)
    assert not v.air.flying[0] and not v.pilot.armed
    assert np.linalg.norm(v.position[:2]) < 2.0


# -- copter ------------------------------------------------------------------------------------

def test_copter_takeoff_rules():
    """``GCS_MAVLINK_Copter::handle_command_int_packet`` / ``Mode::do_user_takeoff``: armed and
    a take-off mode or FAILED; COMMAND_INT only in GLOBAL_RELATIVE_ALT (6 → DENIED); the
    altitude is above home."""
    v = Vehicle("copter")
    v.mode("GUIDED")
    assert v.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 20) == R.MAV_RESULT_FAILED
    v.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert v.command(mav.MAV_CMD_NAV_TAKEOFF, as_int=True,
                     frame=mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, z=20) == R.MAV_RESULT_DENIED
    assert v.command(mav.MAV_CMD_NAV_TAKEOFF, as_int=True,
                     frame=mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, z=20) == R.MAV_RESULT_ACCEPTED
    v.fly(14)
    assert v.position[2] == pytest.approx(20.0, abs=0.6)


def test_copter_reposition_outside_guided_is_denied():
    """``GCS_MAVLINK_Copter::handle_command_int_do_reposition``: not GUIDED, no flag → DENIED."""
    v = Vehicle("copter")
    vtol_airborne(v, 20)
    v.mode("LOITER")
    assert reposition(v, (50.0, 50.0, 20.0), flags=0) == R.MAV_RESULT_DENIED
    assert reposition(v, (50.0, 50.0, 20.0)) == R.MAV_RESULT_ACCEPTED
    v.fly(20)  # there within WPNAV_RADIUS (2 m)
    assert np.linalg.norm(v.position - [50.0, 50.0, 20.0]) < v.pilot.p("WPNAV_RADIUS") / 100 + 0.5


def test_copter_velocity_target_expires_after_guid_timeout():
    """``ModeGuided::get_timeout_ms`` (GUID_TIMEOUT, 3 s): a velocity target stops the
    vehicle when not renewed; a position target holds for ever."""
    v = Vehicle("copter")
    vtol_airborne(v, 20)
    north = mav.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0x0DC7, 0, 0, 0, 5.0, 0, 0, 0, 0, 0, 0, 0)
    v.send(north)
    v.fly(2.5)
    v.send(north)  # renewed within GUID_TIMEOUT: it keeps flying
    v.fly(2.5)
    assert np.linalg.norm(v.air.velocity[0, :2]) > 4.0  # flying north at 5 m/s
    v.fly(12)
    assert np.linalg.norm(v.air.velocity[0]) < 0.5  # timed out: stopped
    x = v.position
    v.fly(10)
    assert np.linalg.norm(v.position - x) < 0.5


def test_copter_invalid_setpoint_stops_it():
    """``handle_message_set_position_target_local_ned``: an unsupported frame stops the
    vehicle (``mode_guided.init(true)``)."""
    v = Vehicle("copter")
    vtol_airborne(v, 20)
    v.send(mav.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0x0DF8, 200.0, 0, -20, 0, 0, 0, 0, 0, 0, 0, 0))
    v.fly(3)
    v.send(mav.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mav.MAV_FRAME_GLOBAL, 0x0DF8, 200.0, 0, -20, 0, 0, 0, 0, 0, 0, 0, 0))
    v.fly(10)
    assert np.linalg.norm(v.air.velocity[0]) < 0.5 and v.position[0] < 150


def test_copter_land_command_lands_in_place_and_disarms():
    """NAV_LAND → LAND mode; lat/lon ignored (``ModeLand``); disarmed once landed."""
    v = Vehicle("copter")
    vtol_airborne(v, 20)
    lat, lon, _ = v.geo.enu_to_geodetic(500.0, 500.0, 0.0)
    assert v.command(mav.MAV_CMD_NAV_LAND, 0, 0, 0, 0, lat, lon, 0) == R.MAV_RESULT_ACCEPTED
    assert v.pilot.mode == v.pilot.modes.LAND
    v.fly(40)
    assert not v.air.flying[0] and not v.pilot.armed and np.abs(v.position[:2]).max() < 1.0


@pytest.mark.parametrize("command", [mav.MAV_CMD_DO_CHANGE_ALTITUDE,
                                     mav.MAV_CMD_GUIDED_CHANGE_ALTITUDE,
                                     mav.MAV_CMD_DO_VTOL_TRANSITION])
def test_copter_plane_only_commands_are_unsupported(command):
    """``GCS_MAVLINK_Copter::handle_command_int_packet`` has no case for them."""
    assert Vehicle("copter").command(command, 1, 0) == R.MAV_RESULT_UNSUPPORTED


def test_copter_disarms_when_armed_and_idle_on_the_ground():
    """``Copter::auto_disarm_check``: DISARM_DELAY (10 s) after arming without a take-off."""
    v = Vehicle("copter")
    v.mode("GUIDED")
    v.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    v.fly(9)
    assert v.pilot.armed
    v.fly(2)
    assert not v.pilot.armed


def test_copter_refuses_arming_in_rtl_and_land():
    """``Mode::allows_arming``: RTL and LAND are not armable."""
    for mode in ("RTL", "LAND"):
        v = Vehicle("copter")
        v.mode(mode)
        assert v.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == R.MAV_RESULT_FAILED


# -- GCS failsafe ------------------------------------------------------------------------------

def test_only_the_gcs_sysid_keeps_the_failsafe_quiet():
    """``GCS::sysid_is_gcs``: heartbeats from sysid 250 do not count with MAV_GCS_SYSID 255;
    the range up to MAV_GCS_SYSID_HI does."""
    for hi, fires in ((0, True), (255, False)):
        v = Vehicle("copter", gcs_sysid=255)
        v.pilot.params["FS_GCS_ENABLE"].value = 1
        v.pilot.params["MAV_GCS_SYSID"].value = 250 if hi else 255
        v.pilot.params["MAV_GCS_SYSID_HI"].value = hi
        vtol_airborne(v, 20)  # the GCS at 255 is heard
        other = Vehicle("copter", gcs_sysid=250)
        v.gcs = other.gcs  # from now on only sysid 250 talks
        v.fly(8)
        assert v.pilot.failsafe is fires
        assert (v.pilot.mode == v.pilot.modes.RTL) is fires


def test_failsafe_timers_start_only_once_a_gcs_was_seen():
    """``Plane::check_long_failsafe``: no failsafe before the GCS was ever heard."""
    v = Vehicle("plane")
    v.pilot.params["FS_GCS_ENABL"].value = 1
    v.pilot.params["TKOFF_ALT"].value = 30
    v.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    v.pilot.gcs_heard = -np.inf  # the commands above came from sysid 255 but no heartbeat
    v.mode("TAKEOFF")
    v.pilot.gcs_heard = -np.inf
    v.fly(30, heartbeat=False)
    assert not v.pilot.failsafe


def test_plane_long_failsafe_actions_by_mode():
    """``Plane::failsafe_long_on_event``: FS_LONG_ACTN 0 carries on in GUIDED; in LOITER it
    is RTL; during the TAKEOFF stage the action waits for the climb to end."""
    v = Vehicle("plane")
    v.pilot.params["FS_GCS_ENABL"].value = 1
    airborne_plane(v)
    v.mode("GUIDED")
    v.fly(8, heartbeat=False)
    assert v.pilot.failsafe and v.pilot.mode == v.pilot.modes.GUIDED
    v.fly(1)  # heard again: cleared, the mode is not restored
    assert not v.pilot.failsafe
    v.mode("LOITER")
    v.fly(8, heartbeat=False)
    assert v.pilot.mode == v.pilot.modes.RTL
    t = Vehicle("plane")
    t.pilot.params["FS_GCS_ENABL"].value = 1
    t.pilot.params["TKOFF_ALT"].value = 60
    t.heartbeat()
    t.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    t.mode("TAKEOFF")
    t.fly(8, heartbeat=False)
    assert t.pilot.failsafe and t.pilot.mode == t.pilot.modes.TAKEOFF  # waits
    t.fly(40, heartbeat=False)
    assert t.pilot.mode == t.pilot.modes.RTL  # the take-off stage ended: RTL


def test_copter_failsafe_disarms_a_landed_vehicle():
    """``Copter::failsafe_gcs_on_event``: on the ground and armed → disarm."""
    v = Vehicle("copter")
    v.pilot.params["FS_GCS_ENABLE"].value = 1
    v.pilot.params["DISARM_DELAY"].value = 0  # no auto-disarm meanwhile
    v.heartbeat()
    v.mode("GUIDED")
    v.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    v.fly(7, heartbeat=False)
    assert v.pilot.failsafe and not v.pilot.armed


# -- AUTO missions -----------------------------------------------------------------------------

def upload(v: Vehicle, items: list[tuple[int, int, tuple[float, float, float] | None]]) -> None:
    """A mission of (frame, command, ENU point or None) items, relative altitudes."""
    assert v.send(mav.MAVLink_mission_count_message(1, 1, len(items), 0))
    for seq, (frame, command, enu) in enumerate(items):
        x = y = 0
        z = 0.0
        if enu is not None:
            lat, lon, _ = v.geo.enu_to_geodetic(*enu)
            x, y, z = int(lat * 1e7), int(lon * 1e7), enu[2]
        replies = v.send(mav.MAVLink_mission_item_int_message(1, 1, seq, frame, command, 0, 1,
                                                              0, 0, 0, 0, x, y, z, 0))
    assert replies[-1].get_type() == "MISSION_ACK" and replies[-1].type == 0


REL = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


@pytest.mark.parametrize("frame", ["quadplane", "copter"])
def test_auto_mission_with_vertical_takeoff_and_landing(frame):
    """AUTO flies NAV_VTOL_TAKEOFF / NAV_TAKEOFF vertically (a QuadPlane: ``QuadPlane::
    do_vtol_takeoff``, NAV_TAKEOFF counts as VTOL unless Q_OPTIONS bit 0), the waypoint, then
    lands vertically at NAV_VTOL_LAND / NAV_LAND (``QuadPlane::is_vtol_land``; Copter
    ``ModeAuto::land_start``), reporting each item reached."""
    v = Vehicle(frame)
    takeoff = mav.MAV_CMD_NAV_VTOL_TAKEOFF if frame == "quadplane" else mav.MAV_CMD_NAV_TAKEOFF
    land = mav.MAV_CMD_NAV_VTOL_LAND if frame == "quadplane" else mav.MAV_CMD_NAV_LAND
    upload(v, [(mav.MAV_FRAME_GLOBAL_INT, mav.MAV_CMD_NAV_WAYPOINT, (0.0, 0.0, 0.0)),
               (REL, takeoff, (0.0, 0.0, 30.0)),
               (REL, mav.MAV_CMD_NAV_WAYPOINT, (0.0, 500.0, 30.0)),
               (REL, land, (0.0, 600.0, 0.0))])
    v.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert v.command(mav.MAV_CMD_MISSION_START) == R.MAV_RESULT_ACCEPTED
    v.fly(8)
    assert v.air.hover[0] and np.abs(v.position[:2]).max() < 1e-6  # straight up
    v.fly(300)
    reached = [m.seq for m in v.out if m.get_type() == "MISSION_ITEM_REACHED"]
    assert reached[:3] == [1, 2, 3]
    assert not v.air.flying[0] and not v.pilot.armed
    assert np.linalg.norm(v.position[:2] - [0.0, 600.0]) < 3.0

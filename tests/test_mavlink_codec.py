"""MAVLink <-> domain translation: geodesy, frames, telemetry, setpoint and mission decoding.

Both halves: the companion's (``companion.mavlink.codec``) and the vehicle's
(``simulator.mavlink.downlink`` / ``uplink``); round trips go through bytes between them.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.mavlink import codec, geo
from companion.mavlink.codec import PlaneMode, mavlink2
from companion.model import GAMMA, PHI, PSI, V, X, Y, Z
from companion.terrain.mesh import Frame
from simulator.mavlink import downlink, uplink
from simulator.mavlink.uplink import MissionItem

m2 = mavlink2
GF = geo.GeoFrame(40.7475, -73.9885, 10.0)
HOME_ALT = 12.0  # [m AMSL]
NAN = float("nan")

finite = st.floats(-1e4, 1e4, allow_nan=False)
angles = st.floats(-20.0, 20.0, allow_nan=False)


def tx():
    return m2.MAVLink(None, srcSystem=7, srcComponent=1)


def roundtrip(msg):
    """Pack with sysid 7 / compid 1, parse with a second parser; the one decoded message."""
    data = msg.pack(tx())
    assert isinstance(data, bytes | bytearray) and data[0] == 0xFD  # MAVLink 2 framing
    out = codec.parse_frames(m2.MAVLink(None, srcSystem=255, srcComponent=190), data)
    assert len(out) == 1
    got = out[0]
    assert got.get_type() == msg.get_type()
    assert (got.get_srcSystem(), got.get_srcComponent()) == (7, 1)
    return got


def state_row(x=0.0, y=0.0, z=0.0, psi=0.0, gamma=0.0, phi=0.0, v=15.0):
    s = np.zeros(7)
    s[[X, Y, Z, PSI, GAMMA, PHI, V]] = [x, y, z, psi, gamma, phi, v]
    return s


# --- geodesy and frames ----------------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(st.floats(-10_000, 10_000), st.floats(-10_000, 10_000), st.floats(0.0, 500.0))
def test_geodesy_round_trip_below_1mm(x, y, z):
    if math.hypot(x, y) > 10_000:
        x, y = x / 2, y / 2
    lat, lon, alt = GF.enu_to_geodetic(x, y, z)
    back = GF.geodetic_to_enu(lat, lon, alt)
    assert np.linalg.norm(np.subtract(back, (x, y, z))) < 1e-3


def test_geodesy_vectorised_and_scalar():
    x = np.array([0.0, 100.0, -2500.0])
    y = np.array([0.0, 3000.0, 40.0])
    z = np.array([0.0, 50.0, 120.0])
    lat, lon, alt = GF.enu_to_geodetic(x, y, z)
    assert lat.shape == (3,)
    assert (lat[0], lon[0], alt[0]) == pytest.approx((40.7475, -73.9885, 10.0))
    assert np.allclose(np.array(GF.geodetic_to_enu(lat, lon, alt)), [x, y, z], atol=1e-6)
    assert isinstance(GF.enu_to_geodetic(1.0, 2.0, 3.0)[0], float)
    # 111,195 m north ~ +1 degree of latitude here; east moves longitude only
    lat1, lon1, _ = GF.enu_to_geodetic(0.0, 111_195.0, 0.0)
    assert lat1 == pytest.approx(40.7475 + 1.0, abs=0.01) and lon1 == pytest.approx(-73.9885)
    lat2, lon2, _ = GF.enu_to_geodetic(1000.0, 0.0, 0.0)
    assert lon2 > -73.9885 and lat2 == pytest.approx(40.7475, abs=1e-4)


def test_geoframe_from_mesh_frame():
    assert geo.GeoFrame.from_frame(Frame()) == geo.GeoFrame(40.7475, -73.9885, 0.0)
    known = Frame("+proj=tmerc", lon0=-74.0, lat0=40.7)
    assert geo.GeoFrame.from_frame(known, alt0=5.0) == geo.GeoFrame(40.7, -74.0, 5.0)
    assert geo.GeoFrame.from_frame(Frame(lon0=-74.0), default_lat=1.0, default_lon=2.0) == \
        geo.GeoFrame(1.0, 2.0, 0.0)
    with pytest.raises(ValueError):
        geo.GeoFrame(95.0, 0.0)


@given(st.lists(finite, min_size=3, max_size=3))
def test_enu_ned_involution(v):
    v = np.array(v)
    ned = geo.enu_to_ned(v)
    assert ned.tolist() == [v[1], v[0], -v[2]]
    assert np.array_equal(geo.ned_to_enu(ned), v)
    assert np.array_equal(geo.enu_to_ned(geo.enu_to_ned(v)), v)
    batch = np.tile(v, (4, 2, 1))
    assert np.array_equal(geo.ned_to_enu(geo.enu_to_ned(batch)), batch)


@given(angles)
def test_heading_yaw_wrap(psi):
    yaw = geo.heading_to_yaw(psi)
    assert -math.pi <= yaw < math.pi
    assert math.cos(yaw) == pytest.approx(math.cos(psi), abs=1e-9)
    assert math.sin(yaw) == pytest.approx(math.sin(psi), abs=1e-9)
    cdeg = geo.heading_to_cdeg(psi)
    assert 0 <= cdeg <= 35999
    back = math.radians(cdeg / 100.0)  # as a ground station reads GLOBAL_POSITION_INT.hdg
    assert abs(geo.wrap_pi(back - psi)) <= math.radians(0.005) + 1e-12


def test_heading_known_values():
    assert geo.heading_to_cdeg(math.pi / 2) == 9000  # east
    assert geo.heading_to_cdeg(-math.pi / 2) == 27000  # west
    assert geo.heading_to_cdeg(math.radians(359.999)) == 0
    assert geo.heading_to_cdeg(NAN) == 65535
    assert geo.heading_to_yaw(math.pi) == pytest.approx(-math.pi)
    # naive (a + pi) % 2pi - pi returns +pi here (float % rounds up to 2 pi)
    assert geo.heading_to_yaw(math.nextafter(-math.pi, -4.0)) == -math.pi


def test_body_rotation_by_heading():
    # heading east: forward -> east, right -> south
    assert np.allclose(geo.body_to_enu([1, 0, 0], math.pi / 2), [1, 0, 0], atol=1e-12)
    assert np.allclose(geo.body_to_enu([0, 1, 2], math.pi / 2), [0, -1, -2], atol=1e-12)


# --- telemetry builders ----------------------------------------------------------------------


def test_heartbeat_bits():
    hb = roundtrip(downlink.heartbeat(PlaneMode.GUIDED, True, True, m2.MAV_STATE_ACTIVE))
    assert (hb.type, hb.autopilot) == (m2.MAV_TYPE_FIXED_WING, m2.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert hb.custom_mode == 15 and hb.system_status == 4 and hb.mavlink_version == 3
    assert hb.base_mode == 1 | 16 | 64 | 8 | 128
    idle = roundtrip(downlink.heartbeat(PlaneMode.MANUAL, False, False, m2.MAV_STATE_STANDBY))
    assert idle.base_mode == 1 | 16 | 64 and idle.custom_mode == 0
    assert not idle.base_mode & m2.MAV_MODE_FLAG_SAFETY_ARMED
    assert roundtrip(downlink.heartbeat(4, False, False, 3, fixed_wing=False)).type == \
        m2.MAV_TYPE_QUADROTOR


def test_global_position_int_fields():
    s = state_row(x=0.0, y=111_195.0, z=100.0, psi=math.pi / 2)
    msg = roundtrip(downlink.global_position_int(s, [3.0, 4.0, 1.5], GF, HOME_ALT, 1234))
    assert msg.time_boot_ms == 1234
    assert msg.lat / 1e7 == pytest.approx(40.7475 + 1.0, abs=0.01)
    assert msg.lon / 1e7 == pytest.approx(-73.9885, abs=1e-6)
    alt = GF.enu_to_geodetic(0.0, 111_195.0, 100.0)[2]
    assert msg.alt == round(alt * 1000)
    assert msg.relative_alt == round((alt - HOME_ALT) * 1000)
    assert (msg.vx, msg.vy, msg.vz) == (400, 300, -150)  # NED cm/s
    assert msg.hdg == 9000


def test_global_position_int_origin_and_saturation():
    msg = roundtrip(downlink.global_position_int(state_row(z=0.0), [500.0, 0, 0], GF, 10.0, 0))
    assert (msg.lat, msg.lon) == (407475000, -739885000)
    assert msg.alt == 10_000 and msg.relative_alt == 0
    assert msg.vy == 32767  # int16 saturated, not wrapped


def test_local_position_ned():
    msg = roundtrip(downlink.local_position_ned(state_row(1.0, 2.0, 30.0), [4.0, 5.0, -1.0], 99))
    assert (msg.x, msg.y, msg.z) == pytest.approx((2.0, 1.0, -30.0))
    assert (msg.vx, msg.vy, msg.vz) == pytest.approx((5.0, 4.0, 1.0))
    assert msg.time_boot_ms == 99


def test_attitude():
    s = state_row(psi=3 * math.pi / 2, gamma=0.1, phi=-0.3)
    msg = roundtrip(downlink.attitude(s, [0.01, 0.02, 0.2], 5))
    assert (msg.roll, msg.pitch) == pytest.approx((-0.3, 0.1))
    assert msg.yaw == pytest.approx(-math.pi / 2, abs=1e-6)
    assert (msg.rollspeed, msg.pitchspeed, msg.yawspeed) == pytest.approx((0.01, 0.02, 0.2))
    assert roundtrip(downlink.attitude(s)).yawspeed == 0.0


def test_vfr_hud():
    msg = roundtrip(downlink.vfr_hud(state_row(psi=-math.pi / 2, v=18.0), [3.0, 4.0, -2.0],
                                     150.0, 123.4))
    assert msg.airspeed == pytest.approx(18.0) and msg.groundspeed == pytest.approx(5.0)
    assert msg.heading == 270 and msg.throttle == 100
    assert msg.alt == pytest.approx(123.4) and msg.climb == pytest.approx(-2.0)


def test_gps_raw_int():
    s = state_row(x=500.0, y=-200.0, z=40.0, psi=0.0)
    msg = roundtrip(downlink.gps_raw_int(s, [10.0, 0.0, 0.0], GF, 1_000_000))
    lat, lon, alt = GF.enu_to_geodetic(500.0, -200.0, 40.0)
    assert (msg.lat, msg.lon, msg.alt) == (round(lat * 1e7), round(lon * 1e7), round(alt * 1e3))
    assert (msg.fix_type, msg.satellites_visible, msg.eph, msg.epv) == (3, 12, 100, 100)
    assert msg.vel == 1000 and msg.cog == 9000  # course from the velocity (east)
    assert roundtrip(downlink.gps_raw_int(s, [0, 0, 0], GF, 0)).cog == 0  # heading when still


def test_sys_status_sensors():
    msg = roundtrip(downlink.sys_status(87.0, 12_600))
    want = 1 | 2 | 4 | 8 | 32
    for mask in (msg.onboard_control_sensors_present, msg.onboard_control_sensors_enabled,
                 msg.onboard_control_sensors_health):
        assert mask & want == want
    assert msg.onboard_control_sensors_health & m2.MAV_SYS_STATUS_PREARM_CHECK
    assert (msg.battery_remaining, msg.voltage_battery, msg.current_battery) == (87, 12600, -1)
    bad = roundtrip(downlink.sys_status(-5, NAN, prearm_ok=False))
    assert (bad.battery_remaining, bad.voltage_battery) == (-1, 65535)
    assert not bad.onboard_control_sensors_health & m2.MAV_SYS_STATUS_PREARM_CHECK


def test_extended_sys_state_and_battery():
    ess = roundtrip(downlink.extended_sys_state(m2.MAV_LANDED_STATE_IN_AIR))
    assert (ess.landed_state, ess.vtol_state) == (2, 0)
    bat = roundtrip(downlink.battery_status(15.0, 12_100, current_ca=850, consumed_mah=1200))
    assert bat.voltages[0] == 12100 and all(v == 65535 for v in bat.voltages[1:])
    assert (bat.battery_remaining, bat.current_battery, bat.current_consumed) == (15, 850, 1200)
    assert bat.charge_state == m2.MAV_BATTERY_CHARGE_STATE_LOW
    assert roundtrip(downlink.battery_status(50, 12_000)).charge_state == \
        m2.MAV_BATTERY_CHARGE_STATE_OK


def test_home_position():
    """GCS_Common.cpp ``send_home_position``: x/y/z = home from the EKF origin (NED), q NaN,
    NaN position without an origin; ``send_gps_global_origin`` for the origin itself."""
    msg = roundtrip(downlink.home_position(GF, [100.0, -50.0, 2.0], [10.0, 20.0, 0.0], 123456))
    lat, lon, alt = GF.enu_to_geodetic(100.0, -50.0, 2.0)
    assert (msg.latitude, msg.longitude, msg.altitude) == (round(lat * 1e7), round(lon * 1e7),
                                                           round(alt * 1e3))
    assert (msg.x, msg.y, msg.z) == pytest.approx((-70.0, 90.0, -2.0))
    assert all(math.isnan(q) for q in msg.q) and msg.time_usec == 123456
    no_origin = roundtrip(downlink.home_position(GF, [1.0, 2.0, 3.0], None))
    assert all(math.isnan(v) for v in (no_origin.x, no_origin.y, no_origin.z))
    origin = roundtrip(downlink.gps_global_origin(GF, [10.0, 20.0, 0.0], 5))
    olat, olon, oalt = GF.enu_to_geodetic(10.0, 20.0, 0.0)
    assert (origin.latitude, origin.longitude, origin.altitude, origin.time_usec) == \
        (round(olat * 1e7), round(olon * 1e7), round(oalt * 1e3), 5)


def test_autopilot_version():
    """``GCS_MAVLINK::send_autopilot_version``: the frame's capabilities as given, the version
    word, an 8-character hash, uid 0 and the board serial in uid2."""
    from companion.mavlink import frames

    plane = roundtrip(downlink.autopilot_version(frames.capabilities(frames.Frame.PLANE), b"A1"))
    copter = roundtrip(downlink.autopilot_version(frames.capabilities(frames.Frame.COPTER), b"B2"))
    assert (plane.capabilities, copter.capabilities) == (62319, 64495)
    assert plane.capabilities & 32  # FTP
    assert not plane.capabilities & m2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    major, minor, patch = downlink.FIRMWARE_VERSION
    assert plane.flight_sw_version == (major << 24) | (minor << 16) | (patch << 8) | 255
    assert plane.uid == 0 and bytes(plane.uid2) == b"A1" + bytes(16)
    assert len(bytes(plane.flight_custom_version)) == 8


def test_mission_item_to_int():
    """``AP_Mission::convert_MISSION_ITEM_to_MISSION_ITEM_INT``: x/y [deg] -> degE7 through a
    float32 product, unscaled for the non-location commands, bad lat/lon refused."""
    item = m2.MAVLink_mission_item_message(1, 1, 2, 3, 16, 0, 1, 1.0, 2.0, 3.0, 4.0,
                                           -35.363262, 149.165237, 40.0, 0)
    got = uplink.mission_item_to_int(item)
    assert got.get_type() == "MISSION_ITEM_INT"
    assert (got.seq, got.frame, got.command, got.z, got.param4) == (2, 3, 16, 40.0, 4.0)
    assert got.x == int(np.float32(np.float32(-35.363262) * np.float32(1e7)))
    assert abs(got.y - 1491652370) < 64
    cam = m2.MAVLink_mission_item_message(1, 1, 0, 2, m2.MAV_CMD_DO_DIGICAM_CONTROL, 0, 1,
                                          0, 0, 0, 0, 1.0, 7.0, 0.0, 0)
    assert (uplink.mission_item_to_int(cam).x, uplink.mission_item_to_int(cam).y) == (1, 7)
    for x, y, result in ((91.0, 0.0, m2.MAV_MISSION_INVALID_PARAM5_X),
                         (NAN, 0.0, m2.MAV_MISSION_INVALID_PARAM5_X),
                         (0.0, -180.5, m2.MAV_MISSION_INVALID_PARAM6_Y)):
        bad = m2.MAVLink_mission_item_message(1, 1, 0, 3, 16, 0, 1, 0, 0, 0, 0, x, y, 10.0, 0)
        assert uplink.mission_item_to_int(bad) == result


def test_small_messages():
    ack = roundtrip(downlink.command_ack(400, m2.MAV_RESULT_ACCEPTED, 255, 190))
    assert (ack.command, ack.result, ack.target_system, ack.target_component) == (400, 0, 255, 190)
    txt = roundtrip(downlink.statustext(m2.MAV_SEVERITY_INFO, "Arm: ok " + "x" * 80))
    assert txt.severity == 6 and txt.text.startswith("Arm: ok") and len(txt.text) == 50
    mc = roundtrip(downlink.mission_current(3, 5))
    assert (mc.seq, mc.total) == (3, 5)
    assert roundtrip(downlink.mission_item_reached(4)).seq == 4
    pv = roundtrip(downlink.param_value("SYSID_THISMAV", 7, m2.MAV_PARAM_TYPE_INT32, 40, 3))
    assert (pv.param_id, pv.param_value, pv.param_type, pv.param_count, pv.param_index) == \
        ("SYSID_THISMAV", 7.0, 6, 40, 3)
    st_ = roundtrip(downlink.system_time(1_700_000_000_000_000, 4321))
    assert (st_.time_unix_usec, st_.time_boot_ms) == (1_700_000_000_000_000, 4321)


def test_timesync_reply():
    req = m2.MAVLink_timesync_message(0, 123_456_789)
    reply = roundtrip(downlink.timesync_reply(req, 987_654_321))
    assert (reply.tc1, reply.ts1) == (987_654_321, 123_456_789)
    assert downlink.timesync_reply(m2.MAVLink_timesync_message(5, 6), 7) is None


# --- parsing robustness ----------------------------------------------------------------------


def test_parse_frames_rejects_every_single_bit_error():
    data = downlink.heartbeat(PlaneMode.AUTO, True, False, 4).pack(tx())
    for i in range(len(data)):
        for bit in range(8):
            bad = bytearray(data)
            bad[i] ^= 1 << bit
            for robust in (False, True):
                rx = m2.MAVLink(None, srcSystem=255, srcComponent=190)
                rx.robust_parsing = robust
                out = codec.parse_frames(rx, bytes(bad))
                assert all(m.get_type() != "HEARTBEAT" for m in out), (i, bit)
                assert all(m.get_type() != "BAD_DATA" for m in out)


def test_parse_frames_skips_garbage_and_splits_stream():
    mav = tx()
    a = downlink.statustext(4, "one").pack(mav)
    b = downlink.mission_item_reached(2).pack(mav)
    rx = m2.MAVLink(None, srcSystem=255, srcComponent=190)
    out = codec.parse_frames(rx, b"\x00\x13junk" + a + b[:5])
    assert [m.get_type() for m in out] == ["STATUSTEXT"]
    out = codec.parse_frames(rx, b[5:])  # the rest of the split frame arrives later
    assert [m.get_type() for m in out] == ["MISSION_ITEM_REACHED"]
    assert codec.parse_frames(rx, b"") == []


# --- modes and streams -----------------------------------------------------------------------


def test_mode_from_set_mode():
    assert uplink.mode_from_set_mode(1, 15) is PlaneMode.GUIDED
    assert uplink.mode_from_set_mode(1 | 128, 10.0) is PlaneMode.AUTO  # COMMAND_LONG floats
    assert uplink.mode_from_set_mode(0, 15) is None  # CUSTOM_MODE_ENABLED missing
    assert uplink.mode_from_set_mode(1, 9) is None  # not a plane mode (ArduPlane/mode.h)
    assert uplink.mode_from_set_mode(1, 9, codec.CopterMode) is codec.CopterMode.LAND
    assert uplink.mode_from_set_mode(1, 15.5) is None
    assert uplink.mode_from_set_mode(1, NAN) is None
    # every ArduPlane mode number (ArduPlane/mode.h Mode::Number): 9 is unused
    assert [int(m) for m in PlaneMode] == [*range(0, 9), *range(10, 27)]


def test_streams_and_rates():
    s = downlink.STREAM_MESSAGES
    assert set(s[2]) >= {"SYS_STATUS", "GPS_RAW_INT", "MISSION_CURRENT", "EXTENDED_SYS_STATE"}
    assert set(s[6]) == {"GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"}
    assert s[10] == ("ATTITUDE",) and s[11] == ("VFR_HUD",)
    assert set(s[12]) == {"SYSTEM_TIME", "BATTERY_STATUS"}
    assert set(s[0]) == {n for k, names in s.items() if k != 0 for n in names}
    r = downlink.DEFAULT_RATES_HZ
    assert r["GLOBAL_POSITION_INT"] == r["ATTITUDE"] == r["VFR_HUD"] == 4
    assert r["SYS_STATUS"] == r["GPS_RAW_INT"] == 2
    assert r["HEARTBEAT"] == r["EXTENDED_SYS_STATE"] == r["SYSTEM_TIME"] == 1
    assert set(r) - {"HEARTBEAT"} == set(s[0])


# --- setpoints -------------------------------------------------------------------------------


def local_sp(mask, frame=m2.MAV_FRAME_LOCAL_NED, pos=(0, 0, 0), vel=(0, 0, 0), yaw=0.0):
    return m2.MAVLink_set_position_target_local_ned_message(
        0, 7, 1, frame, mask, *pos, *vel, 0.0, 0.0, 0.0, yaw, 0.0)


def global_sp(mask, frame, lat=40.75, lon=-73.99, alt=50.0, vel=(0, 0, 0), yaw=0.0):
    return m2.MAVLink_set_position_target_global_int_message(
        0, 7, 1, frame, mask, round(lat * 1e7), round(lon * 1e7), alt, *vel, 0.0, 0.0, 0.0,
        yaw, 0.0)


HERE = np.array([100.0, 200.0, 50.0])
POS_ONLY, VEL_ONLY, POS_VEL = 0x0DF8, 0x0DC7, 0x0DC0


def test_local_position_only():
    t = uplink.decode_position_target_local(local_sp(POS_ONLY, pos=(10, 20, -30)), HERE, 0.0)
    assert np.allclose(t.position_enu, [20, 10, 30]) and t.velocity_enu is None and t.yaw is None
    t = uplink.decode_position_target_local(local_sp(0x09F8, pos=(1, 2, -3), yaw=1.0), HERE, 0.0)
    assert t.yaw == pytest.approx(1.0)


def test_local_velocity_only_and_pos_vel():
    t = uplink.decode_position_target_local(local_sp(VEL_ONLY, vel=(5, -2, 1)), HERE, 0.0)
    assert t.position_enu is None and np.allclose(t.velocity_enu, [-2, 5, -1])
    t = uplink.decode_position_target_local(
        local_sp(POS_VEL, pos=(1, 2, -3), vel=(4, 5, 6)), HERE, 0.0)
    assert np.allclose(t.position_enu, [2, 1, 3]) and np.allclose(t.velocity_enu, [5, 4, -6])


def test_local_offset_relative_to_current():
    t = uplink.decode_position_target_local(
        local_sp(POS_VEL, m2.MAV_FRAME_LOCAL_OFFSET_NED, (10, 0, -5), (1, 0, 0)), HERE, 1.0)
    assert np.allclose(t.position_enu, HERE + [0, 10, 5])
    assert np.allclose(t.velocity_enu, [0, 1, 0])  # not rotated by the heading


@pytest.mark.parametrize("frame", [m2.MAV_FRAME_BODY_NED, m2.MAV_FRAME_BODY_OFFSET_NED])
def test_body_frames_rotated_by_heading(frame):
    heading = math.pi / 2  # east
    t = uplink.decode_position_target_local(
        local_sp(POS_VEL & ~0x400, frame, (10, 2, -5), (3, 0, 0), yaw=0.5), HERE, heading)
    assert np.allclose(t.position_enu, HERE + [10, -2, 5])
    assert np.allclose(t.velocity_enu, [3, 0, 0])
    assert t.yaw == pytest.approx(heading + 0.5)


def test_local_rejections():
    dec = uplink.decode_position_target_local
    assert dec(local_sp(POS_ONLY, pos=(NAN, 0, 0)), HERE, 0.0) is None
    assert dec(local_sp(VEL_ONLY, vel=(0, float("inf"), 0)), HERE, 0.0) is None
    assert dec(local_sp(0x09F8, yaw=NAN), HERE, 0.0) is None
    assert dec(local_sp(POS_ONLY, frame=m2.MAV_FRAME_GLOBAL_INT), HERE, 0.0) is None
    assert dec(local_sp(POS_ONLY, frame=m2.MAV_FRAME_LOCAL_ENU), HERE, 0.0) is None
    assert dec(local_sp(0x0E3F), HERE, 0.0) is None  # accel only (+ FORCE_SET)
    assert dec(local_sp(0x0C3F), HERE, 0.0) is None  # accel only
    assert dec(local_sp(0x0200), HERE, 0.0) is None  # FORCE_SET with accel used
    assert dec(local_sp(0x0FFF), HERE, 0.0) is None  # nothing usable
    # unused fields may be NaN
    t = dec(local_sp(POS_ONLY, pos=(1, 1, 1), vel=(NAN, NAN, NAN), yaw=NAN), HERE, 0.0)
    assert t is not None and t.velocity_enu is None


def test_global_altitude_frames():
    rel = uplink.decode_position_target_global(
        global_sp(POS_ONLY, m2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, alt=50.0), GF, HOME_ALT)
    amsl = uplink.decode_position_target_global(
        global_sp(POS_ONLY, m2.MAV_FRAME_GLOBAL_INT, alt=50.0), GF, HOME_ALT)
    terrain = uplink.decode_position_target_global(
        global_sp(POS_ONLY, m2.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, alt=50.0), GF, HOME_ALT)
    want = GF.geodetic_to_enu(40.75, -73.99, 50.0)
    assert np.allclose(amsl.position_enu, want, atol=1e-3)
    assert rel.position_enu[2] - amsl.position_enu[2] == pytest.approx(HOME_ALT, abs=1e-3)
    assert np.allclose(terrain.position_enu, rel.position_enu)
    assert np.allclose(rel.position_enu[:2], amsl.position_enu[:2], atol=1e-3)


def test_global_velocity_and_rejections():
    dec = uplink.decode_position_target_global
    t = dec(global_sp(VEL_ONLY, m2.MAV_FRAME_GLOBAL_INT, lat=0, lon=0, vel=(1, 2, 3)), GF, 0.0)
    assert t.position_enu is None and np.allclose(t.velocity_enu, [2, 1, -3])
    assert dec(global_sp(POS_ONLY, m2.MAV_FRAME_GLOBAL_INT, lat=95.0), GF, 0.0) is None
    assert dec(global_sp(POS_ONLY, m2.MAV_FRAME_GLOBAL_INT, lon=-181.0), GF, 0.0) is None
    assert dec(global_sp(POS_ONLY, m2.MAV_FRAME_GLOBAL_INT, alt=NAN), GF, 0.0) is None
    assert dec(global_sp(POS_ONLY, m2.MAV_FRAME_LOCAL_NED), GF, 0.0) is None
    assert dec(global_sp(0x0DFF, m2.MAV_FRAME_GLOBAL_INT), GF, 0.0) is None


def reposition(lat, lon, alt, frame=m2.MAV_FRAME_GLOBAL_INT, speed=-1.0, flags=1.0, yaw=NAN,
               command=m2.MAV_CMD_DO_REPOSITION):
    return m2.MAVLink_command_int_message(7, 1, frame, command, 0, 0, speed, flags, 0.0, yaw,
                                          round(lat * 1e7), round(lon * 1e7), alt)


def test_decode_reposition():
    target, speed, change = uplink.decode_reposition(reposition(40.75, -73.99, 80.0), GF, HOME_ALT)
    assert np.allclose(target.position_enu, GF.geodetic_to_enu(40.75, -73.99, 80.0), atol=1e-3)
    assert speed is None and change is True and target.yaw is None
    target, speed, change = uplink.decode_reposition(
        reposition(40.75, -73.99, 80.0, m2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 12.0, 0.0, 90.0),
        GF, HOME_ALT)
    assert np.allclose(target.position_enu, GF.geodetic_to_enu(40.75, -73.99, 92.0), atol=1e-3)
    assert speed == 12.0 and change is False and target.yaw == pytest.approx(math.pi / 2)
    assert uplink.decode_reposition(reposition(95.0, 0.0, 10.0), GF, 0.0) is None
    assert uplink.decode_reposition(reposition(40.7, -74.0, NAN), GF, 0.0) is None
    assert uplink.decode_reposition(reposition(40.7, -74.0, 1.0, m2.MAV_FRAME_LOCAL_NED), GF,
                                    0.0) is None
    assert uplink.decode_reposition(reposition(40.7, -74.0, 1.0, command=16), GF, 0.0) is None


# --- missions --------------------------------------------------------------------------------


@settings(max_examples=50, deadline=None)
@given(st.floats(-5000, 5000), st.floats(-5000, 5000), st.floats(0, 300),
       st.sampled_from([m2.MAV_FRAME_GLOBAL_INT, m2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                        m2.MAV_FRAME_GLOBAL, m2.MAV_FRAME_GLOBAL_RELATIVE_ALT]))
def test_mission_item_round_trip(x, y, z, frame):
    item = MissionItem(3, m2.MAV_CMD_NAV_WAYPOINT, frame, np.array([x, y, z]), 0.0, 5.0, 0.0,
                       NAN, True)
    wire = roundtrip(uplink.encode_mission_item_int(item, GF, HOME_ALT, 255, 190))
    assert (wire.target_system, wire.target_component, wire.seq, wire.frame) == (255, 190, 3,
                                                                               frame)
    back = uplink.decode_mission_item_int(wire, GF, HOME_ALT)
    # degE7 quantisation is ~1.1 cm in latitude; z is float32 on the wire
    assert np.allclose(back.position_enu, [x, y, z], atol=0.02)
    assert (back.seq, back.command, back.frame, back.autocontinue) == (3, 16, frame, True)
    assert (back.p2, math.isnan(back.p4)) == (5.0, True)
    again = uplink.encode_mission_item_int(back, GF, HOME_ALT, 255, 190)
    assert (again.x, again.y) == (wire.x, wire.y) and again.z == pytest.approx(wire.z, abs=1e-3)


def test_mission_item_altitude_frames():
    def item(frame, alt):
        return m2.MAVLink_mission_item_int_message(255, 1, 1, frame, 16, 0, 1, 0, 0, 0, 0,
                                                   407500000, -739900000, alt)

    amsl = uplink.decode_mission_item_int(item(m2.MAV_FRAME_GLOBAL_INT, 60.0), GF, HOME_ALT)
    rel = uplink.decode_mission_item_int(item(m2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 48.0), GF,
                                         HOME_ALT)
    assert np.allclose(amsl.position_enu, rel.position_enu, atol=1e-3)  # 48 + 12 = 60 AMSL
    assert np.allclose(amsl.position_enu, GF.geodetic_to_enu(40.75, -73.99, 60.0), atol=1e-3)
    assert uplink.decode_mission_item_int(item(m2.MAV_FRAME_LOCAL_NED, 1.0), GF, 0.0) is None
    assert uplink.decode_mission_item_int(item(m2.MAV_FRAME_GLOBAL_INT, NAN), GF, 0.0) is None


def test_mission_items_without_location():
    takeoff = m2.MAVLink_mission_item_int_message(255, 1, 1, m2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                                  22, 0, 1, 10.0, 0, 0, 0, 0, 0, 30.0)
    it = uplink.decode_mission_item_int(takeoff, GF, HOME_ALT)
    assert it.position_enu is None and it.alt_enu == pytest.approx(30.0 + HOME_ALT - GF.alt0)
    wire = uplink.encode_mission_item_int(it, GF, HOME_ALT, 255, 1)
    assert (wire.x, wire.y, wire.z, wire.param1) == (0, 0, pytest.approx(30.0), 10.0)
    speed = m2.MAVLink_mission_item_int_message(255, 1, 2, m2.MAV_FRAME_MISSION, 178, 0, 1, 1.0,
                                                14.0, -1.0, 0, 0, 0, 0.0)
    it = uplink.decode_mission_item_int(speed, GF, HOME_ALT)
    assert it.position_enu is None and it.alt_enu is None and (it.p1, it.p2) == (1.0, 14.0)
    wire = roundtrip(uplink.encode_mission_item_int(it, GF, HOME_ALT, 255, 1))
    assert (wire.command, wire.frame, wire.param2, wire.param3) == (178, 2, 14.0, -1.0)


@pytest.mark.parametrize(("lat", "lon"), [
    (41.65, -73.9885),  # 100 km north
    (40.7475, -72.80),  # 100 km east
    (-40.7475, 106.0115 + 0.01),  # next to the antipode
    (89.9, 0.0),  # over the pole
])
def test_a_far_target_keeps_its_relative_altitude(lat, lon):
    """SET_POSITION_TARGET_GLOBAL_INT 100 m above home anywhere on Earth is 100 m above home
    locally (found: a tangent-plane conversion put it 685 m below the ground at 100 km and
    12,700 km below at the antipode, and the vehicle dived)."""
    msg = global_sp(POS_ONLY, m2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, lat=lat, lon=lon, alt=100.0)
    t = uplink.decode_position_target_global(msg, GF, HOME_ALT)
    assert t.position_enu[2] == pytest.approx(HOME_ALT + 100.0 - GF.alt0, abs=1e-6)
    here = GF.geodetic_to_enu(lat, lon, HOME_ALT + 100.0)
    assert np.hypot(here[0], here[1]) > 9.0e4  # it is far, not folded back onto home


@settings(max_examples=200, deadline=None)
@given(st.floats(-1.0e7, 1.0e7), st.floats(-1.0e7, 1.0e7), st.floats(-500.0, 1.0e4))
def test_local_and_geodetic_round_trip_at_any_range(x, y, z):
    """Up to 10,000 km from the origin the local frame and WGS84 convert both ways to a
    millimetre, and the height is the altitude above alt0 exactly."""
    lat, lon, alt = GF.enu_to_geodetic(x, y, z)
    assert alt - GF.alt0 == pytest.approx(z, abs=1e-9)
    back = GF.geodetic_to_enu(lat, lon, alt)
    assert np.allclose(back, (x, y, z), atol=1e-3)


# -- the companion's side, through bytes to the vehicle's side and back -----------------------


@settings(max_examples=60, deadline=None)
@given(st.floats(-1500, 1500), st.floats(-1500, 1500), st.floats(-50, 500),
       st.sampled_from([0.0, 10.0, 80.0]))
def test_companion_reposition_reaches_the_vehicle_as_sent(x, y, z, radius):
    """codec.reposition (what the companion sends) decoded as the vehicle does: the same
    point (to the degE7 grid, 1.1 cm), the loiter radius only when positive, CHANGE_MODE,
    speed left alone."""
    lat, lon, alt = GF.enu_to_geodetic(x, y, z)
    got = roundtrip(codec.reposition(3, lat, lon, alt, radius))
    assert (got.target_system, got.target_component, got.command) == (
        3, 1, m2.MAV_CMD_DO_REPOSITION)
    target, speed, change_mode = uplink.decode_reposition(got, GF, HOME_ALT)
    np.testing.assert_allclose(target.position_enu, [x, y, z], atol=0.02)
    assert target.loiter_radius == (radius or None)
    assert change_mode and speed is None


@pytest.mark.parametrize(("mask", "frame"), [
    (codec.POSITION_ONLY, m2.MAV_FRAME_GLOBAL_INT),
    (codec.ALTITUDE_ONLY, m2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)])
def test_companion_position_target_is_the_form_the_vehicle_reads(mask, frame):
    """codec.position_target_global: the position alone (a copter's target) or the altitude
    alone (all ArduPlane takes), decoded by the vehicle side to the point sent."""
    lat, lon, alt = GF.enu_to_geodetic(120.0, -40.0, 75.0)
    z = alt if frame == m2.MAV_FRAME_GLOBAL_INT else alt - HOME_ALT
    got = roundtrip(codec.position_target_global(5, lat, lon, z, mask, frame))
    assert (got.target_system, got.type_mask, got.coordinate_frame) == (5, mask, frame)
    target = uplink.decode_position_target_global(got, GF, HOME_ALT)
    if mask == codec.POSITION_ONLY:
        np.testing.assert_allclose(target.position_enu, [120.0, -40.0, 75.0], atol=0.02)
    assert target.velocity_enu is None


@settings(max_examples=60, deadline=None)
@given(finite, finite, st.floats(0, 500), st.floats(-20, 20), st.floats(-20, 20),
       st.floats(-5, 5))
def test_vehicle_position_reads_back_as_the_companion_sees_it(x, y, z, ve, vn, vu):
    """GLOBAL_POSITION_INT as the vehicle builds it, through bytes, decoded by the companion:
    the ENU position (degE7 and mm grids), the velocity to 1 cm/s, home and the height."""
    state = np.zeros(7)
    state[[X, Y, Z]] = x, y, z
    got = roundtrip(downlink.global_position_int(state, [ve, vn, vu], GF, HOME_ALT, 1000))
    report = codec.decode_global_position(got, GF)
    np.testing.assert_allclose(report.position, [x, y, z], atol=0.02)
    np.testing.assert_allclose(report.velocity, [ve, vn, vu], atol=0.006)
    assert report.home_alt == pytest.approx(HOME_ALT, abs=0.002)
    assert report.rel_alt == pytest.approx(report.position[2] + GF.alt0 - HOME_ALT, abs=0.002)

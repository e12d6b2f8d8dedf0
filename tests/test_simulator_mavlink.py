"""The simulator process with real MAVLink clients on 127.0.0.1 (pymavlink, MAVProxy, MAVSDK)."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")  # tests are clients: MAVLink 2 like ArduPilot's links
from pymavlink import mavutil

from tests.fixtures import (
    SPEEDUP,
    M,
    ack,
    airborne,
    connect,
    keepalive,
    reposition,
    set_param,
    start,
    wait,
)


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    logs = tmp_path_factory.mktemp("sitl")
    proc, base = start(logs)
    yield base, logs
    proc.terminate()
    proc.wait(timeout=10)


def test_heartbeat_identifies_an_ardupilot_plane(sim):
    base, _ = sim
    for i in range(2):
        m = connect(base + 10 * i)
        hb = wait(m, "HEARTBEAT", lambda h: h.get_srcComponent() == 1)
        assert hb.type == M.MAV_TYPE_FIXED_WING and hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
        assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and hb.mavlink_version == 3
        assert m.target_system == i + 1 and hb.get_srcComponent() == 1
        m.close()


def test_parameters_list_read_and_set(sim):
    m = connect(sim[0])
    m.mav.param_request_list_send(m.target_system, 1)
    seen = {}
    while True:
        p = wait(m, "PARAM_VALUE", timeout=5)
        assert p is not None
        seen[p.param_index] = (p.param_id, p.param_value, p.param_count)
        if len(seen) == p.param_count:
            break
    names = {v[0]: v[1] for v in seen.values()}
    assert names["SYSID_THISMAV"] == 1 and "RLL2SRV_TCONST" in names and "FS_LONG_TIMEOUT" in names
    m.mav.param_set_send(1, 1, b"WP_LOITER_RAD", 55.0, M.MAV_PARAM_TYPE_INT16)
    echo = wait(m, "PARAM_VALUE", lambda p: p.param_id == "WP_LOITER_RAD", 5)
    assert echo.param_value == 55.0
    m.mav.param_request_read_send(1, 1, b"WP_LOITER_RAD", -1)
    assert wait(m, "PARAM_VALUE", lambda p: p.param_id == "WP_LOITER_RAD", 5).param_value == 55
    m.close()


def test_plane_takes_off_by_takeoff_mode_and_flies_to_a_reposition(sim):
    """ArduPlane: TAKEOFF mode climbs to TKOFF_ALT (``ModeTakeoff::update``); in GUIDED the
    lat/lon of SET_POSITION_TARGET_LOCAL_NED are ignored
    (``GCS_MAVLINK_Plane::handle_set_position_target_local_ned``); DO_REPOSITION (COMMAND_INT)
    moves it (``handle_command_int_do_reposition``), and it then circles the point."""
    m = connect(sim[0])
    airborne(m)
    hb = wait(m, "HEARTBEAT", lambda h: h.get_srcComponent() == 1)
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and hb.custom_mode == 15
    assert hb.base_mode == 217  # GCS_MAVLINK_Plane::base_mode, armed GUIDED
    start = wait(m, "LOCAL_POSITION_NED")
    for _ in range(3):  # a copter's setpoint: a plane does not go there
        m.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x0DF8,
                                                 -600, -600, -60, 0, 0, 0, 0, 0, 0, 0, 0)
    later = wait(m, "LOCAL_POSITION_NED", lambda p: p.time_boot_ms > start.time_boot_ms + 15000)
    assert np.hypot(later.x - start.x, later.y - start.y) < 2 * 60 + 30  # still circling
    home = wait(m, "HOME_POSITION", timeout=0.1) or None
    g = wait(m, "GLOBAL_POSITION_INT")
    north, east = 300.0, 200.0
    lat = g.lat + int(north / 111_320 * 1e7)
    lon = g.lon + int(east / (111_320 * np.cos(np.radians(g.lat / 1e7))) * 1e7)
    assert reposition(m, lat, lon, 60.0) == M.MAV_RESULT_ACCEPTED
    near = wait(m, "GLOBAL_POSITION_INT",
                lambda p: abs(p.lat - lat) < 80 / 111_320 * 1e7 and
                abs(p.lon - lon) < 80 / 84_000 * 1e7 and abs(p.relative_alt - 60000) < 6000, 90)
    assert near is not None, home
    m.close()


def test_mission_round_trip_and_auto(sim):
    m = connect(sim[0] + 10)  # vehicle 2
    home = wait(m, "GLOBAL_POSITION_INT")
    lat, lon = home.lat, home.lon
    items = [(0, M.MAV_CMD_NAV_WAYPOINT, lat, lon, 0.0)]
    for k, (dn, de) in enumerate(((0.002, 0.0), (0.002, 0.002)), start=1):
        items.append((k, M.MAV_CMD_NAV_WAYPOINT, lat + int(dn * 1e7), lon + int(de * 1e7), 50))
    m.mav.mission_count_send(2, 1, len(items), 0)
    for _ in items:
        req = wait(m, "MISSION_REQUEST_INT", timeout=5)
        assert req is not None
        seq, cmd, la, lo, alt = items[req.seq]
        m.mav.mission_item_int_send(2, 1, seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, cmd, 0, 1,
                                    0, 0, 0, 0, la, lo, alt, 0)
    assert wait(m, "MISSION_ACK", timeout=5).type == M.MAV_MISSION_ACCEPTED
    m.mav.mission_request_list_send(2, 1, 0)
    count = wait(m, "MISSION_COUNT", timeout=5)
    assert count.count == 3
    got = []
    for seq in range(3):
        m.mav.mission_request_int_send(2, 1, seq, 0)
        got.append(wait(m, "MISSION_ITEM_INT", lambda it, s=seq: it.seq == s, 5))
    m.mav.mission_ack_send(2, 1, M.MAV_MISSION_ACCEPTED, 0)
    assert [(g.x, g.y) for g in got[1:]] == [(it[2], it[3]) for it in items[1:]]
    assert abs(got[1].z - 50) < 0.01
    airborne(m, 30)
    m.set_mode("AUTO")
    assert ack(m, M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_ACCEPTED
    reached = wait(m, "MISSION_ITEM_REACHED", lambda r: r.seq == 2, 120)
    assert reached is not None
    m.close()


def test_stream_rates_follow_requests(sim):
    m = connect(sim[0])

    def rate(kind, seconds=4.0):
        end, n = time.time() + seconds, 0
        while time.time() < end:
            keepalive(m)
            if m.recv_match(type=kind, blocking=True, timeout=0.2) is not None:
                n += 1
        return n / seconds

    m.mav.command_long_send(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                            M.MAVLINK_MSG_ID_ATTITUDE, 1e6 / 10, 0, 0, 0, 0, 0)
    assert ack(m, M.MAV_CMD_SET_MESSAGE_INTERVAL) == M.MAV_RESULT_ACCEPTED
    fast = rate("ATTITUDE")
    m.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_EXTRA1, 1, 1)
    wait(m, "HEARTBEAT", timeout=0.5)
    slow = rate("ATTITUDE")
    # simulated time runs SPEEDUP x faster than the wall clock
    assert fast == pytest.approx(10 * SPEEDUP, rel=0.35)
    assert slow == pytest.approx(1 * SPEEDUP, rel=0.5)
    m.close()


def test_unknown_commands_foreign_sysids_and_garbage(sim):
    m = connect(sim[0])
    m.mav.command_long_send(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0)
    assert ack(m, 31999) == M.MAV_RESULT_UNSUPPORTED
    m.mav.command_long_send(7, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert ack(m, M.MAV_CMD_COMPONENT_ARM_DISARM, timeout=2) is None  # not for us: silence
    # Plane::do_change_speed is refused outside GUIDED/AVOID_ADSB/AUTO
    m.set_mode("LOITER")
    assert ack(m, M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_ACCEPTED
    m.mav.command_long_send(1, 1, M.MAV_CMD_DO_CHANGE_SPEED, 0, 0, 15.0, -1, 0, 0, 0, 0)
    assert ack(m, M.MAV_CMD_DO_CHANGE_SPEED) == M.MAV_RESULT_FAILED
    m.port.send(b"\xfd\x09\x00\x00\x00\xff\xbe" + os.urandom(40))  # garbage and a bad frame
    m.port.send(bytes(range(256)) * 4)
    version = None
    for attempt in range(5):  # garbage may swallow a frame: clients retransmit, as here
        m.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, attempt,
                                M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
        version = wait(m, "AUTOPILOT_VERSION", timeout=2)  # still alive and answering
        if version is not None:
            break
    assert version.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert version.capabilities == 62319  # ArduPlane's (GCS_MAVLINK_Plane::capabilities), FTP in
    m.close()


def test_tlog_is_readable_by_pymavlink(sim):
    _, logs = sim
    log = mavutil.mavlink_connection(str(logs / "vehicle_1.tlog"))
    kinds = set()
    while True:
        msg = log.recv_match()
        if msg is None:
            break
        kinds.add(msg.get_type())
    assert {"HEARTBEAT", "GLOBAL_POSITION_INT", "PARAM_VALUE", "COMMAND_ACK"} <= kinds


def test_plane_lands_by_its_landing_sequence_not_by_a_command(tmp_path):
    """ArduPlane refuses NAV_LAND as a command (UNSUPPORTED: a mission item only); the
    DO_LAND_START command flies the mission's landing sequence, which touches down and
    disarms (``Plane::do_land_start``, ``AP_Mission::jump_to_landing_sequence``)."""
    proc, base = start(tmp_path, vehicles=1)
    try:
        m = connect(base)
        g = wait(m, "GLOBAL_POSITION_INT")
        land = (g.lat + int(600 / 111_320 * 1e7), g.lon)
        items = [(M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_NAV_WAYPOINT, g.lat, g.lon, 0.0),
                 (M.MAV_FRAME_MISSION, M.MAV_CMD_DO_LAND_START, 0, 0, 0.0),
                 (M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_LAND, *land, 0.0)]
        m.mav.mission_count_send(1, 1, len(items), 0)
        for _ in items:
            req = wait(m, "MISSION_REQUEST_INT", timeout=5)
            frame, cmd, la, lo, alt = items[req.seq]
            m.mav.mission_item_int_send(1, 1, req.seq, frame, cmd, 0, 1, 0, 0, 0, 0, la, lo,
                                        alt, 0)
        assert wait(m, "MISSION_ACK", timeout=5).type == M.MAV_MISSION_ACCEPTED
        airborne(m, 30)
        m.mav.command_long_send(1, 1, M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)
        assert ack(m, M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_UNSUPPORTED
        m.mav.command_long_send(1, 1, M.MAV_CMD_DO_LAND_START, 0, 0, 0, 0, 0, 0, 0, 0)
        assert ack(m, M.MAV_CMD_DO_LAND_START) == M.MAV_RESULT_ACCEPTED
        assert wait(m, "HEARTBEAT", lambda h: h.custom_mode == 10, 10) is not None  # AUTO
        assert wait(m, "EXTENDED_SYS_STATE",
                    lambda e: e.landed_state == M.MAV_LANDED_STATE_LANDING, 90) is not None
        assert wait(m, "STATUSTEXT", lambda s: "Landed" in s.text, 90) is not None
        hb = wait(m, "HEARTBEAT", lambda h: h.get_srcComponent() == 1)
        assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        m.close()
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_long_failsafe_counts_only_the_gcs_sysid_and_acts_by_mode(tmp_path):
    """``GCS::sysid_is_gcs``: heartbeats from another sysid do not keep the failsafe quiet;
    ``Plane::failsafe_long_on_event`` with FS_LONG_ACTN=0 carries on in GUIDED but turns a
    LOITER into RTL; traffic from the GCS clears it without restoring the mode."""
    proc, base = start(tmp_path, vehicles=1)
    try:
        m = connect(base)
        set_param(m, "FS_GCS_ENABL", 1)
        airborne(m)
        other = mavutil.mavlink_connection(f"tcp:127.0.0.1:{base}", source_system=250)
        m.silent = True  # the GCS (255) goes quiet; a companion on 250 keeps talking
        for _ in range(40):
            other.mav.heartbeat_send(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID,
                                     0, 0, 0)
            time.sleep(0.1)
        text = wait(m, "STATUSTEXT", lambda s: "failsafe" in s.text.lower(), 10)
        assert text is not None
        hb = wait(m, "HEARTBEAT", lambda h: h.get_srcComponent() == 1)
        assert hb.custom_mode == 15 and hb.system_status == M.MAV_STATE_CRITICAL  # GUIDED on
        m.silent = False
        assert wait(m, "STATUSTEXT", lambda s: "cleared" in s.text.lower(), 10) is not None
        m.set_mode("LOITER")
        assert ack(m, M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_ACCEPTED
        m.silent = True
        assert wait(m, "HEARTBEAT", lambda h: h.custom_mode == 11, 15) is not None  # RTL
        m.silent = False
        assert wait(m, "STATUSTEXT", lambda s: "cleared" in s.text.lower(), 10) is not None
        assert wait(m, "HEARTBEAT", lambda h: h.custom_mode == 11, 5) is not None  # stays RTL
        other.close()
        m.close()
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_signing_ignores_unsigned_commands(tmp_path):
    key_file = tmp_path / "key.txt"
    key_file.write_text("correct horse battery staple")
    proc, base = start(tmp_path, "--signing-key", str(key_file), vehicles=1)
    try:
        import hashlib

        key = hashlib.sha256(b"correct horse battery staple").digest()
        plain = connect(base, ignore_unsigned=False) if False else \
            mavutil.mavlink_connection(f"tcp:127.0.0.1:{base}", source_system=255)
        plain.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0,
                                    0)
        assert ack(plain, M.MAV_CMD_COMPONENT_ARM_DISARM, timeout=3) is None
        plain.close()
        signed = mavutil.mavlink_connection(f"tcp:127.0.0.1:{base}", source_system=255)
        signed.setup_signing(key, sign_outgoing=True)
        assert signed.wait_heartbeat(timeout=10) is not None
        signed.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0,
                                     0, 0)
        assert ack(signed, M.MAV_CMD_COMPONENT_ARM_DISARM) == M.MAV_RESULT_ACCEPTED
        assert signed.mav.signing.goodsig_count > 0
        signed.close()
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_floods_and_bad_setpoints_never_stall_the_vehicle(sim):
    m = connect(sim[0] + 10)
    start = time.time()
    n = 0
    while time.time() - start < 1.5:  # as fast as the socket takes them (no replies due)
        m.mav.param_request_read_send(2, 1, b"NO_SUCH_PARAM", -1)
        m.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        n += 2
    nan = float("nan")
    m.mav.set_position_target_local_ned_send(0, 2, 1, M.MAV_FRAME_LOCAL_NED, 0x0DF8, nan, 0,
                                             -50, 0, 0, 0, 0, 0, 0, 0, 0)
    m.mav.set_position_target_global_int_send(0, 2, 1, M.MAV_FRAME_GLOBAL_INT, 0x0DF8,
                                              950000000, 0, 50, 0, 0, 0, 0, 0, 0, 0, 0)
    assert n > 2000
    m.mav.command_long_send(2, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_HOME_POSITION,
                            0, 0, 0, 0, 0, 0)
    assert wait(m, "HOME_POSITION", timeout=30) is not None  # still answering after the flood
    g = wait(m, "GLOBAL_POSITION_INT", timeout=5)
    assert g is not None and abs(g.lat) <= 90e7  # the bad setpoints changed nothing absurd
    m.close()

"""Proof of conformance (issue 17 item 2): the simulator logs every command or message from a
peer that the real firmware would refuse or ignore, and the companion flies each frame with 0
such entries.

The copter frame's flight is ``tests/test_sitl.py::test_sitl_head_on_matches_the_in_process_
decision`` (head-on is a multirotor mission, flown there with ``--strict``); plane and
QuadPlane fly the crossing mission (fixed-wing classes, and the cheaper of the two on these
frames) here with ``--frame``.
"""

from __future__ import annotations

import json
import math
import os
import subprocess

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.geo import GeoFrame
from companion.mission import load_mission
from companion.terrain.terrain import load_terrain
from simulator.mavlink import conformance
from tests.ardupilot_harness import Vehicle
from tests.conftest import REPO
from tests.fixtures import CLI, connect, start

CROSSING = REPO / "missions" / "crossing.yaml"

LATLON_IGNORED = "ignored:lat/lon (ArduPlane takes the altitude only)"
#: SET_POSITION_TARGET_GLOBAL_INT with only the altitude (x, y, velocity, acceleration, yaw
#: and yaw rate ignored): what the companion sends a plane
ALT_ONLY = 0b110111111011


def _global_target(mask: int, alt: float = 80.0):
    return mav.MAVLink_set_position_target_global_int_message(
        0, 1, 1, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mask, 407000000, -740000000, alt,
        0, 0, 0, 0, 0, 0, 0, 0)


def test_a_refused_command_is_one_entry_an_accepted_one_none():
    """``Plane::do_change_speed`` (``ArduPlane/commands_logic.cpp``, via
    ``GCS_MAVLINK_Plane::handle_command_int_packet``) refuses DO_CHANGE_SPEED outside
    GUIDED/AVOID_ADSB/AUTO with FAILED: that COMMAND_ACK is one ``refused:FAILED`` entry with
    the sender's ids and the vehicle time; the same command accepted in GUIDED adds none."""
    v = Vehicle("plane")
    v.fly(1.0)
    speed = v.pilot.p("AIRSPEED_CRUISE")
    assert v.command(mav.MAV_CMD_DO_CHANGE_SPEED, 0, speed) == mav.MAV_RESULT_FAILED
    [e] = v.pilot.conformance
    assert conformance.kind(e) == "refused:FAILED DO_CHANGE_SPEED"
    assert (e["sysid"], e["frame"], e["src_sysid"], e["src_compid"]) == (1, "plane", 255, 190)
    assert e["message"] == "COMMAND_LONG" and e["command"] == mav.MAV_CMD_DO_CHANGE_SPEED
    assert e["t"] == pytest.approx(v.t)
    assert v.mode("GUIDED") == mav.MAV_RESULT_ACCEPTED
    assert v.command(mav.MAV_CMD_DO_CHANGE_SPEED, 0, speed) == mav.MAV_RESULT_ACCEPTED
    assert len(v.pilot.conformance) == 1


def test_an_ignored_setpoint_is_one_entry_the_altitude_only_form_none():
    """``GCS_MAVLINK_Plane::handle_set_position_target_global_int``
    (``ArduPlane/GCS_MAVLink_Plane.cpp``) takes only the altitude: a target with lat/lon is one
    ``ignored:`` entry, the same target with x/y masked off none; outside GUIDED it is dropped
    whole (one ``ignored:not in GUIDED``)."""
    v = Vehicle("plane")
    v.send(_global_target(ALT_ONLY))
    assert [conformance.kind(e) for e in v.pilot.conformance] == \
        ["ignored:not in GUIDED SET_POSITION_TARGET_GLOBAL_INT"]
    v.pilot.conformance.clear()
    assert v.mode("GUIDED") == mav.MAV_RESULT_ACCEPTED
    v.send(_global_target(ALT_ONLY))
    assert v.pilot.conformance == []
    v.send(_global_target(0b110111111000))  # lat/lon/alt
    [e] = v.pilot.conformance
    assert e["outcome"] == LATLON_IGNORED and e["command"] is None
    assert e["message"] == "SET_POSITION_TARGET_GLOBAL_INT"


def test_copter_setpoint_outside_guided_and_unknown_parameter_are_logged():
    """``GCS_MAVLINK_Copter::handle_message_set_position_target_global_int``
    (``ArduCopter/GCS_MAVLink_Copter.cpp``) returns at once outside a guided mode;
    ``GCS_MAVLINK::handle_param_set`` (``GCS_Param.cpp``) drops an unknown name without a
    PARAM_VALUE. One entry each."""
    v = Vehicle("copter")
    v.send(_global_target(0b110111111000))
    v.send(mav.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1.0, 9))
    assert [conformance.kind(e) for e in v.pilot.conformance] == [
        "ignored:not in GUIDED SET_POSITION_TARGET_GLOBAL_INT",
        "ignored:unknown parameter NO_SUCH_PARAM PARAM_SET"]


def test_simulator_strict_logs_refused_and_ignored_and_exits_1(tmp_path):
    """Over TCP to ``skylane simulator --strict``: DO_REPOSITION as COMMAND_LONG is refused
    COMMAND_INT_ONLY (``GCS_MAVLINK::try_command_long_as_command_int``), a SET_MODE to a mode
    ArduPlane does not have is FAILED in a COMMAND_ACK for "command" 11
    (``GCS_MAVLINK::handle_set_mode`` → ``_set_mode_common``), an unknown parameter's
    PARAM_SET is ignored (``GCS_MAVLINK::handle_param_set``); exactly those three entries reach
    conformance.jsonl, the JSON summary and stderr, and the process exits 1."""
    proc, base = start(tmp_path, "--frame", "plane", "--strict", "--json", vehicles=1)
    try:
        m = connect(base)
        m.mav.command_long_send(1, 1, mav.MAV_CMD_DO_REPOSITION, 0, -1, 1, 0, 0, 40.7, -74.0, 50)
        ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=10)
        assert ack.result == mav.MAV_RESULT_COMMAND_INT_ONLY
        m.mav.set_mode_send(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 99)
        ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=10)
        assert (ack.command, ack.result) == (mav.MAVLINK_MSG_ID_SET_MODE, mav.MAV_RESULT_FAILED)
        m.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, mav.MAV_PARAM_TYPE_REAL32)
        # an accepted command after it: answered only once the PARAM_SET has been handled
        m.mav.command_long_send(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0,
                                mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
        ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=10)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        m.close()
    finally:
        proc.terminate()
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 1, err
    summary = json.loads(out.strip().splitlines()[-1])["conformance"]
    assert summary == {"entries": 3, "by_frame": {"plane": 3},
                       "by_kind": {"ignored:unknown parameter NO_SUCH_PARAM PARAM_SET": 1,
                                   "refused:COMMAND_INT_ONLY DO_REPOSITION": 1,
                                   "refused:FAILED SET_MODE": 1}}
    lines = [json.loads(x) for x in (tmp_path / "conformance.jsonl").read_text().splitlines()]
    assert [(e["src_sysid"], e["sysid"], e["message"], e["command"], e["outcome"])
            for e in lines] == [
        (255, 1, "COMMAND_LONG", mav.MAV_CMD_DO_REPOSITION, "refused:COMMAND_INT_ONLY"),
        (255, 1, "SET_MODE", None, "refused:FAILED"),
        (255, 1, "PARAM_SET", None, "ignored:unknown parameter NO_SUCH_PARAM")]
    live = [x for x in err.splitlines() if x.startswith("conformance: t=")]
    assert len(live) == 3 and "from 255/" in live[0]
    assert sorted(x for x in err.splitlines() if " x " in x) == [
        "conformance: 1 x ignored:unknown parameter NO_SUCH_PARAM PARAM_SET",
        "conformance: 1 x refused:COMMAND_INT_ONLY DO_REPOSITION",
        "conformance: 1 x refused:FAILED SET_MODE"]


@pytest.mark.parametrize("frame", ["quadplane"])
def test_companion_flies_crossing_with_no_refused_or_ignored_command(tmp_path, frame):
    """Issue 17 item 2: the companion flies the crossing mission on ``frame`` (wind on, the
    sitl default) with ``--strict``: every vehicle arrives, 0 commands or messages the firmware
    would refuse or ignore (rules of ``ArduPlane/GCS_MAVLink_Plane.cpp``, ``quadplane.cpp``;
    see ``simulator/mavlink/plane.py``), 0 terrain collisions, 0 losses of separation.

    The other frames have their strict flight elsewhere, at no extra cost: plain ArduPlane and
    ArduCopter in the README main job (crossing by its classes, ``tests/test_realtime.py``),
    ArduCopter again in the head-on SITL test (``tests/test_sitl.py``)."""
    proc = subprocess.run([*CLI, "sitl", str(CROSSING), "--frame", frame, "--strict", "--json",
                           "--log-dir", str(tmp_path)], capture_output=True, text=True,
                          timeout=600)
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    assert r["conformance"]["entries"] == 0, r["conformance"]["by_kind"]
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert r["arrived"] == r["uavs"] == 4
    assert r["terrain_collisions"] == 0 and r["losses_of_separation"] == 0
    assert (tmp_path / "conformance.jsonl").read_text() == ""
    # the crossing's multirotor (uav2) really flew ArduPlane too (FIXED_WING for both frames)
    log = mavutil.mavlink_connection(str(tmp_path / "vehicle_2.tlog"))
    hb = log.recv_match(type="HEARTBEAT", condition="HEARTBEAT.get_srcSystem() == 2")
    assert hb is not None and hb.type == mav.MAV_TYPE_FIXED_WING
    # each comes down on its goal (QLAND descends straight down from where it hovers: the
    # run ends once every landing is under way), not where QLAND from cruise would stop
    mission = load_mission(CROSSING)
    geo = GeoFrame.from_frame(load_terrain(None, seed=mission.seed).mesh.frame)
    for sysid, spec in zip(mission.sysids, mission.vehicles, strict=True):
        log = mavutil.mavlink_connection(str(tmp_path / f"vehicle_{sysid}.tlog"))
        last = None
        while (msg := log.recv_match(type="GLOBAL_POSITION_INT")) is not None:
            last = msg
        x, y, _ = geo.geodetic_to_enu(last.lat / 1e7, last.lon / 1e7, last.alt / 1000.0)
        assert math.hypot(x - spec.final_goal[0], y - spec.final_goal[1]) < 2.0, spec.id


def test_companion_asks_only_for_parameters_the_firmware_has():
    """A read of a parameter the firmware lacks goes unanswered (``GCS_MAVLINK::param_io_timer``
    in ``GCS_Param.cpp``): the companion asks ArduCopter for no plane or Q_ parameter, ArduPlane
    for no WPNAV_ one, and a plane for its Q_ group only once Q_ENABLE=1 (``QuadPlane::var_info``,
    Q_ENABLE is the group's AP_PARAM_FLAG_ENABLE)."""
    from companion.mavlink.drivers import has_param
    from companion.runtime import PARAMS_READ

    def asked(hb_type, q_enable):
        return {n for n in PARAMS_READ if has_param(n, hb_type, q_enable)}

    copter = asked(mav.MAV_TYPE_QUADROTOR, None)
    assert copter == {"WPNAV_ACCEL", "WPNAV_SPEED_UP", "MAV_GCS_SYSID", "MAV_GCS_SYSID_HI"}
    plane = asked(mav.MAV_TYPE_FIXED_WING, None)
    assert "Q_ENABLE" in plane and "TKOFF_ALT" in plane and "AIRSPEED_MIN" in plane
    assert not {n for n in plane if n.startswith(("WPNAV_", "Q_WP", "Q_TRANS"))}
    assert asked(mav.MAV_TYPE_FIXED_WING, 0) == plane
    assert asked(mav.MAV_TYPE_FIXED_WING, 1) - plane == {
        "Q_WP_SPEED_UP", "Q_TRANS_DECEL", "Q_WP_ACCEL", "Q_GUIDED_MODE"}

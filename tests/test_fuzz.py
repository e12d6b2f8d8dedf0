"""MAVLink fuzzing of the simulator (issue 10): the seeded CI fuzz, 50,000 frames in all, with
``tools/fuzz_mavlink.py`` (on every endpoint of a simulator process, and in-process with
full state checks, with and without signing), and a regression test for each bug it found."""

from __future__ import annotations

import importlib.util
import math
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink import codec
from tests.fixtures import fuzz

REPO = Path(__file__).resolve().parents[1]
NAN, INF = math.nan, math.inf
ENDPOINT_FRAMES, IN_PROCESS_FRAMES, SIGNED_FRAMES = 30_000, 10_000, 10_000  # 50,000 in all
KEY = bytes(range(32))


def _load_sequences():
    spec = importlib.util.spec_from_file_location("fuzz_sequences",
                                                  REPO / "tools" / "fuzz_sequences.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _clean(s: dict) -> None:
    assert s["crashes"] == 0, s["crash_details"]
    assert s["hangs"] == 0, s["hang_details"]
    assert s["state_changes"] == 0, s["state_change_details"]
    assert s["unexpected_replies"] == 0, s["unexpected_reply_details"]
    assert s["sanity_failures"] == 0, s["sanity_details"]
    assert s["ok"]


# -- the CI fuzz ------------------------------------------------------------------------------


def test_fuzz_every_endpoint_of_a_simulator_process():
    # a silence of 30 s counts as a hang: on a fresh CI clone (2 shared cores) the endpoint run
    # has shown one 5-7 s stall of the simulator process that we could not reproduce alone,
    # 12 s when the whole suite ran next to a process burning a core
    s = fuzz.run_endpoints(ENDPOINT_FRAMES, seed=1, vehicles=2, udp=True, hang_timeout=30.0)
    _clean(s)
    assert s["frames"] >= ENDPOINT_FRAMES
    assert s["endpoints"]["udp"] == 2  # both vehicles' UDP links as well as their TCP ports
    assert set(s["categories"]) >= {*fuzz.INVALID, "extreme", "mavlink1", "flood"}
    # valid traffic served during (both phases) and after the fuzz
    assert s["param_reads"] > 10 and s["mode_changes"] > 4 and s["after_fuzz_ok"]
    # alone this stays under 0.2 s; inside the full CI run one ~5 s stall of the simulator
    # process shows up (12.1 s with a core burning; cause not found yet), so the bound is loose
    assert s["max_latency_s"]["param_read"] < 25 and s["max_latency_s"]["mode_change"] < 25
    assert s["simulator_exit"] in (0, -15)


def test_fuzz_in_process_changes_nothing_and_breaks_nothing():
    s = fuzz.run_in_process(IN_PROCESS_FRAMES, seed=2)
    _clean(s)
    assert s["frames"] >= IN_PROCESS_FRAMES
    assert s["categories"]["nonfinite"] > 500 and s["categories"]["wrong_target"] > 500


def test_stateful_sequences_keep_every_vehicle_above_the_ground_and_transfers_bound():
    """tools/fuzz_sequences.py on plane, QuadPlane and copter: interleaved transfers of two
    systems, far and extreme targets, missions of extreme items, each followed by flight.
    (Found on its first run: a QuadPlane took a guided MISSION_ITEM_INT at z = -1e30, and a
    vehicle commanded into the ground stopped 0.2 m inside it.)"""
    s = _load_sequences().run_sequences(120, seed=5)
    assert s["failures"] == 0, s["failure_details"]
    assert s["sequences"] == 120 and min(s["by_kind"].values()) >= 25


def test_fuzz_in_process_with_signing():
    s = fuzz.run_in_process(SIGNED_FRAMES, seed=3, signing_key=KEY)
    _clean(s)
    assert set(s["categories"]) >= set(fuzz.SIGNED_INVALID)


def test_fuzzer_is_deterministic_and_its_invalid_units_never_decode():
    import random

    def units(seed):
        r = random.Random(seed)
        st = fuzz.Stream(r, 1, None, link_id=1)
        out = []
        for _ in range(300):
            for cat in ("truncated", "bitflip", "random", "junk", "header", "bad_crc"):
                out.append(st.unit(cat)[0])
        return out

    a, b = units(7), units(7)
    assert a == b
    replica = fuzz.parser()
    assert codec.parse_frames(replica, b"".join(a)) == []  # the simulator's parser: nothing


# -- regression tests for what the fuzz found --------------------------------------------------


class Wire:
    """One client link of an in-process server, through the real read path."""

    def __init__(self, server, vehicle: int = 0, key: bytes | None = None, comp: int = 190,
                 sysid: int = 255):
        self.server = server
        self.sock, self.peer = socket.socketpair()
        self.lid = server._add_link(vehicle, self.sock, "tcp", None)
        self.enc = fuzz.Encoder(key, link_id=7, src=(sysid, comp))
        self.parser = fuzz.parser()

    def send(self, *msgs) -> list:
        """Deliver messages; the decoded replies."""
        link = self.server.links[self.lid]
        link.outbuf.clear()
        self.peer.sendall(b"".join(self.enc.pack(m) for m in msgs))
        self.server._read(self.lid)
        return codec.parse_frames(self.parser, bytes(link.outbuf))

    def close(self) -> None:
        self.sock.close()
        self.peer.close()


@pytest.fixture()
def server():
    from simulator import sitl
    from simulator.mavlink.launch import default_specs
    from simulator.mavlink.server import ServerConfig, SimulatorServer

    s = SimulatorServer(default_specs(2, None),
                        ServerConfig(base_port=sitl.free_base_port(2, start=36000)))
    yield s
    s.close()


def _cmd(target, command, *params, comp=1):
    p = [*params, *([0.0] * (7 - len(params)))]
    return mav.MAVLink_command_long_message(target, comp, command, 0, *p)


def _acks(replies) -> list[int]:
    return [m.result for m in replies if m.get_type() == "COMMAND_ACK"]


def test_arm_disarm_with_nonfinite_params_is_refused_and_no_crash(server):
    p, w = server.pilots[0], Wire(server)
    p.armed = True
    for value in (NAN, INF, -INF, 0.5):  # found: NaN param1 disarmed the vehicle
        assert _acks(w.send(_cmd(1, 400, value))) == [mav.MAV_RESULT_UNSUPPORTED]
        assert p.armed
    server.air.launch(0)  # flying: found: int(NaN param2) raised and stopped the simulator
    for value in (NAN, INF, -INF):
        assert _acks(w.send(_cmd(1, 400, 0.0, value))) == [mav.MAV_RESULT_FAILED]
        assert p.armed
    assert _acks(w.send(_cmd(1, 400, 0.0, 21196.0))) == [mav.MAV_RESULT_ACCEPTED]
    assert not p.armed
    w.close()


def test_messages_for_another_component_are_ignored(server):
    p, w = server.pilots[0], Wire(server)
    mission = list(p.mission) + [object()]
    p.mission = mission
    rates = dict(server.links[w.lid].rates)
    for comp in (2, 154, 190, 191, 255):  # found: every handler ignored target_component
        assert w.send(_cmd(1, 400, 1.0, comp=comp)) == []
        assert w.send(mav.MAVLink_param_set_message(1, comp, b"WP_LOITER_RAD", 99.0, 4)) == []
        assert w.send(mav.MAVLink_mission_clear_all_message(1, comp, 0)) == []
        assert w.send(mav.MAVLink_request_data_stream_message(1, comp, 0, 0, 0)) == []
    assert not p.armed and p.params["WP_LOITER_RAD"].value != 99.0 and p.mission is mission
    assert server.links[w.lid].rates == rates
    for target, comp in ((1, 0), (0, 0), (0, 1)):  # the autopilot itself, or broadcast
        assert _acks(w.send(_cmd(target, 400, 1.0, comp=comp))) == [mav.MAV_RESULT_ACCEPTED]
    w.send(mav.MAVLink_request_data_stream_message(1, 0, 0, 0, 0))
    assert server.links[w.lid].rates == {mav.MAVLINK_MSG_ID_HEARTBEAT: 1.0}
    w.close()


def test_change_speed_takes_only_airspeeds_within_the_limits(server):
    """``Plane::do_change_speed``: in GUIDED, an airspeed outside [AIRSPEED_MIN, AIRSPEED_MAX]
    is FAILED and changes nothing; AIRSPEED_CRUISE (a parameter) is never rewritten."""
    p, w = server.pilots[0], Wire(server)
    cruise = p.params["AIRSPEED_CRUISE"].value
    p.mode = codec.PlaneMode.GUIDED
    for asked in (p.p("AIRSPEED_MIN") - 0.5, p.p("AIRSPEED_MAX") + 0.5, float("nan")):
        assert _acks(w.send(_cmd(1, 178, 0.0, asked))) == [mav.MAV_RESULT_FAILED]
        assert p.cruise() == cruise
    assert _acks(w.send(_cmd(1, 178, 0.0, 15.0))) == [mav.MAV_RESULT_ACCEPTED]
    assert p.cruise() == 15.0 and p.params["AIRSPEED_CRUISE"].value == cruise
    w.close()


def test_unknown_message_intervals_and_requests_fail(server):
    w = Wire(server)
    link = server.links[w.lid]
    before = dict(link.rates)
    # GCS_MAVLINK::set_message_interval: no ap_message for the id -> DENIED
    for msg_id in range(1000, 1400):  # found: each id joined the link's schedule (50 Hz)
        assert _acks(w.send(_cmd(1, 511, msg_id, 20000.0))) == [mav.MAV_RESULT_DENIED]
    assert link.rates == before
    assert _acks(w.send(_cmd(1, 511, 9.9e37, 1.0))) == [mav.MAV_RESULT_DENIED]
    assert _acks(w.send(_cmd(1, 511, mav.MAVLINK_MSG_ID_ATTITUDE, 1e5))) == \
        [mav.MAV_RESULT_ACCEPTED]
    assert link.rates[mav.MAVLINK_MSG_ID_ATTITUDE] == pytest.approx(10.0)
    assert _acks(w.send(_cmd(1, 512, 9999))) == [mav.MAV_RESULT_FAILED]
    got = w.send(_cmd(1, 512, mav.MAVLINK_MSG_ID_HOME_POSITION))
    assert [m.get_type() for m in got] == ["COMMAND_ACK", "HOME_POSITION"]
    w.close()


def test_clearing_the_fence_or_rally_points_keeps_the_mission(server):
    p, w = server.pilots[0], Wire(server)
    p.mission = mission = ["item"]
    for kind in (mav.MAV_MISSION_TYPE_FENCE, mav.MAV_MISSION_TYPE_RALLY):
        got = w.send(mav.MAVLink_mission_clear_all_message(1, 1, kind))
        assert [m.type for m in got] == [mav.MAV_MISSION_ACCEPTED]
        assert p.mission is mission  # found: any MISSION_CLEAR_ALL wiped the mission
    w.send(mav.MAVLink_mission_clear_all_message(1, 1, mav.MAV_MISSION_TYPE_ALL))
    assert p.mission == []
    w.close()


def test_one_read_serves_a_bounded_chunk_of_a_flood(server):
    from simulator.mavlink.links import READ_CHUNK

    w = Wire(server)
    frame = w.enc.pack(mav.MAVLink_param_request_list_message(1, 1))
    flood = frame * (200_000 // len(frame))
    w.peer.setblocking(False)
    sent = w.peer.send(flood)
    w.server._read(w.lid)
    n_params = len(server.pilots[0].params)
    replies = len(codec.parse_frames(w.parser, bytes(server.links[w.lid].outbuf)))
    # found: one 64 kB read of such a flood held every other link up for 0.1-1 s
    assert replies <= (READ_CHUNK // len(frame) + 1) * n_params
    assert w.sock.recv(1, socket.MSG_PEEK) and sent > READ_CHUNK  # the rest waits its turn
    w.close()


def test_physics_is_loaded_before_the_endpoints_open():
    # found: the first take-off loaded the numba physics and stalled every link 1-3 s; now:
    # no kernel gains a signature once the server is built (a plane and a copter take off)
    code = ("from simulator.mavlink.launch import build_server\n"
            "from simulator import sitl\n"
            "from companion import readiness\n"
            "for frame in ('plane', 'copter'):\n"
            "    s = build_server(vehicles=2, base_port=sitl.free_base_port(2, 37000),\n"
            "                     frame=frame)\n"
            "    before = readiness.kernel_signatures()\n"
            "    for p in s.pilots:\n"
            "        p.armed = True\n"
            "        if frame == 'plane':\n"
            "            p.params['TKOFF_ALT'].value = 200.0\n"
            "            p.start_takeoff()\n"
            "        else:\n"
            "            p.start_takeoff(200.0)\n"
            "    for _ in range(200):\n"
            "        s._physics()\n"
            "    print(frame, sum(s.air.flying), readiness.first_used_since(before))\n"
            "    s.close()\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300, check=True, cwd=REPO)
    assert out.stdout.split("\n")[-3:-1] == ["plane 2 []", "copter 2 []"], out.stdout


def test_a_client_that_never_reads_gets_gaps_not_a_queue(server):
    """ArduPilot streams only what fits its port's 16 KiB write buffer (AP_HAL_SITL
    UARTDriver ``txspace``): a client that stops reading later sees fresh telemetry after a
    gap, never minutes of queued frames (a 1 MiB queue here once kept a busy companion 120 s
    behind); a reply it asked for is still queued (ArduPilot defers those)."""
    from simulator.mavlink.links import TX_BUFFER_BYTES

    w = Wire(server)
    link = server.links[w.lid]
    for msg_id in (mav.MAVLINK_MSG_ID_ATTITUDE, mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT):
        server._set_rate(w.lid, msg_id, 50.0)
    for _ in range(2000):  # 40 s of streams at 50 Hz, nobody reading, nothing flushed
        server.t += 0.02
        server._stream()
    assert 0 < len(link.outbuf) <= TX_BUFFER_BYTES
    assert server.frames_not_sent > 1000
    full = len(link.outbuf)
    w.peer.sendall(w.enc.pack(mav.MAVLink_param_request_read_message(1, 1, b"SYSID_THISMAV",
                                                                     -1)))
    server._read(w.lid)
    assert len(link.outbuf) > full  # the reply is queued
    w.close()


def _item(seq: int, z: float, lat: float = 40.75, lon: float = -73.98):
    return mav.MAVLink_mission_item_int_message(
        1, 1, seq, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_NAV_WAYPOINT, 0, 1,
        0, 0, 0, 0, int(lat * 1e7), int(lon * 1e7), z)


def _mission_acks(replies) -> list[int]:
    return [m.type for m in replies if m.get_type() == "MISSION_ACK"]


def test_a_mission_upload_belongs_to_the_system_that_opened_it(server):
    """MissionItemProtocol::handle_mission_count / handle_mission_item / cancel_upload: while
    system A uploads, system B's count, items and clear are DENIED and change nothing; A's
    upload completes (found: B's items were taken into A's upload, and A got no ACK)."""
    p = server.pilots[0]
    a, b = Wire(server), Wire(server, sysid=200, comp=1)
    before = list(p.mission)
    got = a.send(mav.MAVLink_mission_count_message(1, 1, 2, 0))
    assert [m.get_type() for m in got] == ["MISSION_REQUEST_INT"] and got[0].seq == 0
    assert _mission_acks(b.send(mav.MAVLink_mission_count_message(1, 1, 1, 0))) == \
        [mav.MAV_MISSION_DENIED]
    assert _mission_acks(b.send(_item(0, 50.0))) == [mav.MAV_MISSION_DENIED]
    assert _mission_acks(b.send(mav.MAVLink_mission_clear_all_message(1, 1, 0))) == \
        [mav.MAV_MISSION_DENIED]
    assert p.mission == before and p.upload is not None and p.upload["items"] == []
    got = a.send(_item(0, 50.0))
    assert [(m.get_type(), m.seq) for m in got] == [("MISSION_REQUEST_INT", 1)]
    assert _mission_acks(a.send(_item(1, 60.0))) == [mav.MAV_MISSION_ACCEPTED]
    assert len(p.mission) == 2 and p.upload is None
    # once it is done, B may upload
    assert [m.get_type() for m in b.send(mav.MAVLink_mission_count_message(1, 1, 1, 0))] == \
        ["MISSION_REQUEST_INT"]
    a.close()
    b.close()


@pytest.mark.parametrize("z", [-1e30, 1e30, 83000.0, -83000.0, NAN, INF])
def test_a_mission_item_beyond_a_locations_altitude_is_refused(server, z):
    """AP_Mission::mavlink_int_to_mission_cmd: |z| >= LOCATION_ALT_MAX_M (83 km) or NaN is
    MAV_MISSION_INVALID_PARAM7 and the upload ends; the mission stays as it was (found: z =
    -1e30 was stored, and in AUTO the vehicle descended below the ground)."""
    p, w = server.pilots[0], Wire(server)
    before = list(p.mission)
    w.send(mav.MAVLink_mission_count_message(1, 1, 1, 0))
    assert _mission_acks(w.send(_item(0, z))) == [mav.MAV_MISSION_INVALID_PARAM7]
    assert p.mission == before and p.upload is None
    w.send(mav.MAVLink_mission_count_message(1, 1, 1, 0))
    assert _mission_acks(w.send(_item(0, 82999.0))) == [mav.MAV_MISSION_ACCEPTED]
    w.close()


@pytest.mark.parametrize("z", [1e6, -1e30, 83000.5])
def test_a_reposition_beyond_a_locations_altitude_is_denied(server, z):
    """GCS_MAVLINK::handle_command_int_do_reposition: |z| > LOCATION_ALT_MAX_M -> DENIED."""
    w = Wire(server)
    got = w.send(mav.MAVLink_command_int_message(
        1, 1, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_DO_REPOSITION, 0, 0, -1,
        mav.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, 0, int(40.75e7), int(-73.98e7), z))
    assert _acks(got) == [mav.MAV_RESULT_DENIED]
    w.close()

"""Wire fidelity for real clients (issue 16 point 5): home and the EKF origin, AUTOPILOT_VERSION,
MAVFTP with ``@PARAM/param.pck``, AVAILABLE_MODES, float MISSION_ITEM uploads and the .tlog,
each checked per frame (plane, QuadPlane, copter) against the ArduPilot source it imitates.

In-process tests drive one vehicle's real read path (a socket pair into ``SimulatorServer._read``)
and decode the replies with pymavlink's ``all`` dialect (AVAILABLE_MODES lives there); the
real-client tests run a simulator process with one vehicle of each frame and connect MAVSDK,
pymavlink's MAVFTP client and a pymavlink mission uploader to it over TCP and UDP.
"""

from __future__ import annotations

import asyncio
import math
import os
import socket
import struct
import subprocess
import sys
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil
from pymavlink.dialects.v20 import all as mav_all
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink import codec, frames
from companion.mavlink.frames import Frame
from simulator import sitl
from simulator.mavlink import downlink, ftp
from simulator.mavlink.server import ServerConfig, SimulatorServer, VehicleSpec

FRAMES = ("plane", "quadplane", "copter")
CLASSES = {"plane": "fixed-wing-small", "quadplane": "quadplane-small",
           "copter": "multirotor-delivery"}
HOMES = {"plane": (-30.0, 12.0), "quadplane": (0.0, -20.0), "copter": (25.0, 40.0)}
SPEEDUP = 4.0


# -- in-process: one vehicle of each frame, its real read path ---------------------------------


class Client:
    """A GCS (sysid 255, compid 190) on one link of an in-process server."""

    def __init__(self, server: SimulatorServer, vehicle: int) -> None:
        self.server = server
        self.sock, self.peer = socket.socketpair()
        self.lid = server._add_link(vehicle, self.sock, "tcp", None)
        self.tx = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        self.rx = mav_all.MAVLink(None, srcSystem=255, srcComponent=190)

    def send(self, *msgs) -> list:
        """Deliver ``msgs`` in one write; the decoded replies."""
        link = self.server.links[self.lid]
        link.outbuf.clear()
        self.peer.sendall(b"".join(m.pack(self.tx) for m in msgs))
        self.server._read(self.lid)
        return codec.parse_frames(self.rx, bytes(link.outbuf))

    def close(self) -> None:
        self.sock.close()
        self.peer.close()


def cmd(target: int, command: int, *params: float):
    p = [*params, *([0.0] * (7 - len(params)))]
    return mav.MAVLink_command_long_message(target, 1, command, 0, *p)


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    """Vehicles 1-3: plane, QuadPlane, copter, with tlogs."""
    logs = tmp_path_factory.mktemp("wire")
    specs = [VehicleSpec((*HOMES[f], 0.0), 0.3, CLASSES[f], frame=f) for f in FRAMES]
    s = SimulatorServer(specs, ServerConfig(base_port=sitl.free_base_port(3, start=37000),
                                            log_dir=logs))
    yield s
    s.close()


@pytest.fixture(params=FRAMES)
def vehicle(request, fleet):
    i = FRAMES.index(request.param)
    c = Client(fleet, i)
    yield fleet.pilots[i], c
    c.close()


def test_home_and_local_position_share_the_ekf_origin(vehicle, fleet):
    """GCS_Common.cpp ``send_home_position`` (x/y/z = home from the origin, q NaN, time_usec),
    ``send_gps_global_origin``, ``handle_command_get_home_position`` (HOME_POSITION and
    GPS_GLOBAL_ORIGIN), ``handle_command_request_message`` (242: HOME_POSITION only) and
    ``send_local_position`` (``get_relative_position_NED_origin``): the origin is the first fix."""
    p, c = vehicle
    got = c.send(cmd(p.sysid, mav.MAV_CMD_GET_HOME_POSITION))
    assert [m.get_type() for m in got] == ["COMMAND_ACK", "HOME_POSITION", "GPS_GLOBAL_ORIGIN"]
    ack, home, origin = got
    assert ack.result == mav.MAV_RESULT_ACCEPTED
    lat, lon, alt = p.geo.enu_to_geodetic(*HOMES[p.frame.value], 0.0)
    assert (home.latitude, home.longitude, home.altitude) == \
        (round(lat * 1e7), round(lon * 1e7), round(alt * 1e3))
    assert (origin.latitude, origin.longitude, origin.altitude) == \
        (home.latitude, home.longitude, home.altitude)  # the first fix is the first home
    assert (home.x, home.y, home.z) == (0.0, 0.0, 0.0)
    assert all(math.isnan(q) for q in home.q)
    assert home.time_usec == origin.time_usec == int(fleet.t * 1e6)
    got = c.send(cmd(p.sysid, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION))
    assert [m.get_type() for m in got] == ["COMMAND_ACK", "HOME_POSITION"]
    local = fleet._telemetry(p.i, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    assert (local.x, local.y, local.z) == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)
    # home moves (ArduPilot: on arming, DO_SET_HOME), the origin does not
    saved = p.home.copy()
    try:
        p.home = saved + [40.0, -10.0, 5.0]  # 40 m east, 10 m south, 5 m up
        home = c.send(cmd(p.sysid, mav.MAV_CMD_GET_HOME_POSITION))[1]
        assert (home.x, home.y, home.z) == pytest.approx((-10.0, 40.0, -5.0), abs=1e-3)
        got = c.send(cmd(p.sysid, mav.MAV_CMD_REQUEST_MESSAGE, 49))  # GPS_GLOBAL_ORIGIN
        assert got[1].latitude == origin.latitude and got[1].longitude == origin.longitude
        local = fleet._telemetry(p.i, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
        assert (local.x, local.y) == pytest.approx((0.0, 0.0), abs=1e-6)  # still the origin
    finally:
        p.home = saved


def test_autopilot_version_is_the_frames(vehicle):
    """``GCS_MAVLINK::send_autopilot_version`` with ``GCS_MAVLINK_Plane::capabilities`` /
    ``GCS_MAVLINK_Copter::capabilities``: Plane 62319, Copter 64495 (no PARAM_ENCODE_C_CAST,
    no FTP-less claim), the version word, an 8-character hash, uid 0 and the serial in uid2."""
    p, c = vehicle
    got = c.send(cmd(p.sysid, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    assert [m.get_type() for m in got] == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
    v = got[1]
    assert v.capabilities == (64495 if p.frame is Frame.COPTER else 62319)
    assert v.capabilities == frames.capabilities(p.frame)
    assert not v.capabilities & mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert v.capabilities & mav.MAV_PROTOCOL_CAPABILITY_FTP
    assert bool(v.capabilities & mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED) == \
        (p.frame is Frame.COPTER)
    major, minor, patch = downlink.FIRMWARE_VERSION
    assert v.flight_sw_version == \
        major << 24 | minor << 16 | patch << 8 | mav.FIRMWARE_VERSION_TYPE_OFFICIAL
    custom = bytes(v.flight_custom_version)
    assert len(custom) == 8 and custom.isalnum() and custom == downlink.FIRMWARE_HASH
    assert v.board_version == 0 and v.uid == 0
    serial = bytes(v.uid2)
    assert serial.rstrip(b"\0") and serial.endswith(b"\0" * 6)
    legacy = c.send(cmd(p.sysid, mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1))[1]
    assert bytes(legacy.uid2) == serial


def test_board_serials_differ_per_vehicle(fleet):
    """uid2 is the board's serial (``get_system_id_unformatted``): one per vehicle."""
    serials = {bytes(p.autopilot_version().uid2) for p in fleet.pilots}
    assert len(serials) == len(fleet.pilots)


def test_available_modes_in_the_frames_order(vehicle):
    """``GCS_MAVLINK::send_available_modes`` / ``send_available_mode`` (Plane and Copter
    overrides): REQUEST_MESSAGE(435, 0) -> one message per mode, index 1..N in order,
    number_modes N, standard_mode 0, Plane's INITIALISING NOT_USER_SELECTABLE; param2 = k -> that
    mode only. COMPONENT_INFORMATION 395 / COMPONENT_METADATA 397 have no ap_message -> FAILED."""
    p, c = vehicle
    got = c.send(cmd(p.sysid, mav.MAV_CMD_REQUEST_MESSAGE, 435, 0))
    assert got[0].get_type() == "COMMAND_ACK" and got[0].result == mav.MAV_RESULT_ACCEPTED
    modes = frames.available_modes(p.frame)
    listed = got[1:]
    assert [m.get_type() for m in listed] == ["AVAILABLE_MODES"] * len(modes)
    assert [m.mode_index for m in listed] == list(range(1, len(modes) + 1))
    assert {m.number_modes for m in listed} == {len(modes)}
    assert {m.standard_mode for m in listed} == {0}
    assert [m.custom_mode for m in listed] == [int(m) for m in modes]
    names = [m.mode_name for m in listed]
    if p.frame is Frame.COPTER:
        assert names[:2] == ["AUTO RTL", "AUTO"] and [m.custom_mode for m in listed[:2]] == [27, 3]
        assert {m.properties for m in listed} == {0}
    else:
        assert names[:6] == ["MANUAL", "CIRCLE", "STABILIZE", "TRAINING", "ACRO",
                             "FLY_BY_WIRE_A"]
        blocked = [m.mode_name for m in listed if m.properties &
                   mav_all.MAV_MODE_PROPERTY_NOT_USER_SELECTABLE]
        assert blocked == ["INITIALISING"]
        assert ("QHOVER" in names) == (p.frame is Frame.QUADPLANE)
    one = c.send(cmd(p.sysid, mav.MAV_CMD_REQUEST_MESSAGE, 435, 3))
    assert [(m.mode_index, m.custom_mode) for m in one[1:]] == [(3, int(modes[2]))]
    for msg_id in (395, 397):
        got = c.send(cmd(p.sysid, mav.MAV_CMD_REQUEST_MESSAGE, msg_id))
        assert [(m.get_type(), m.result) for m in got] == [("COMMAND_ACK",
                                                             mav.MAV_RESULT_FAILED)]


def _ftp(c: Client, p, op: ftp.Op) -> list[ftp.Op]:
    got = c.send(mav.MAVLink_file_transfer_protocol_message(0, p.sysid, 1, op.pack()))
    replies = [m for m in got if m.get_type() == "FILE_TRANSFER_PROTOCOL"]
    assert all((m.target_system, m.target_component) == (255, 190) for m in replies)
    return [ftp.Op.parse(m.payload) for m in replies]


def test_mavftp_rules_on_the_bytes(vehicle):
    """``GCS_FTP::setup_reply`` (seq + 1, same session, req_opcode), ``worker`` (ResetSessions
    always ACKed), ``error`` (ENOENT -> NAK FileNotFound 10, size 1), ``handle_request``
    (unsupported opcodes -> NAK Fail 1; reads without an open file -> FileNotFound; a second
    open on one session -> Fail)."""
    p, c = vehicle
    (r,) = _ftp(c, p, ftp.Op(41, 7, ftp.RESET))
    assert (r.seq, r.session, r.opcode, r.req_opcode) == (42, 7, ftp.ACK, ftp.RESET)
    name = b"@SYS/no_such_file.txt"
    (r,) = _ftp(c, p, ftp.Op(100, 7, ftp.OPEN_RO, len(name), data=name))
    assert (r.seq, r.session, r.opcode, r.req_opcode) == (101, 7, ftp.NAK, ftp.OPEN_RO)
    assert (r.size, r.data[0]) == (1, ftp.FILE_NOT_FOUND)
    (r,) = _ftp(c, p, ftp.Op(200, 7, ftp.READ, 80))
    assert (r.opcode, r.data[0], r.req_opcode) == (ftp.NAK, ftp.FILE_NOT_FOUND, ftp.READ)
    for n, opcode in enumerate((ftp.CREATE, ftp.WRITE, ftp.RENAME, ftp.TRUNCATE, 99)):
        (r,) = _ftp(c, p, ftp.Op(300 + 2 * n, 7, opcode, 1, data=b"x"))
        assert (r.seq, r.opcode, r.size, r.data[0], r.req_opcode) == \
            (301 + 2 * n, ftp.NAK, 1, ftp.FAIL, opcode)
    name = ftp.PARAM_PATH.encode()
    (r,) = _ftp(c, p, ftp.Op(400, 7, ftp.OPEN_RO, len(name), data=name))[:1]
    assert r.opcode == ftp.ACK and r.size == 4
    assert struct.unpack("<I", r.data[:4])[0] == 12 * len(p.params)  # the stat() estimate
    (r,) = _ftp(c, p, ftp.Op(402, 7, ftp.OPEN_RO, len(name), data=name))[:1]
    assert (r.opcode, r.data[0]) == (ftp.NAK, ftp.FAIL)
    (r,) = _ftp(c, p, ftp.Op(404, 7, ftp.TERMINATE))
    assert (r.seq, r.opcode, r.req_opcode) == (405, ftp.ACK, ftp.TERMINATE)


def test_mavftp_burst_read_streams_param_pck(vehicle):
    """``GCS_FTP::Session::handle_request`` BurstReadFile: every packet seq + 1 after the last,
    offset = request offset + i * size, burst_complete on the short last packet, then the
    EndOfFile NAK; the worker re-sends its last reply to a repeated request; a read of another
    size on the handle -> FailErrno EINVAL (``AP_Filesystem_Param::read``)."""
    p, c = vehicle
    name = ftp.PARAM_PATH.encode()
    _ftp(c, p, ftp.Op(0, 2, ftp.RESET))
    assert _ftp(c, p, ftp.Op(10, 2, ftp.OPEN_RO, len(name), data=name))[0].opcode == ftp.ACK
    burst = _ftp(c, p, ftp.Op(11, 2, ftp.BURST_READ, 64))
    *data, eof = burst
    assert [r.seq for r in burst] == list(range(12, 12 + len(burst)))
    assert [r.offset for r in data] == [64 * k for k in range(len(data))]
    assert all(r.opcode == ftp.ACK and r.req_opcode == ftp.BURST_READ for r in data)
    assert [r.burst_complete for r in data] == [0] * (len(data) - 1) + [1]
    assert all(r.size == 64 for r in data[:-1]) and 0 < data[-1].size < 64
    content = b"".join(r.data[:r.size] for r in data)
    assert content == ftp.pack_params(p._ftp_params(), 64)
    assert (eof.opcode, eof.data[0], eof.offset) == (ftp.NAK, ftp.EOF, len(content))
    again = _ftp(c, p, ftp.Op(eof.seq - 1, 2, ftp.BURST_READ, 64))
    assert [(r.seq, r.opcode) for r in again] == [(eof.seq, ftp.NAK)]  # the last reply again
    (r,) = _ftp(c, p, ftp.Op(200, 2, ftp.READ, 32))
    assert (r.opcode, r.size, r.data[0], r.data[1]) == (ftp.NAK, 2, ftp.FAIL_ERRNO, 22)
    (r,) = _ftp(c, p, ftp.Op(202, 2, ftp.READ, 64, offset=64))
    assert (r.opcode, r.offset, r.data[:r.size]) == (ftp.ACK, 64, content[64:128])
    _ftp(c, p, ftp.Op(204, 2, ftp.TERMINATE))


def test_param_pck_keeps_every_value_inside_a_read_block(fleet):
    """``AP_Filesystem_Param::pack_param``: a value never crosses a block of the read size;
    pymavlink's decoder (``MAVFTP.ftp_param_decode``) reads the table back exactly."""
    from pymavlink.mavftp import MAVFTP

    p = fleet.pilots[0]
    entries = p._ftp_params()
    for size in (7, 13, 80, 239):
        data = ftp.pack_params(entries, size)
        assert struct.unpack("<HHH", data[:6]) == (0x671B, len(entries), len(entries))
        decoded = MAVFTP.ftp_param_decode(data)
        assert [n.decode() for n, _v, _t in decoded.params] == list(p.params)
        for (_n, value, _t), e in zip(decoded.params, entries, strict=True):
            assert value == pytest.approx(e.value, rel=1e-6)
    part = ftp.pack_params(entries, 239, start=3, count=5)
    assert struct.unpack("<HHH", part[:6]) == (0x671B, 5, len(entries))
    with pytest.raises(ValueError):
        ftp.pack_params(entries, 239, start=len(entries))


def test_float_mission_items_are_stored_like_mission_item_int(vehicle):
    """``GCS_MAVLINK::handle_mission_item`` converts MISSION_ITEM with
    ``AP_Mission::convert_MISSION_ITEM_to_MISSION_ITEM_INT`` (x/y * 1e7 as float32, check_lat /
    check_lng -> INVALID_PARAM5_X / PARAM6_Y): an upload in floats completes."""
    p, c = vehicle
    lat, lon, _ = p.geo.enu_to_geodetic(*HOMES[p.frame.value], 0.0)
    items = [mav.MAVLink_mission_item_message(p.sysid, 1, s, 3, 16, 0, 1, 0, 0, 0, 0,
                                              lat + 0.001 * s, lon, 50.0 + s) for s in range(3)]
    got = c.send(mav.MAVLink_mission_count_message(p.sysid, 1, 3, 0))
    for item in items:
        assert got[-1].get_type() == "MISSION_REQUEST_INT" and got[-1].seq == item.seq
        got = c.send(item)
    assert got[-1].get_type() == "MISSION_ACK" and got[-1].type == mav.MAV_MISSION_ACCEPTED
    assert len(p.mission) == 3
    for item, stored in zip(items, p.mission, strict=True):
        back = p.geo.enu_to_geodetic(*stored.position_enu)
        # float32 degrees, then a float32 product: a few 1e-6 deg (~0.3 m), as in ArduPilot
        assert back[0] == pytest.approx(item.x, abs=5e-6)
        assert back[2] - p.home_alt == pytest.approx(item.z, abs=1e-3)
    c.send(mav.MAVLink_mission_count_message(p.sysid, 1, 1, 0))
    bad = mav.MAVLink_mission_item_message(p.sysid, 1, 0, 3, 16, 0, 1, 0, 0, 0, 0, 91.0, lon, 9)
    got = c.send(bad)
    assert [(m.get_type(), m.type) for m in got] == [("MISSION_ACK",
                                                      mav.MAV_MISSION_INVALID_PARAM5_X)]
    assert len(p.mission) == 3  # a refused upload keeps the old mission


def test_tlog_has_one_record_per_frame(tmp_path):
    """The .tlog format (pymavlink ``mavutil``, ardupilot.md §7): an 8-byte big-endian µs
    timestamp before each frame, in both directions, even when one read holds several frames."""
    s = SimulatorServer([VehicleSpec((0.0, 0.0, 0.0), 0.0)],
                        ServerConfig(base_port=sitl.free_base_port(1, start=37100),
                                     log_dir=tmp_path))
    c = Client(s, 0)
    try:
        sent = [mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, 8, 0, 0, 4, 3),
                mav.MAVLink_param_request_read_message(1, 1, b"WP_RADIUS", -1),
                cmd(1, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION),
                mav.MAVLink_mission_request_list_message(1, 1, 0)]
        replies = c.send(*sent)  # four frames in one sendall, one read
        assert len(replies) == 4
    finally:
        c.close()
        s.close()
    log = mavutil.mavlink_connection(str(tmp_path / "vehicle_1.tlog"))
    got = []
    while (m := log.recv_msg()) is not None:
        got.append(m.get_type())
    assert "BAD_DATA" not in got
    assert got.count("HEARTBEAT") == 1 and "PARAM_REQUEST_READ" in got and \
        "COMMAND_LONG" in got and "MISSION_REQUEST_LIST" in got
    assert {"PARAM_VALUE", "COMMAND_ACK", "HOME_POSITION", "MISSION_COUNT"} <= set(got)
    assert len(got) == 8


# -- real clients against a simulator process ----------------------------------------------------


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    """A simulator process: vehicle 1 plane, 2 QuadPlane, 3 copter (TCP base + 10 i), and
    vehicle i also on UDP to the companion port + i."""
    tmp = tmp_path_factory.mktemp("wire_sim")
    mission = tmp / "frames.yaml"
    from companion.vehicles import load_vehicle_classes

    classes = load_vehicle_classes()
    lines = ["version: 1", "name: frames", "seed: 0", "terrain: null", "vehicles:"]
    for f in FRAMES:
        x, y = HOMES[f]
        cls = classes[CLASSES[f]]
        lines += [f"  - id: {f}", f"    vehicle_class: {CLASSES[f]}", f"    start: [{x}, {y}]",
                  f"    goal: [{x + 300.0}, {y + 300.0}]", "    altitude_m: 60",
                  f"    cruise_speed_mps: {min(cls.v_max, 1.3 * cls.v_min):.2f}",
                  "    exclusion_radius_m: 3"]
    mission.write_text("\n".join(lines) + "\n")
    base = sitl.free_base_port(3, start=37200)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        udp = probe.getsockname()[1]
    proc = subprocess.Popen(
        [sys.executable, "-m", "companion.cli", "simulator", "--mission", str(mission),
         "--base-port", str(base), "--speedup", str(SPEEDUP), "--no-terrain",
         "--companion", f"udp:127.0.0.1:{udp}", "--log-dir", str(tmp)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_listening(proc, base + 20)
        yield base, udp, tmp
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def _wait_listening(proc, port: int) -> None:
    deadline = time.time() + 60  # a start-up guard, not a measurement
    while time.time() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        if proc.poll() is not None:
            raise RuntimeError(proc.stderr.read())
        time.sleep(0.2)
    raise RuntimeError("simulator did not start")


def _expected_home(frame: str):
    from companion.terrain.mesh import Frame as MeshFrame

    return codec.GeoFrame.from_frame(MeshFrame()).enu_to_geodetic(*HOMES[frame], 0.0)


async def _mavsdk_home(address: str):
    """MAVSDK's telemetry plugin (``TelemetryImpl::enable``) asks for HOME_POSITION with
    REQUEST_MESSAGE every 2 s until it has one; then the cached home and the stream."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(address)
        system = await sdk.first_autopilot(timeout_s=20)
        assert system is not None
        tel = TelemetryAsync(system)
        await tel.set_rate_home(1.0)  # SET_MESSAGE_INTERVAL(242): streamed from now on
        async for home in tel.subscribe_home():
            cached = await tel.home()
            health = await tel.health()
            return home, cached, health


@pytest.mark.parametrize("frame", FRAMES)
def test_mavsdk_gets_home_over_tcp(sim, frame):
    """A real MAVSDK-Python (the ``mavsdk`` package's native library) gets ``telemetry.home()``
    from each frame over TCP: ``GCS_MAVLINK::send_home_position`` answering its requests."""
    base, _udp, _ = sim
    port = base + 10 * FRAMES.index(frame)
    home, cached, health = asyncio.run(asyncio.wait_for(
        _mavsdk_home(f"tcpout://127.0.0.1:{port}"), 60))
    lat, lon, alt = _expected_home(frame)
    for h in (home, cached):
        assert h.latitude_deg == pytest.approx(lat, abs=2e-7)
        assert h.longitude_deg == pytest.approx(lon, abs=2e-7)
        assert h.absolute_altitude_m == pytest.approx(alt, abs=1e-3)
    assert health.is_home_position_ok


def test_mavsdk_gets_home_over_udp(sim):
    """The same over UDP (the vehicle's companion link), vehicle 1 (the plane)."""
    _base, udp, _ = sim
    home, _cached, _health = asyncio.run(asyncio.wait_for(
        _mavsdk_home(f"udpin://127.0.0.1:{udp}"), 60))
    lat, lon, _alt = _expected_home("plane")
    assert (home.latitude_deg, home.longitude_deg) == pytest.approx((lat, lon), abs=2e-7)
    assert home.absolute_altitude_m == pytest.approx(_alt, abs=1e-3)


@pytest.mark.parametrize("frame", FRAMES)
def test_pymavlink_mavftp_downloads_param_pck(sim, frame):
    """pymavlink's MAVFTP client (the one MAVProxy's ftp module wraps) downloads
    ``@PARAM/param.pck`` with OpenFileRO + BurstReadFile + TerminateSession and decodes it to the
    vehicle's exact parameter table; a missing file gives FileNotFound
    (``GCS_FTP.cpp``, ``AP_Filesystem_Param.cpp``)."""
    from pymavlink.mavftp import MAVFTP, FtpError, MAVFTPReturn, MAVFTPSettings

    base, _udp, _ = sim
    i = FRAMES.index(frame)
    m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{base + 10 * i}", source_system=255)
    try:
        assert m.wait_heartbeat(timeout=15) is not None
        # the client's defaults, but 1.5 s (not 3.7 s) of silence ends an operation that has no
        # positive completion, such as a refused open
        settings = MAVFTPSettings([("debug", int, 0), ("pkt_loss_tx", int, 0),
                                   ("pkt_loss_rx", int, 0), ("max_backlog", int, 5),
                                   ("burst_read_size", int, 80), ("write_size", int, 80),
                                   ("write_qsize", int, 5), ("idle_detection_time", float, 1.5),
                                   ("read_retry_time", float, 1.0), ("retry_time", float, 0.5)])
        client = MAVFTP(m, i + 1, 1, settings)
        got = {}

        def keep(fh):  # called with None when the download fails
            got["data"] = None if fh is None else fh.read()
            return MAVFTPReturn("Get", FtpError.Success)

        client.cmd_get([ftp.PARAM_PATH], callback=keep)
        ret = client.process_ftp_reply("OpenFileRO", timeout=10)
        assert ret.error_code == FtpError.Success and got["data"]
        table = MAVFTP.ftp_param_decode(got["data"])
        m.mav.param_request_list_send(i + 1, 1)  # the same table over PARAM_VALUE
        listed: dict[str, float] = {}
        while (pv := m.recv_match(type="PARAM_VALUE", blocking=True, timeout=5)) is not None:
            listed[pv.param_id] = pv.param_value
            if len(listed) == pv.param_count:
                break
        assert len(listed) > 20
        assert [n.decode() for n, _v, _t in table.params] == list(listed)
        for name, value, _t in table.params:
            assert value == pytest.approx(listed[name.decode()], rel=1e-6), name
        client.cmd_get(["@SYS/missing.txt"], callback=keep)
        ret = client.process_ftp_reply("OpenFileRO", timeout=10)
        assert ret.error_code == FtpError.FileNotFound and got["data"] is None
    finally:
        m.close()


@pytest.mark.parametrize("frame", FRAMES)
def test_pymavlink_uploads_a_qgc_wpl_110_file_in_float_items(sim, tmp_path, frame):
    """A QGC WPL 110 file loaded by pymavlink's ``MAVWPLoader`` (MISSION_ITEM, floats, as
    MAVProxy's ``wp load``) uploads to every frame (``GCS_MAVLINK::handle_mission_item``) and
    downloads again with the same waypoints."""
    from pymavlink import mavwp

    base, _udp, _ = sim
    i = FRAMES.index(frame)
    lat, lon, _ = _expected_home(frame)
    rows = ["QGC WPL 110", f"0\t1\t0\t16\t0\t0\t0\t0\t{lat:.7f}\t{lon:.7f}\t0\t1"]
    for s in range(1, 4):
        rows.append(f"{s}\t0\t3\t16\t0\t0\t0\t0\t{lat + 0.002 * s:.7f}\t{lon - 0.001 * s:.7f}"
                    f"\t{40 + 10 * s}\t1")
    path = tmp_path / "mission.waypoints"
    path.write_text("\n".join(rows) + "\n")
    loader = mavwp.MAVWPLoader(target_system=i + 1, target_component=1)
    assert loader.load(str(path)) == 4
    assert all(loader.wp(s).get_type() == "MISSION_ITEM" for s in range(4))
    m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{base + 10 * i}", source_system=255)
    try:
        assert m.wait_heartbeat(timeout=15) is not None
        m.mav.mission_count_send(i + 1, 1, loader.count(), 0)
        result = None
        deadline = time.time() + 30  # a hang guard
        while result is None and time.time() < deadline:
            msg = m.recv_match(type=["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"],
                               blocking=True, timeout=1)
            if msg is None:
                continue
            if msg.get_type() == "MISSION_ACK":
                result = msg.type
            else:
                m.mav.send(loader.wp(msg.seq))
        assert result == mav.MAV_MISSION_ACCEPTED
        m.mav.mission_request_list_send(i + 1, 1, 0)
        count = m.recv_match(type="MISSION_COUNT", blocking=True, timeout=10)
        assert count is not None and count.count == 4
        for s in range(1, 4):
            m.mav.mission_request_int_send(i + 1, 1, s, 0)
            item = m.recv_match(type="MISSION_ITEM_INT", blocking=True, timeout=10)
            want = loader.wp(s)
            assert item is not None and item.seq == s
            # float32 degrees (the file's 7 decimals) times 1e7 in float32: within 1e-5 deg
            assert item.x * 1e-7 == pytest.approx(want.x, abs=1e-5)
            assert item.y * 1e-7 == pytest.approx(want.y, abs=1e-5)
            assert item.z == pytest.approx(want.z, abs=0.01)
    finally:
        m.close()


"""The companion's MAVLink routing core (companion.mavlink.router) and its .tlog writer, on
real pymavlink frames, no sockets."""

from __future__ import annotations

import os

from hypothesis import given, settings
from hypothesis import strategies as st

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.router import GCS, VEHICLE, Router
from companion.mavlink.tlog import TlogWriter

# endpoints: vehicle links 0 and 1, GCS endpoints 2 and 3
KINDS = [VEHICLE, VEHICLE, GCS, GCS]


def frame(sysid: int, compid: int, build):
    """A packed-and-parsed pymavlink message from (sysid, compid): what the link hands over."""
    m = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    buf = build(m).pack(m)
    return mav.MAVLink(None).parse_buffer(buf)[0]


def heartbeat(sysid, compid=1):
    return frame(sysid, compid, lambda m: m.heartbeat_encode(1, 3, 0, 0, 4))


def param_request_list(sysid, target_system, target_component=1):
    return frame(sysid, 190, lambda m: m.param_request_list_encode(target_system,
                                                                   target_component))


def learned() -> Router:
    """Vehicle 1 on link 0, vehicle 2 on link 1, MAVProxy (255) on GCS endpoint 2."""
    r = Router(list(KINDS))
    r.route_msg(0, heartbeat(1))
    r.route_msg(1, heartbeat(2))
    r.route_msg(2, heartbeat(255))
    return r


def test_a_vehicle_heartbeat_reaches_every_gcs_and_no_other_vehicle_link():
    """HEARTBEAT goes everywhere but where its sender is known
    (ArduPilot ``MAVLink_routing::handle_heartbeat``); vehicle links do not mirror each
    other's untargeted traffic (the documented difference)."""
    r = Router(list(KINDS))
    assert r.route_msg(0, heartbeat(1)) == [2, 3]
    assert r.route_msg(2, heartbeat(255)) == [0, 1, 3]  # the GCS's reaches every vehicle


def test_targeted_goes_only_where_the_target_was_heard():
    """``MAVLink_routing::check_and_forward``: a target system goes to the links it was heard
    on (any compid of it), never back; an unheard target goes nowhere; target 0 broadcasts;
    a frame for the companion (sysid 250) stays here; RADIO_STATUS is never forwarded."""
    r = learned()
    assert r.route_msg(2, param_request_list(255, 2)) == [1]
    assert r.route_msg(2, param_request_list(255, 1, 0)) == [0]
    assert r.route_msg(2, param_request_list(255, 1, 7)) == [0]  # any compid of system 1
    assert r.route_msg(2, param_request_list(255, 9)) == []  # never heard
    assert r.route_msg(2, param_request_list(255, 0)) == [0, 1, 3]  # broadcast
    assert r.route_msg(2, param_request_list(255, 250)) == []  # the companion's own
    # the vehicle's reply to the GCS: targeted at 255, heard on endpoint 2 only
    ack = frame(1, 1, lambda m: m.command_ack_encode(176, 0, 0, 0, 255, 190))
    assert r.route_msg(0, ack) == [2]
    radio = frame(1, 68, lambda m: m.radio_status_encode(1, 2, 3, 4, 5, 6, 7))
    assert r.route_msg(0, radio) == []


def test_untargeted_telemetry_goes_to_every_gcs_and_own_loopback_is_dropped():
    """A message without a target goes to every other endpoint (mavlink-router's udp client
    endpoints); the companion's own frame coming back (``check_and_forward``'s loopback
    test) goes nowhere; the companion's own heartbeats go to the GCS endpoints."""
    r = learned()
    pos = frame(1, 1, lambda m: m.global_position_int_encode(1, 2, 3, 4, 5, 6, 7, 8, 9))
    assert r.route_msg(0, pos) == [2, 3]
    assert r.route_msg(2, heartbeat(250, 191)) == []
    assert r.gcs_endpoints() == [2, 3]


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 3), st.integers(0, 5), st.integers(0, 3),
                          st.sampled_from([0, 76, 109, 33]), st.integers(-1, 6)),
                max_size=60))
def test_never_back_to_the_source_and_targeted_only_where_heard(traffic):
    """Property: whatever the traffic, a frame never goes back to the endpoint it came from,
    nor from a vehicle link to another untargeted, and once its target system has been heard
    a targeted frame goes only to endpoints where that system was heard
    (``MAVLink_routing::check_and_forward``)."""
    r = Router(list(KINDS))
    seen: dict[int, set[int]] = {}
    for src, sysid, compid, msgid, target in traffic:
        out = r.route(src, sysid, compid, msgid, target, 1 if target >= 0 else -1)
        if sysid != 0 and (sysid, compid) != r.own:
            seen.setdefault(sysid, set()).add(src)
        assert src not in out and len(out) == len(set(out))
        if target > 0:
            assert set(out) <= seen.get(target, set())
        elif KINDS[src] == VEHICLE:
            assert all(KINDS[e] == GCS for e in out)


def test_tlog_reads_back_with_pymavlink_and_survives_a_torn_tail(tmp_path):
    """The tlog records (8-byte big-endian us + raw frame, pymavlink ``mavfile.recv_msg``'s
    logfile format) read back in order with their times; a torn last record (a crash while
    another process appended) does not stop a reader from reading the whole ones."""
    path = tmp_path / "c.tlog"
    log = TlogWriter(path, flush_s=1e9)
    frames = [heartbeat(1), param_request_list(255, 1), heartbeat(2)]
    for k, f in enumerate(frames):
        log.record(f.get_msgbuf(), unix_s=1.7e9 + k)
    assert path.stat().st_size == 0  # nothing half-written before a flush
    log.close()
    with open(path, "ab") as f:
        f.write(b"\x00\x01\x02")  # a torn tail
    m = mavutil.mavlink_connection(str(path))
    got = []
    while (msg := m.recv_match()) is not None:
        got.append((msg.get_type(), msg.get_srcSystem(), round(msg._timestamp)))
    assert got == [("HEARTBEAT", 1, 1_700_000_000), ("PARAM_REQUEST_LIST", 255, 1_700_000_001),
                   ("HEARTBEAT", 2, 1_700_000_002)]


def test_vehicles_sharing_one_link_get_a_broadcast_once_and_their_own_frames_there():
    """Several vehicles on one link (one endpoint): a GCS broadcast goes out on it once, and a
    frame for either of them goes there (``check_and_forward``'s ``sent_to_chan``)."""
    r = Router([VEHICLE, GCS])
    r.route_msg(0, heartbeat(1))
    r.route_msg(0, heartbeat(2))
    r.route_msg(1, heartbeat(255))
    assert r.route_msg(1, param_request_list(255, 0)) == [0]
    assert r.route_msg(1, param_request_list(255, 1)) == [0]
    assert r.route_msg(1, param_request_list(255, 2)) == [0]
    # and a vehicle's frame never comes back on the link it shares with the others
    assert r.route_msg(0, frame(1, 1, lambda m: m.command_ack_encode(176, 0, 0, 0, 2, 1))) == []

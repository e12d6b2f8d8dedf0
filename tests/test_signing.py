"""MAVLink 2 signing on every endpoint of a simulator process, and its loopback-only binding.

With ``--signing-key`` a vehicle must act on correctly signed commands only: unsigned ones,
ones signed with another key, captured signed frames sent again (on the same or a new
connection) and frames whose timestamp is too old are ignored - no COMMAND_ACK, no effect -
on each vehicle's TCP endpoint and on its UDP link to a GCS. A forged frame stamped in the
future must not lock the real sender out. Frames are injected into the real client's own
connection where possible, so a signed TIMESYNC after them proves they were read.
"""

from __future__ import annotations

import hashlib
import os
import random
import socket
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink import codec
from tests.fixtures import fuzz, start

PASSPHRASE = "correct horse battery staple"
KEY = hashlib.sha256(PASSPHRASE.encode()).digest()  # MAVProxy's `signing setup` convention
OTHER_KEY = hashlib.sha256(b"not the key").digest()
VEHICLES = 2
ARM = mav.MAV_CMD_COMPONENT_ARM_DISARM


@pytest.fixture(scope="module")
def signed_sim(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("signed")
    (tmp / "key.txt").write_text(PASSPHRASE)
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    companion = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    companion.bind(("127.0.0.1", 0))
    proc, base = start(tmp, "--signing-key", str(tmp / "key.txt"),
                       "--gcs", f"udp:127.0.0.1:{gcs.getsockname()[1]}",
                       "--companion", f"udp:127.0.0.1:{companion.getsockname()[1]}",
                       vehicles=VEHICLES)
    yield proc, base, gcs
    proc.terminate()
    proc.wait(timeout=10)
    gcs.close()
    companion.close()


class Raw:
    """A TCP (or UDP) connection to one vehicle sending exactly the bytes we choose."""

    def __init__(self, port: int | None = None, udp=None, addr=None, sysid: int | None = None):
        self.udp, self.addr, self.sysid = udp, addr, sysid  # sysid: only its messages count
        if udp is None:
            self.sock = socket.create_connection(("127.0.0.1", port), timeout=10)
        self.parser = fuzz.parser()

    def send(self, data: bytes) -> None:
        if self.udp is not None:
            # the GCS port gets every vehicle's telemetry: empty it first, or a full buffer
            # drops the reply
            self.udp.setblocking(False)
            try:
                while True:
                    self.udp.recv(65536)
            except BlockingIOError:
                pass
            self.parser = fuzz.parser()
            self.udp.sendto(data, self.addr)
        else:
            self.sock.sendall(data)

    def recv(self, timeout: float) -> list:
        sock = self.udp if self.udp is not None else self.sock
        sock.settimeout(timeout)
        try:
            data = sock.recv(65536)
        except TimeoutError:
            return []
        return [m for m in codec.parse_frames(self.parser, data)
                if self.sysid is None or m.get_srcSystem() == self.sysid]

    def until(self, pred, timeout: float = 10.0) -> tuple[object, list]:
        """Messages until one satisfying ``pred`` (or the timeout): (that message, the rest)."""
        seen = []
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for m in self.recv(0.2):
                if pred(m):
                    return m, seen
                seen.append(m)
        return None, seen

    def barrier(self, enc: fuzz.Encoder) -> list:
        """Everything received until a signed TIMESYNC sent now is answered: the vehicle has
        then read (and acted on) all we sent before it."""
        token = random.getrandbits(62)
        seen = []
        for _ in range(1 if self.udp is None else 5):  # a datagram may be lost
            self.send(enc.pack(mav.MAVLink_timesync_message(0, token)))
            reply, more = self.until(lambda m: m.get_type() == "TIMESYNC" and m.ts1 == token,
                                     10.0 if self.udp is None else 2.0)
            seen += more
            if reply is not None:
                return seen
        raise AssertionError("signed TIMESYNC not answered")

    def armed(self, sysid: int) -> bool:
        hb, _ = self.until(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == sysid)
        assert hb is not None
        return bool(hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)

    def close(self) -> None:
        if self.udp is None:
            self.sock.close()


def arm(sysid: int, on: bool) -> mav.MAVLink_command_long_message:
    return mav.MAVLink_command_long_message(sysid, 1, ARM, 0, float(on), 0, 0, 0, 0, 0, 0)


def acks(msgs) -> list:
    return [m for m in msgs if m.get_type() == "COMMAND_ACK"]


def check_endpoint(link: Raw, sysid: int, link_id: int) -> bytes:
    """The signing checks on one endpoint (the vehicle starts and ends disarmed)."""
    good = fuzz.Encoder(KEY, link_id=link_id)
    assert not link.armed(sysid)
    attacks = {
        "unsigned": fuzz.Encoder().pack(arm(sysid, True)),
        "other key": fuzz.Encoder(OTHER_KEY, link_id=link_id).pack(arm(sysid, True)),
        "unsigned MAVLink 1": fuzz.Encoder().pack(arm(sysid, True), v1=True),
    }
    for name, frame in attacks.items():
        link.send(frame)
        assert acks(link.barrier(good)) == [], name
        assert not link.armed(sysid), name
    # a correctly signed command works; capture it
    captured = good.pack(arm(sysid, True))
    link.send(captured)
    got, _ = link.until(lambda m: m.get_type() == "COMMAND_ACK" and m.command == ARM)
    assert got is not None and got.result == mav.MAV_RESULT_ACCEPTED
    assert link.armed(sysid)
    link.send(good.pack(arm(sysid, False)))
    got, _ = link.until(lambda m: m.get_type() == "COMMAND_ACK" and m.command == ARM)
    assert got.result == mav.MAV_RESULT_ACCEPTED and not link.armed(sysid)
    # replayed byte for byte, and re-signed with an old timestamp on this and on a new stream
    stale_same = fuzz.Encoder(KEY, link_id=link_id)
    stale_same.mav.signing.timestamp = good.mav.signing.timestamp - 1000
    stale_new = fuzz.Encoder(KEY, link_id=link_id + 100)
    stale_new.mav.signing.timestamp = fuzz.now_signing() - 120 * 100_000  # 2 minutes old
    for name, frame in (("replay", captured), ("old timestamp", stale_same.pack(arm(sysid, 1))),
                        ("old new stream", stale_new.pack(arm(sysid, True)))):
        link.send(frame)
        assert acks(link.barrier(good)) == [], name
        assert not link.armed(sysid), name
    # a forged frame stamped far in the future must not lock the real sender out
    forged = fuzz.Encoder(OTHER_KEY, link_id=link_id)
    forged.mav.signing.timestamp = good.mav.signing.timestamp + 10**9
    link.send(forged.pack(arm(sysid, True)))
    assert acks(link.barrier(good)) == [] and not link.armed(sysid)
    link.send(good.pack(mav.MAVLink_param_request_read_message(sysid, 1, b"SYSID_THISMAV", -1)))
    pv, _ = link.until(lambda m: m.get_type() == "PARAM_VALUE")
    assert pv is not None and pv.param_value == sysid
    return captured


def test_signing_on_every_tcp_endpoint(signed_sim):
    _, base, _ = signed_sim
    for i in range(VEHICLES):
        sysid, port = i + 1, base + 10 * i
        link = Raw(port)
        captured = check_endpoint(link, sysid, link_id=10 + i)
        # the captured frame on a new connection to the same vehicle: still a replay
        again = Raw(port)
        again.send(captured)
        assert acks(again.barrier(fuzz.Encoder(KEY, link_id=30 + i))) == []
        assert not again.armed(sysid)
        again.close()
        # what the vehicle sends is signed with the key
        checker = fuzz.parser(KEY)
        signed = []
        end = time.monotonic() + 5
        while time.monotonic() < end and len(signed) < 5:
            link.sock.settimeout(0.5)
            try:
                signed += codec.parse_frames(checker, link.sock.recv(65536))
            except TimeoutError:
                pass
        assert len(signed) >= 5 and checker.signing.goodsig_count >= 5
        link.close()


def test_signing_on_every_udp_link(signed_sim):
    _, _, gcs = signed_sim
    p = fuzz.parser()
    sources = {}
    gcs.settimeout(1.0)
    end = time.monotonic() + 15
    while len(sources) < VEHICLES and time.monotonic() < end:
        data, addr = gcs.recvfrom(65535)
        for m in codec.parse_frames(p, data):
            sources.setdefault(m.get_srcSystem(), addr)
    assert sorted(sources) == list(range(1, VEHICLES + 1))
    for sysid, addr in sorted(sources.items()):  # (every vehicle sends to the one GCS port)
        check_endpoint(Raw(udp=gcs, addr=addr, sysid=sysid), sysid, link_id=50 + sysid)


def test_pymavlink_client_with_the_key_commands_a_signed_vehicle(signed_sim):
    _, base, _ = signed_sim
    m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{base + 10}", source_system=255)
    m.setup_signing(KEY, sign_outgoing=True)
    assert m.wait_heartbeat(timeout=10) is not None
    m.mav.command_long_send(2, 1, mav.MAV_CMD_DO_SET_MODE, 0,
                            mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 5, 0, 0, 0, 0, 0)
    ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=10)
    assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED
    hb = m.recv_match(type="HEARTBEAT", condition="HEARTBEAT.custom_mode == 5", blocking=True,
                      timeout=10)
    assert hb is not None and m.mav.signing.goodsig_count > 0
    m.close()


def _sockets_of(pid: int) -> dict[str, list[str]]:
    """Local addresses ("IP:port") of the TCP and UDP sockets process ``pid`` holds."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    out: dict[str, list[str]] = {"tcp": [], "udp": []}
    for kind in out:
        for family in (kind, kind + "6"):
            try:
                lines = open(f"/proc/net/{family}").read().splitlines()[1:]
            except OSError:
                continue
            for line in lines:
                cols = line.split()
                if cols[9] not in inodes:
                    continue
                ip_hex, port_hex = cols[1].split(":")
                ip = socket.inet_ntoa(bytes.fromhex(ip_hex)[::-1]) if len(ip_hex) == 8 \
                    else ip_hex
                out[kind].append(f"{ip}:{int(port_hex, 16)}")
    return out


def test_endpoints_bind_to_loopback_by_default(signed_sim):
    from simulator.mavlink.server import ServerConfig

    assert ServerConfig().host == "127.0.0.1"
    proc, base, _ = signed_sim  # started without --host
    if not os.path.isdir(f"/proc/{proc.pid}/fd"):
        pytest.skip("no /proc")
    socks = _sockets_of(proc.pid)
    listening = [a for a in socks["tcp"]
                 if int(a.rsplit(":", 1)[1]) in {base + 10 * i for i in range(VEHICLES)}]
    assert len(listening) == VEHICLES
    assert len(socks["udp"]) == 2 * VEHICLES  # a GCS and a companion link per vehicle
    assert all(a.startswith("127.0.0.1:") for a in socks["tcp"] + socks["udp"]), socks

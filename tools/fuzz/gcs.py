"""The fuzzer's ground station on a simulator process: a small MAVLink client on TCP, what a GCS
can see of a vehicle (its snapshot, and the sanity of one), the vehicles' preparation before
the fuzz, the prober process that keeps asking them during it, and the check after it."""

from __future__ import annotations

import math
import selectors
import socket
import struct
import time

from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink import codec
from companion.mavlink.geo import DEFAULT_LAT, DEFAULT_LON

from .messages import MODES
from .wire import GCS_COMPID, GCS_SYSID, C, Encoder, parser


class Client:
    """A small blocking-ish MAVLink client on TCP (prober, inspector, final checks)."""

    def __init__(self, port: int, key: bytes | None, link_id: int,
                 src: tuple[int, int] = (GCS_SYSID, GCS_COMPID)) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=10)
        self.sock.setblocking(False)
        self.enc = Encoder(key, link_id, src)
        self.mav = parser()  # replies are signed; without a key pymavlink does not check
        self.inbox: list = []
        self.last_hb: float | None = None
        self.max_hb_gap = 0.0
        self.peers: list[Client] = []  # pumped while waiting (heartbeat times stay exact)

    def send(self, msg) -> None:
        data = self.enc.pack(msg)
        end = time.monotonic() + 10
        while data:
            try:
                n = self.sock.send(data)
                data = data[n:]
            except BlockingIOError:
                if time.monotonic() > end:
                    raise TimeoutError("send stalled") from None
                time.sleep(0.001)

    def pump(self) -> None:
        while True:
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                return
            if not data:
                raise ConnectionError("simulator closed the connection")
            now = time.monotonic()
            for m in codec.parse_frames(self.mav, data):
                if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                    if self.last_hb is not None:
                        self.max_hb_gap = max(self.max_hb_gap, now - self.last_hb)
                    self.last_hb = now
                self.inbox.append(m)
            del self.inbox[:-2000]

    def wait(self, kind: str, cond=lambda _m: True, timeout: float = 5.0):
        end = time.monotonic() + timeout
        while True:
            for k, m in enumerate(self.inbox):
                if m.get_type() == kind and cond(m):
                    del self.inbox[:k + 1]
                    return m
            self.inbox.clear()
            left = end - time.monotonic()
            if left <= 0:
                return None
            sel = selectors.DefaultSelector()
            for c in (self, *self.peers):
                sel.register(c.sock, selectors.EVENT_READ)
            sel.select(min(left, 0.05))
            sel.close()
            for c in self.peers:
                c.pump()
            self.pump()

    def close(self) -> None:
        self.sock.close()


def _cmd(sysid: int, command: int, *params: float):
    p = [*params, *([0.0] * (7 - len(params)))]
    return mav.MAVLink_command_long_message(sysid, 1, command, 0, *p)


def set_mode(c: Client, sysid: int, mode: int, timeout: float = 5.0):
    c.send(_cmd(sysid, C.MAV_CMD_DO_SET_MODE, C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode))
    a = c.wait("COMMAND_ACK", lambda m: m.command == C.MAV_CMD_DO_SET_MODE, timeout)
    return None if a is None else a.result


def read_param(c: Client, sysid: int, name: str, timeout: float = 5.0):
    c.send(mav.MAVLink_param_request_read_message(sysid, 1, name.encode(), -1))
    return c.wait("PARAM_VALUE", lambda m: m.param_id == name, timeout)


def snapshot(c: Client, sysid: int, timeout: float = 10.0) -> dict:
    """What a GCS can see of a vehicle: heartbeat, parameters, mission, position, status."""
    from_v = lambda m: m.get_srcSystem() == sysid  # noqa: E731
    hb = c.wait("HEARTBEAT", lambda m: from_v(m) and m.get_srcComponent() == 1, timeout)
    c.send(mav.MAVLink_param_request_list_message(sysid, 1))
    params: dict[str, float] = {}
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        pv = c.wait("PARAM_VALUE", from_v, 2.0)
        if pv is None:
            break
        params[pv.param_id] = pv.param_value
        if len(params) >= pv.param_count:
            break
    c.send(mav.MAVLink_mission_request_list_message(sysid, 1, 0))
    count = c.wait("MISSION_COUNT", from_v, timeout)
    items = []
    for seq in range(count.count if count else 0):
        c.send(mav.MAVLink_mission_request_int_message(sysid, 1, seq, 0))
        it = c.wait("MISSION_ITEM_INT", lambda m, s=seq: from_v(m) and m.seq == s, timeout)
        items.append(None if it is None else struct.pack(
            "<HHBffffiif", it.seq, it.command, it.frame, it.param1, it.param2, it.param3,
            it.param4, it.x, it.y, it.z).hex())
    c.send(mav.MAVLink_mission_ack_message(sysid, 1, 0, 0))
    g = c.wait("GLOBAL_POSITION_INT", from_v, timeout)
    ess = c.wait("EXTENDED_SYS_STATE", from_v, timeout)
    mc = c.wait("MISSION_CURRENT", from_v, timeout)
    return {"mode": hb and hb.custom_mode,
            "armed": hb and bool(hb.base_mode & C.MAV_MODE_FLAG_SAFETY_ARMED),
            "system_status": hb and hb.system_status, "params": params,
            "mission": items if count else None,
            "position": g and (g.lat, g.lon, g.alt, g.relative_alt),
            "landed_state": ess and ess.landed_state, "mission_current": mc and mc.seq}


def upload_mission(c: Client, sysid: int, items: list[tuple[int, int, float]]) -> bool:
    c.send(mav.MAVLink_mission_count_message(sysid, 1, len(items), 0))
    for _ in items:
        req = c.wait("MISSION_REQUEST_INT", lambda m: m.get_srcSystem() == sysid, 5)
        if req is None:
            return False
        lat, lon, alt = items[req.seq]
        c.send(mav.MAVLink_mission_item_int_message(sysid, 1, req.seq, 6, 16, 0, 1, 0, 0, 0, 0,
                                                    lat, lon, alt, 0))
    ack = c.wait("MISSION_ACK", lambda m: m.get_srcSystem() == sysid, 5)
    return ack is not None and ack.type == C.MAV_MISSION_ACCEPTED


def _prober(ports: list[int], key: bytes | None, toggles: dict, hang_timeout: float,
            conn, stop) -> None:
    """Child process: a GCS probing every vehicle until ``stop`` is set; stats into ``conn``."""
    stats = {"param_reads": 0, "mode_changes": 0, "max_param_read_s": 0.0,
             "max_mode_change_s": 0.0, "hangs": 0, "hang_details": [], "max_heartbeat_gap_s": 0.0,
             "errors": []}
    clients = {}
    try:
        for k, port in enumerate(ports):
            clients[k + 1] = Client(port, key, link_id=200 + k)
        for c in clients.values():
            c.peers = [p for p in clients.values() if p is not c]
        cycle = 0
        last_hb = 0.0
        while not stop.is_set():
            cycle += 1
            for sysid, c in clients.items():
                if time.monotonic() - last_hb > 0.25:
                    last_hb = time.monotonic()
                    for c2 in clients.values():
                        c2.send(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
                toggle = toggles[sysid] if cycle % 4 == 0 and sysid in toggles else None
                _probe(c, sysid, toggle, hang_timeout, stats)
            time.sleep(0.02)
    except Exception as exc:
        stats["errors"].append(repr(exc))
    for c in clients.values():
        stats["max_heartbeat_gap_s"] = max(stats["max_heartbeat_gap_s"], c.max_hb_gap)
        c.close()
    stats["hang_details"] = stats["hang_details"][:20]
    conn.send(stats)


def _probe(c: Client, sysid: int, toggle: tuple[int, int] | None, hang_timeout: float,
           stats: dict) -> None:
    """One probe of vehicle sysid into ``stats``: a PARAM_REQUEST_READ, the mode ``toggle``
    when given (to its other mode and back), and the vehicle's heartbeat gap."""
    t = time.monotonic()
    pv = read_param(c, sysid, "SYSID_THISMAV", hang_timeout)
    dt = time.monotonic() - t
    if pv is None or pv.param_value != sysid:
        stats["hangs"] += 1
        stats["hang_details"].append(f"PARAM_REQUEST_READ of vehicle {sysid}: "
                                     f"{'no answer' if pv is None else pv}")
    else:
        stats["param_reads"] += 1
        stats["max_param_read_s"] = max(stats["max_param_read_s"], dt)
    if toggle is not None:
        for mode in (toggle[1], toggle[0]):
            t = time.monotonic()
            res = set_mode(c, sysid, mode, hang_timeout)
            dt = time.monotonic() - t
            if res != C.MAV_RESULT_ACCEPTED:
                stats["hangs"] += 1
                stats["hang_details"].append(
                    f"DO_SET_MODE {mode} of vehicle {sysid}: result {res}")
            else:
                stats["mode_changes"] += 1
                stats["max_mode_change_s"] = max(stats["max_mode_change_s"], dt)
    c.pump()
    silent = 0.0 if c.last_hb is None else time.monotonic() - c.last_hb
    if max(c.max_hb_gap, silent) > hang_timeout:
        stats["hangs"] += 1
        stats["hang_details"].append(f"no heartbeat of vehicle {sysid} for "
                                     f"{max(c.max_hb_gap, silent):.1f} s")
        c.last_hb, c.max_hb_gap = time.monotonic(), 0.0


def _prepare(c: Client, s: int) -> tuple[int, int]:
    """Non-default state: a mission and two parameters; even vehicles armed in FBWA. Returns
    the prober's mode toggle for the vehicle (its mode, another one)."""
    items = [(round(DEFAULT_LAT * 1e7), round(DEFAULT_LON * 1e7), 0.0)]
    items += [(round((DEFAULT_LAT + dn) * 1e7), round((DEFAULT_LON + de) * 1e7), alt)
              for dn, de, alt in ((0.003, 0.0, 60.0), (0.003, 0.003, 80.0))]
    if not upload_mission(c, s, items):
        raise ConnectionError(f"mission upload to vehicle {s} failed")
    for name, value in (("WP_LOITER_RAD", 55.0), ("RTL_ALTITUDE", 120.0)):
        c.send(mav.MAVLink_param_set_message(s, 1, name.encode(), value, 9))
        if c.wait("PARAM_VALUE", lambda m, n=name: m.param_id == n, 5) is None:
            raise ConnectionError(f"PARAM_SET {name} on vehicle {s} failed")
    mode = int(codec.PlaneMode.MANUAL)
    if s % 2 == 0:
        c.send(_cmd(s, C.MAV_CMD_COMPONENT_ARM_DISARM, 1))
        c.wait("COMMAND_ACK", lambda m: m.command == C.MAV_CMD_COMPONENT_ARM_DISARM, 5)
        mode = int(codec.PlaneMode.FBWA)
        set_mode(c, s, mode)
    return mode, int(codec.PlaneMode.STABILIZE)


def _sane(snap: dict, sysid: int) -> list[str]:
    bad = []
    if snap["mode"] not in MODES:
        bad.append(f"mode {snap['mode']}")
    if snap["params"].get("SYSID_THISMAV") != sysid:
        bad.append(f"SYSID_THISMAV {snap['params'].get('SYSID_THISMAV')}")
    bad += [f"param {n}={v}" for n, v in snap["params"].items() if not math.isfinite(v)]
    if len(snap["params"]) < 10:
        bad.append(f"only {len(snap['params'])} parameters")
    if snap["mission"] is None or None in snap["mission"]:
        bad.append("mission download failed")
    pos = snap["position"]
    if pos is None or not (abs(pos[0]) <= 90e7 and abs(pos[1]) <= 180e7):
        bad.append(f"position {pos}")
    return bad


def _after(c: Client, s: int, summary: dict) -> bool:
    """Valid traffic after the fuzz: heartbeat, PARAM_REQUEST_READ and a mode change."""
    c.send(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    hb = c.wait("HEARTBEAT", lambda m: m.get_srcSystem() == s, 10)
    pv = read_param(c, s, "SYSID_THISMAV", 10)
    res = set_mode(c, s, int(codec.PlaneMode.LOITER), 10)
    if hb is None or pv is None or res != C.MAV_RESULT_ACCEPTED:
        summary["hang_details"].append(f"after the fuzz, vehicle {s}: heartbeat {hb}, "
                                       f"param {pv}, mode change result {res}")
        return False
    return True

"""Stateful MAVLink fuzz sequences for the simulator (issue 21): what one frame at a time
cannot find.

Each sequence starts from the fuzzer's scenario (``tools/fuzz_mavlink.py``: a vehicle on the
ground, one flying GUIDED, one flying AUTO) on one firmware (plane, QuadPlane, copter), then
draws one of:

interleaved   two ground stations (sysid 255 and another) interleave mission transfers:
              counts, items in and out of order, clears, reads. Invariant: while one system's
              upload runs, every count, item and clear of the other is MAV_MISSION_DENIED and
              changes nothing; the mission changes only when an upload completes, to exactly
              the items of the system that opened it (MissionItemProtocol.cpp).
far           targets anywhere on Earth (SET_POSITION_TARGET_GLOBAL_INT, DO_REPOSITION,
              MISSION_ITEM_INT current=2) at altitudes from -500 m to LOCATION_ALT_MAX_M and
              beyond, then 20 s of flight. Invariant: a target beyond LOCATION_ALT_MAX_M or
              NaN is refused with no state change; no vehicle ever has its centre below the
              ground or above LOCATION_ALT_MAX_M, and the state stays finite.
items         uploads of missions whose items carry extreme altitudes and coordinates, then
              AUTO. Invariant: as ``far``; a refused item ends the upload and the mission is
              the one before it.

Usage::

    python tools/fuzz_sequences.py --sequences 300 --seed 1

The last line of stdout is a JSON summary; exit status 1 when an invariant broke.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import socket
import sys
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mav

sys.path.insert(0, str(Path(__file__).resolve().parent))
import fuzz_mavlink as fz  # the scenario, encoders and state checks

from companion.mavlink import codec
from simulator.mavlink import uplink

KINDS = ("interleaved", "far", "items")
ALTITUDES = (-500.0, -1.0, 0.0, 30.0, 120.0, 5000.0, 82999.0, 83000.0, 1e6, -1e30, 1e30,
             math.nan, math.inf, -math.inf)


class _Client:
    """One ground station on a vehicle's link, through the server's real read path."""

    def __init__(self, server, vehicle: int, sysid: int, comp: int) -> None:
        self.server = server
        self.sock, self.peer = socket.socketpair()
        self.lid = server._add_link(vehicle, self.sock, "tcp", None)
        self.enc = fz.Encoder(None, src=(sysid, comp))
        self.parser = fz.parser()

    def send(self, msg) -> list:
        link = self.server.links[self.lid]
        link.outbuf.clear()
        self.peer.sendall(self.enc.pack(msg))
        self.server._read(self.lid)
        return codec.parse_frames(self.parser, bytes(link.outbuf))

    def close(self) -> None:
        self.sock.close()
        self.peer.close()


def _acks(replies) -> list[int]:
    return [m.type for m in replies if m.get_type() == "MISSION_ACK"]


def _item(sysid: int, seq: int, lat: float, lon: float, z: float, current: int = 0):
    return mav.MAVLink_mission_item_int_message(
        sysid, 1, seq, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_NAV_WAYPOINT, current,
        1, 0, 0, 0, 0, round(lat * 1e7), round(lon * 1e7), z)


def _near(r: random.Random) -> tuple[float, float]:
    return fz.DEFAULT_LAT + r.uniform(-0.01, 0.01), fz.DEFAULT_LON + r.uniform(-0.01, 0.01)


def _anywhere(r: random.Random) -> tuple[float, float]:
    return r.uniform(-89.9, 89.9), r.uniform(-179.9, 179.9)


def _mission_key(p) -> list:
    return [(m.seq, m.command, None if m.position_enu is None else tuple(m.position_enu))
            for m in p.mission]


def _interleaved(r, server, k, problems) -> None:
    p = server.pilots[k]
    a = _Client(server, k, 255, 190)
    b = _Client(server, k, r.choice((1, 42, 200, 254)), r.choice((1, 190)))
    try:
        n = r.randint(1, 4)
        before = _mission_key(p)
        got = a.send(mav.MAVLink_mission_count_message(p.sysid, 1, n, 0))
        if not any(m.get_type() == "MISSION_REQUEST_INT" for m in got):
            problems.append(f"v{k + 1}: A's count {n} was not answered with a request")
            return
        sent = 0
        for _ in range(r.randint(n, 3 * n + 4)):
            if sent < n and r.random() < 0.5:
                seq = sent if r.random() < 0.85 else r.randint(0, n + 2)
                reply = a.send(_item(p.sysid, seq, *_near(r), r.uniform(20, 150)))
                if seq == sent:
                    sent += 1
                    if sent == n and _acks(reply) != [mav.MAV_MISSION_ACCEPTED]:
                        problems.append(f"v{k + 1}: A's last item got {_acks(reply)}")
                continue
            action = r.choice(("count", "item", "clear", "read"))
            msg = {"count": mav.MAVLink_mission_count_message(p.sysid, 1, r.randint(0, 5), 0),
                   "item": _item(p.sysid, r.randint(0, n), *_near(r), 50.0),
                   "clear": mav.MAVLink_mission_clear_all_message(p.sysid, 1, 0),
                   "read": mav.MAVLink_mission_request_list_message(p.sysid, 1, 0)}[action]
            reply = b.send(msg)
            if sent < n and action != "read":
                if action == "item" and not _acks(reply) and msg.seq != sent:
                    continue  # out of sequence: asked again, as ArduPilot (seq first)
                if _acks(reply) != [mav.MAV_MISSION_DENIED]:
                    problems.append(f"v{k + 1}: B's {action} during A's upload got "
                                    f"{_acks(reply)}")
                if _mission_key(p) != before:
                    problems.append(f"v{k + 1}: B's {action} changed the mission")
                    return
        if sent < n and _mission_key(p) != before:
            problems.append(f"v{k + 1}: an unfinished upload changed the mission")
    finally:
        a.close()
        b.close()


def _far(r, server, k, problems) -> None:
    p = server.pilots[k]
    c = _Client(server, k, 255, 190)
    try:
        for _ in range(r.randint(1, 6)):
            lat, lon = _anywhere(r) if r.random() < 0.7 else _near(r)
            z = r.choice(ALTITUDES)
            kind = r.choice(("setpoint", "reposition", "guided_item"))
            # refused beyond the limit: a mission item from it on (AP_Mission), a
            # DO_REPOSITION only past it (GCS_MAVLINK::handle_command_int_do_reposition)
            limit_ok = abs(z) <= uplink.LOCATION_ALT_MAX_M if kind == "reposition" else \
                abs(z) < uplink.LOCATION_ALT_MAX_M
            extreme = not (math.isfinite(z) and limit_ok)
            if kind == "setpoint":
                msg = mav.MAVLink_set_position_target_global_int_message(
                    0, p.sysid, 1, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0x0DF8,
                    round(lat * 1e7), round(lon * 1e7), z, 0, 0, 0, 0, 0, 0, 0, 0)
            elif kind == "reposition":
                msg = mav.MAVLink_command_int_message(
                    p.sysid, 1, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_DO_REPOSITION,
                    0, 0, -1, mav.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, 0,
                    round(lat * 1e7), round(lon * 1e7), z)
            else:
                msg = _item(p.sysid, 0, lat, lon, z, current=2)
            before = fz.fingerprint(server, k, c.lid)
            c.send(msg)
            if extreme and kind != "setpoint" and fz.fingerprint(server, k, c.lid)[0] != \
                    before[0]:
                problems.append(f"v{k + 1}: {kind} at z={z} changed the vehicle")
        _fly(server, 20.0, problems)
    finally:
        c.close()


def _items(r, server, k, problems) -> None:
    p = server.pilots[k]
    c = _Client(server, k, 255, 190)
    try:
        n = r.randint(2, 5)
        before = _mission_key(p)
        c.send(mav.MAVLink_mission_count_message(p.sysid, 1, n, 0))
        refused = False
        for seq in range(n):
            lat, lon = _anywhere(r) if r.random() < 0.3 else _near(r)
            z = r.choice(ALTITUDES) if r.random() < 0.4 else r.uniform(20, 150)
            acks = _acks(c.send(_item(p.sysid, seq, lat, lon, z)))
            if not (math.isfinite(z) and abs(z) < uplink.LOCATION_ALT_MAX_M):
                if acks != [mav.MAV_MISSION_INVALID_PARAM7]:
                    problems.append(f"v{k + 1}: item z={z} got {acks}")
                refused = True
                break
        if refused and _mission_key(p) != before:
            problems.append(f"v{k + 1}: a refused upload changed the mission")
        c.send(mav.MAVLink_command_long_message(p.sysid, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1,
                                                p.modes["AUTO"], 0, 0, 0, 0, 0))
        _fly(server, 20.0, problems)
    finally:
        c.close()


def _fly(server, seconds: float, problems) -> None:
    """Advance the server ``seconds`` of simulated time, checking every vehicle throughout."""
    from simulator.mavlink.server import PHYSICS_DT_S

    for step in range(int(seconds / PHYSICS_DT_S / 4)):
        fz._advance(server, {"crashes": 0, "crash_details": []})
        if step % 25:
            continue
        truth = server.air.truth
        for i in range(len(server.pilots)):
            z = float(server.air.state[i, 2])
            if z < truth.ground - 1e-6 or abs(z) >= uplink.LOCATION_ALT_MAX_M:
                problems.append(f"v{i + 1}: z = {z:.1f} m (ground {truth.ground:g} m)")
            if bad := fz._finite_problems(server, i, encode=False):
                problems.append(f"v{i + 1}: {bad}")
        if problems:
            return


def run_sequences(sequences: int, seed: int, frames=("plane", "quadplane", "copter")) -> dict:
    """Run ``sequences`` drawn sequences spread over ``frames``; a summary dict."""
    from simulator import sitl
    from simulator.mavlink import server as srv
    from simulator.mavlink.launch import default_specs

    r = random.Random(seed)
    summary = {"sequences": 0, "by_kind": dict.fromkeys(KINDS, 0), "failures": 0,
               "failure_details": []}
    per_frame = -(-sequences // len(frames))
    for frame in frames:
        server = srv.SimulatorServer(
            default_specs(3, None, frame),
            srv.ServerConfig(base_port=sitl.free_base_port(3, start=33000)))
        try:
            for _ in range(per_frame):
                if summary["sequences"] >= sequences:
                    break
                fz.scenario(server)
                kind = r.choice(KINDS)
                problems: list[str] = []
                try:
                    {"interleaved": _interleaved, "far": _far, "items": _items}[kind](
                        r, server, r.randrange(3), problems)
                except Exception as exc:  # an exception is a failure too, never a stop
                    problems.append(f"{type(exc).__name__}: {exc}")
                summary["sequences"] += 1
                summary["by_kind"][kind] += 1
                if problems:
                    summary["failures"] += 1
                    if len(summary["failure_details"]) < 20:
                        summary["failure_details"].append({"frame": frame, "kind": kind,
                                                           "problems": problems[:3]})
        finally:
            server.close()
    summary["ok"] = summary["failures"] == 0
    return summary


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sequences", type=int, default=300)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    s = run_sequences(args.sequences, args.seed)
    print(json.dumps(s))
    return 0 if s["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())

"""Fuzzing the companion: a hostile 'vehicle' endpoint feeds it random bytes, corrupted frames,
spoofed ids and valid frames with extreme or non-finite values. The companion must keep
running (its heartbeat stays on time), send only finite, in-range commands, and stop cleanly."""

from __future__ import annotations

import math
import os
import random
import signal
import socket
import subprocess
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mav

from simulator.sitl import free_base_port
from tests.conftest import REPO

HEAD_ON = REPO / "missions" / "head-on.yaml"
CLI = [sys.executable, "-m", "companion.cli"]
FRAMES = 20_000


class _Sink:
    def write(self, data):
        pass


def _hostile_frames(rng: random.Random, n: int):
    """n units of traffic, seeded: valid heartbeats of sysids 1-2 in between."""
    m = {s: mav.MAVLink(_Sink(), srcSystem=s, srcComponent=1) for s in (1, 2, 77, 250)}
    big = 2**31 - 1
    for k in range(n):
        src = rng.choice((1, 2, 1, 2, 77, 250))
        pick = rng.random()
        if k % 25 == 0:
            msg = mav.MAVLink_heartbeat_message(2, 3, 128 | 1, 4, 4, 3)  # the planned copter
            src = 1 + k // 25 % 2
        elif pick < 0.25:
            msg = mav.MAVLink_global_position_int_message(
                rng.choice((0, 2**32 - 1, rng.randrange(2**32))),
                rng.choice((-big, big, rng.randrange(-big, big))),
                rng.choice((-big, big, rng.randrange(-big, big))),
                rng.randrange(-big, big), rng.randrange(-big, big),
                rng.randrange(-32768, 32767), rng.randrange(-32768, 32767),
                rng.randrange(-32768, 32767), rng.randrange(65535))
        elif pick < 0.4:
            v = rng.choice((math.nan, math.inf, -math.inf, 1e38, -1e38, 0.0))
            msg = mav.MAVLink_attitude_message(rng.randrange(2**32), v, v, v, v, v, v)
        elif pick < 0.55:
            name = rng.choice((b"RLL2SRV_TCONST", b"TECS_TIME_CONST", b"AIRSPEED_MIN",
                               b"AIRSPEED_MAX", b"Q_ENABLE", b"PTCH2SRV_TCONST"))
            v = rng.choice((math.nan, math.inf, -1.0, 0.0, 1e30, -1e30))
            msg = mav.MAVLink_param_value_message(name, v, 9, 30, 0)
        elif pick < 0.65:  # heartbeats of other systems (a vehicle's own are believed:
            src = rng.choice((77, 250))  # spoofing them is what signing is for)
            msg = mav.MAVLink_heartbeat_message(rng.randrange(256), rng.randrange(256),
                                                rng.randrange(256), rng.randrange(2**32),
                                                rng.randrange(256), 3)
        elif pick < 0.75:
            yield bytes(rng.randrange(256) for _ in range(rng.randrange(1, 80)))
            continue
        else:
            msg = mav.MAVLink_statustext_message(6, bytes(rng.randrange(32, 127)
                                                          for _ in range(50)))
        frame = bytearray(msg.pack(m[src]))
        if pick >= 0.85:  # corrupt it: flip bits or cut it short
            if rng.random() < 0.5:
                for _ in range(rng.randrange(1, 4)):
                    frame[rng.randrange(len(frame))] ^= 1 << rng.randrange(8)
            else:
                frame = frame[:rng.randrange(1, len(frame))]
        yield bytes(frame)


def test_companion_survives_a_hostile_vehicle_endpoint(tmp_path):
    port = free_base_port(1, start=33000)
    server = socket.socket()
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind(("127.0.0.1", port))
    server.listen(1)
    comp = subprocess.Popen([*CLI, "companion", str(HEAD_ON), "--connect",
                             f"tcp:127.0.0.1:{port}", "--timeout", "60", "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    received = bytearray()
    try:
        server.settimeout(60)
        conn, _ = server.accept()
        conn.settimeout(0.0)
        rng = random.Random(7)
        t0 = time.monotonic()

        def drain():
            try:
                while True:
                    chunk = conn.recv(65536)
                    if not chunk:
                        return
                    received.extend(chunk)
            except (BlockingIOError, InterruptedError):
                pass

        for k, unit in enumerate(_hostile_frames(rng, FRAMES)):
            conn.setblocking(True)
            conn.sendall(unit)
            conn.setblocking(False)
            if k % 200 == 0:
                drain()
                time.sleep(0.01)
        fuzz_s = time.monotonic() - t0
        time.sleep(2.0)
        drain()
        assert comp.poll() is None, comp.stderr.read()  # still running after the fuzz
        comp.send_signal(signal.SIGTERM)  # and it stops cleanly when asked
        _, err = comp.communicate(timeout=60)
        conn.close()
    finally:
        if comp.poll() is None:
            comp.kill()
        server.close()
    assert comp.returncode == 128 + signal.SIGTERM, err
    assert "Traceback" not in err, err
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    msgs = [m for m in (parser.parse_buffer(bytes(received)) or [])
            if m.get_type() != "BAD_DATA"]
    heartbeats = [m for m in msgs if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 250]
    assert len(heartbeats) >= 2 * fuzz_s * 0.8  # its 2 Hz heartbeat kept going
    for m in msgs:  # whatever it commanded is finite and on the globe
        if m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT":
            assert abs(m.lat_int) <= 90e7 and abs(m.lon_int) <= 180e7 and math.isfinite(m.alt)
        if m.get_type() == "COMMAND_LONG" and m.command in (176, 400, 178, 22, 84):
            assert all(math.isfinite(p) for p in (m.param1, m.param2, m.param7))

"""A real ground station through the companion: MAVProxy on the companion's ``--gcs``
endpoint (``skylane sitl --gcs``) sees, reads and commands the vehicles the companion flies,
and the companion's own .tlog holds what it sent and heard."""

from __future__ import annotations

import os
import re
import select
import shutil
import signal
import subprocess
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

from companion.runtime import ENGAGE_COMMAND
from tests.fixtures import CLI, HEAD_ON, free_udp_port

COPTER_LOITER = 5  # ArduCopter Mode::Number::LOITER


class MAVProxy:
    """MAVProxy non-interactive on stdin/stdout (as tests/test_simulator_clients.py runs it)."""

    def __init__(self, master: str, state_dir, *args: str) -> None:
        exe = shutil.which("mavproxy.py")
        assert exe, "MAVProxy is a test dependency"
        self.proc = subprocess.Popen(
            [sys.executable, exe, f"--master={master}", f"--state-basedir={state_dir}",
             "--default-modules=", "--load-module=param,mode,wp", *args],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, bufsize=1)
        os.set_blocking(self.proc.stdout.fileno(), False)
        self.text = ""

    def send(self, line: str) -> None:
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def until(self, done, timeout: float) -> bool:
        """Read its output until ``done(text)`` or ``timeout`` wall seconds (a bound on a
        hung run only: the waits themselves end on what MAVProxy prints)."""
        deadline = time.monotonic() + timeout
        while not done(self.text):
            if time.monotonic() > deadline or self.proc.poll() is not None:
                return False
            ready, _, _ = select.select([self.proc.stdout], [], [], 0.2)
            if ready:
                self.text += self.proc.stdout.read() or ""
        return True

    def close(self) -> None:
        try:
            self.send("quit")
        except BrokenPipeError:
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def test_mavproxy_through_the_companion_sees_reads_and_commands_every_vehicle(tmp_path):
    """MAVProxy (``--master udpin``) on ``skylane sitl --gcs``: it detects both vehicles and
    the companion from their heartbeats, downloads vehicle 2's parameters (PARAM_REQUEST_LIST
    routed to vehicle 2's link only: ``SYSID_THISMAV`` reads 2) and its mission
    (MISSION_REQUEST_LIST / MISSION_COUNT), and its ``mode LOITER`` reaches vehicle 2
    (ArduPilot ``MAVLink_routing::check_and_forward`` semantics, companion.mavlink.router);
    a second ground station hears every vehicle and the companion, and its command to the
    companion itself (target 250, re-engage) is answered on its own endpoint.
    The companion's tlog then holds its own commands, every vehicle's HEARTBEAT, MAVProxy's
    frames it routed (each frame once), and vehicle 2 reporting LOITER."""
    port, second = free_udp_port(), free_udp_port()
    # a second ground station, a bare pymavlink listener: every --gcs gets the traffic
    other = mavutil.mavlink_connection(f"udpin:127.0.0.1:{second}", source_system=254)
    beats = set()  # the senders of the HEARTBEATs the second ground station heard
    mp = MAVProxy(f"udpin:127.0.0.1:{port}", tmp_path / "mavproxy", "--target-system=2",
                  "--target-component=1")
    sitl = subprocess.Popen([*CLI, "sitl", str(HEAD_ON), "--log-dir", str(tmp_path / "logs"),
                             "--gcs", f"udp:127.0.0.1:{port}", "--gcs",
                             f"udp:127.0.0.1:{second}", "--json", "--progress", "none"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        seen = mp.until(lambda t: all(f"Detected vehicle {s}:1" in t for s in (1, 2))
                        and "Received" in t and "parameters" in t, 60)
        assert seen, mp.text[-1500:]
        mp.send("param show SYSID_THISMAV")
        shown = r"SYSID_THISMAV\s+(\S+)\s*\n"  # a whole line, as MAVProxy prints it
        assert mp.until(lambda t: re.search(shown, t), 10), mp.text[-800:]
        assert float(re.search(shown, mp.text)[1]) == 2.0, mp.text[-300:]
        # a mission up and back down: home + one waypoint (QGC WPL 110, MAVProxy's format)
        wps = tmp_path / "mission.txt"
        wps.write_text("QGC WPL 110\n"
                       "0\t1\t0\t16\t0\t0\t0\t0\t40.7484\t-73.9857\t0\t1\n"
                       "1\t0\t3\t16\t0\t0\t0\t0\t40.7490\t-73.9850\t60\t1\n")
        mp.send(f"wp load {wps}")
        assert mp.until(lambda t: "Sent all 2 waypoints" in t, 15), mp.text[-800:]
        mp.send("wp list")
        assert mp.until(lambda t: "Saved 2 waypoints" in t, 15), mp.text[-800:]
        mp.send("mode LOITER")
        assert mp.until(lambda t: "LOITER>" in t or "Mode LOITER" in t, 10), mp.text[-800:]
        # the second ground station addresses the companion itself: re-engage vehicle 2
        # (runtime.ENGAGE_COMMAND); its COMMAND_ACK comes back on that endpoint
        while (m := other.recv_match(type="HEARTBEAT")) is not None:  # what it heard so far
            beats.add(m.get_srcSystem())
        other.mav.command_long_send(250, 191, ENGAGE_COMMAND, 0, 2, 1, 0, 0, 0, 0, 0)
        ack = other.recv_match(type="COMMAND_ACK", blocking=True, timeout=10,
                               condition=f"COMMAND_ACK.command == {ENGAGE_COMMAND}")
        assert ack is not None and ack.get_srcSystem() == 250 and ack.target_system == 254
        # accepted if vehicle 2 was released in the air, failed if still on the ground
        assert ack.result in (mavutil.mavlink.MAV_RESULT_ACCEPTED,
                              mavutil.mavlink.MAV_RESULT_FAILED), ack
    finally:
        mp.close()
        if sitl.poll() is None:
            sitl.send_signal(signal.SIGTERM)  # it stops the companion (tlog closed), then sim
        sitl.communicate(timeout=60)
    assert "Detected vehicle 250:191" in mp.text  # the companion itself, by its heartbeats
    other.close()
    assert {1, 2, 250} <= beats, beats

    log = mavutil.mavlink_connection(str(tmp_path / "logs" / "companion.tlog"))
    own_commands, heartbeats, from_gcs, loiter = 0, set(), 0, False
    last: dict[bytes, float] = {}  # raw frame -> when last logged [s, Unix]
    seq: dict[int, int] = {}  # vehicle sysid -> the sequence number of its last frame
    skips = 0
    while (m := log.recv_match()) is not None:
        src, raw = m.get_srcSystem(), bytes(m.get_msgbuf())
        # each frame heard once: a routed frame is logged as received, not again as sent (the
        # companion's own heartbeat is sent, byte for byte the same, on each of its links)
        assert src == 250 or m._timestamp - last.get(raw, -1e9) > 0.05, m
        last[raw] = m._timestamp
        if src in (1, 2) and m.get_srcComponent() == 1:  # one TCP channel each: no loss
            skips += src in seq and m.get_seq() != (seq[src] + 1) % 256
            seq[src] = m.get_seq()
        if src == 250 and m.get_type() in ("COMMAND_LONG", "COMMAND_INT"):
            own_commands += 1
        elif m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 and src in (1, 2):
            heartbeats.add(src)
            loiter |= src == 2 and m.custom_mode == COPTER_LOITER
        elif src == 255:
            from_gcs += 1
    assert own_commands > 0 and heartbeats == {1, 2} and from_gcs > 0
    assert loiter, "vehicle 2 never reported LOITER to the companion"
    assert skips == 0  # a sequence per channel, +1 a frame, as ArduPilot's MAVLink library
    # and the router passed the vehicles' frames on byte for byte (sequence, CRC as sent)
    heard = {bytes(r) for r in last}
    gcs_log = mavutil.mavlink_connection(str(tmp_path / "mavproxy" / "mav.tlog"))
    routed = 0
    while (m := gcs_log.recv_match()) is not None:
        if m.get_srcSystem() in (1, 2):
            assert bytes(m.get_msgbuf()) in heard, m
            routed += 1
    assert routed > 100

"""The whole stack over loopback: simulator process + companion process (``skylane sitl``)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

from tests.conftest import REPO
from tests.fixtures import (
    CLI,
    HEAD_ON,
    free_base_port,
    max_relative_alt,
    start_head_on_simulator,
    wait_en_route,
    wait_port,
)


def test_sitl_head_on_matches_the_in_process_decision(tmp_path):
    """Also the copter frame's conformance flight (issue 17 item 2, see
    ``tests/test_conformance.py``): with ``--strict``, 0 commands or messages ArduCopter
    would refuse or ignore (``ArduCopter/GCS_MAVLink_Copter.cpp``; ``simulator/mavlink/
    copter.py``)."""
    rrd = tmp_path / "head-on.rrd"
    proc = subprocess.run([*CLI, "sitl", str(HEAD_ON), "--log-dir", str(tmp_path), "--json",
                           "--strict", "--record", str(rrd)], capture_output=True, text=True,
                          timeout=600)
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    assert r["conformance"]["entries"] == 0, r["conformance"]["by_kind"]
    assert proc.returncode == 0, proc.stderr
    assert r["arrived"] == 2 and r["terrain_collisions"] == 0
    assert r["losses_of_separation"] == 0 and r["activations"] >= 1
    # the companion's Rerun recording: its estimates, its activations, on vehicle time
    from tests.fixtures import read_rrd

    rec = read_rrd(rrd)
    acts = rec["/events/activation"]["TextLog:text"]
    assert len(acts.times) == r["activations"] and acts.values[0][0].startswith(
        "activation: uav1, uav2")
    uavs = rec["/world/uavs"]["Points3D:positions"]
    assert len(uavs.times) > 100 and uavs.times[-1] <= r["vehicle_time_s"] + 1.0
    assert "/world/terrain" in rec and "/world/planner/60m/roadmap" in rec
    # same autonomy as in-process: uav1 (priority) keeps 60 m, uav2 climbs over it
    inproc = subprocess.run([*CLI, "sim", str(HEAD_ON), "--json"], capture_output=True,
                            text=True, timeout=300)
    assert json.loads(inproc.stdout.strip().splitlines()[-1])["activations"] >= 1
    assert max_relative_alt(tmp_path / "vehicle_1.tlog") < 63.0
    assert max_relative_alt(tmp_path / "vehicle_2.tlog") > 70.0


def test_companion_killed_then_restarted_completes_the_mission(tmp_path):
    sim, base, urls = start_head_on_simulator(tmp_path)
    try:
        # a silent observer: it sends no heartbeats, so it is no control link; the operator
        # turns the copters' GCS failsafe on (off by default): BRAKE, i.e. hold where it is
        # (FS_GCS_ENABLE 7, Copter::failsafe_gcs_on_event)
        watch = mavutil.mavlink_connection(f"tcp:127.0.0.1:{base}", source_system=200)
        assert watch.wait_heartbeat(timeout=20)
        watch.mav.param_set_send(1, 1, b"FS_GCS_ENABLE", 7, mavutil.mavlink.MAV_PARAM_TYPE_INT8)
        assert watch.recv_match(type="PARAM_VALUE", blocking=True, timeout=10).param_value == 7
        comp = subprocess.Popen([*CLI, "companion", str(HEAD_ON), *urls, "--json"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.time() + 120
        while time.time() < deadline:  # wait until the companion flies it in GUIDED
            hb = watch.recv_match(type="HEARTBEAT", blocking=True, timeout=1)
            if hb is not None and hb.get_srcComponent() == 1 and hb.custom_mode == 4 and \
                    hb.system_status == mavutil.mavlink.MAV_STATE_ACTIVE:  # and in the air
                break
        else:
            raise AssertionError("vehicle never went GUIDED")
        comp.send_signal(signal.SIGKILL)
        killed = time.time()
        comp.wait(timeout=10)
        text = None
        boot_ms = []  # vehicle clock (time_boot_ms) of the position reports read since
        deadline = time.time() + 30
        while time.time() < deadline and text is None:
            m = watch.recv_match(type=["STATUSTEXT", "GLOBAL_POSITION_INT"], blocking=True,
                                 timeout=1)
            if m is not None and m.get_type() == "GLOBAL_POSITION_INT":
                boot_ms.append(m.time_boot_ms)
            elif m is not None and "failsafe" in m.text.lower():
                text = m.text
        assert text is not None, "no failsafe after the companion died"
        # the companion's heartbeats counted (it joined the vehicle's GCS ids, MAV_GCS_SYSID
        # 250..255): FS_GCS_TIMEOUT (5 s of vehicle time) after the kill, not before. The
        # first report read was sent at or before the kill and the last within a report
        # period (0.25 s) of the failsafe.
        assert len(boot_ms) >= 2 and (boot_ms[-1] - boot_ms[0]) / 1000.0 < 5.0 + 0.5, boot_ms
        hb = watch.recv_match(type="HEARTBEAT", blocking=True, timeout=5,
                              condition="HEARTBEAT.get_srcComponent() == 1")
        assert hb.custom_mode == 17  # BRAKE
        assert time.time() - killed < 15.0
        again = subprocess.run([*CLI, "companion", str(HEAD_ON), *urls, "--json"],
                               capture_output=True, text=True, timeout=300)
        assert again.returncode == 0, again.stderr
        assert json.loads(again.stdout.strip().splitlines()[-1])["arrived"] == 2
        watch.close()
    finally:
        sim.terminate()
        sim.wait(timeout=10)


def test_companion_bad_input():
    for args, needle in [(["--connect", "serial:/dev/x"], "--connect"),
                         (["--connect", "tcp:127.0.0.1:1", "--connect", "tcp:127.0.0.1:2",
                           "--connect", "tcp:127.0.0.1:3"], "one URL per vehicle"),
                         (["--connect", "tcp:127.0.0.1:5760", "--gcs", "tcp:x"], "--gcs")]:
        proc = subprocess.run([*CLI, "companion", str(HEAD_ON), *args], capture_output=True,
                              text=True, timeout=120)
        assert proc.returncode == 2, (args, proc.stderr)
        assert len(proc.stderr.strip().splitlines()) == 1 and needle in proc.stderr


RUSH_HOUR = REPO / "missions" / "rush-hour-20.yaml"


def test_sitl_rush_hour_over_degraded_links(tmp_path):
    """20 UAVs over the default city at the worst link the issue names: 30 % frame loss,
    200 ms latency (+50 ms jitter), 5 % duplicated and 5 % reordered frames between companion
    and vehicles: every vehicle arrives, no ground-truth collision or loss of separation,
    each resolution is found or reported as a failure, and each vehicle leaves the airspace
    at its goal."""
    proc = subprocess.run([*CLI, "sitl", str(RUSH_HOUR), "--log-dir", str(tmp_path), "--json",
                           "--timeout", "600", "--link-loss", "0.3", "--link-latency", "0.2",
                           "--link-jitter", "0.05", "--link-duplicate", "0.05",
                           "--link-reorder", "0.05"],
                          capture_output=True, text=True, timeout=900)
    r = json.loads(proc.stdout.strip().splitlines()[-1]) if proc.stdout.strip() else {}
    r.pop("tlogs", None)
    assert proc.returncode == 0, (r, proc.stderr[-500:])  # the summary says what went wrong
    link = r["link"]
    assert 0.27 < link["dropped"] / link["frames"] < 0.33 and link["duplicated"] > 0
    assert link["reordered"] > 0
    assert r["arrived"] == 20 and r["vehicles_lost"] == 0, r
    assert r["terrain_collisions"] == 0 and r["losses_of_separation"] == 0
    assert r["activations"] >= 1
    # each vehicle left the airspace at its goal (landed or holding clear)
    assert r["landed_at_goal"] + r["holding_at_goal"] == 20


def test_simulator_killed_mid_flight_companion_reports_lost_links(tmp_path):
    sim, _, urls = start_head_on_simulator(tmp_path)
    try:
        comp = subprocess.Popen([*CLI, "companion", str(HEAD_ON), *urls, "--json",
                                 "--progress", "jsonl", "--timeout", "25"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        wait_en_route(comp, 1)  # airborne, whatever the preparation took
        sim.send_signal(signal.SIGKILL)
        sim.wait(timeout=10)
        out, err = comp.communicate(timeout=60)
        assert comp.returncode == 1, err  # not all arrived: exit 1, no traceback
        assert "Traceback" not in err
        r = json.loads(out.strip().splitlines()[-1])
        assert r["links_lost"] == 2 and r["arrived"] < 2
    finally:
        if sim.poll() is None:
            sim.kill()


def test_signed_links_end_to_end_and_an_unsigned_companion_is_ignored(tmp_path):
    key = tmp_path / "key.txt"
    key.write_text("correct horse battery staple\n")
    proc = subprocess.run([*CLI, "sitl", str(HEAD_ON), "--log-dir", str(tmp_path / "signed"),
                           "--signing-key", str(key), "--json"], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    assert r["arrived"] == 2 and r["terrain_collisions"] == 0
    # the same vehicles, but a companion without the key: every command it sends is dropped
    base = free_base_port(2)
    sim = subprocess.Popen([*CLI, "simulator", "--mission", str(HEAD_ON), "--base-port",
                            str(base), "--speedup", "4", "--signing-key", str(key)],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_port(base + 10)
        comp = subprocess.run([*CLI, "companion", str(HEAD_ON), "--connect",
                               f"tcp:127.0.0.1:{base}", "--connect",
                               f"tcp:127.0.0.1:{base + 10}", "--timeout", "12", "--json"],
                              capture_output=True, text=True, timeout=120)
        assert comp.returncode == 1 and "Traceback" not in comp.stderr
        assert json.loads(comp.stdout.strip().splitlines()[-1])["arrived"] == 0
        from companion.mavlink.signing import read_signing_key

        watch = mavutil.mavlink_connection(f"tcp:127.0.0.1:{base}", source_system=201)
        watch.setup_signing(read_signing_key(key), sign_outgoing=True)
        hb = watch.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
        assert hb is not None and not hb.base_mode & 128  # never armed
        watch.close()
    finally:
        sim.terminate()
        sim.wait(timeout=10)

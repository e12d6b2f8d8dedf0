"""Third-party clients against the simulator: MAVProxy (non-interactive) and MAVSDK-Python."""

from __future__ import annotations

import asyncio
import json
import os
import select
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest

from tests.fixtures import connect, start, wait


@pytest.mark.parametrize("frame,guided", [("plane", 15)])
def test_mavproxy_connects_downloads_parameters_and_changes_mode(tmp_path, frame, guided):
    """MAVProxy downloads the frame's parameter table, switches to GUIDED (its own mode table
    for the reported HEARTBEAT type) and shows a refusal: NAV_TAKEOFF is FAILED on a plain
    ArduPlane (``handle_command_MAV_CMD_NAV_TAKEOFF``), accepted by an armed copter."""
    proc, base = start(tmp_path, "--frame", frame, vehicles=1)
    exe = shutil.which("mavproxy.py")
    assert exe, "MAVProxy is a test dependency"
    mp = subprocess.Popen([sys.executable, exe, f"--master=tcp:127.0.0.1:{base}",
                           f"--state-basedir={tmp_path / 'mavproxy'}", "--default-modules=",
                           "--load-module=param,mode,wp,cmdlong,arm"],
                          stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True, bufsize=1)
    os.set_blocking(mp.stdout.fileno(), False)
    text, step = "", 0
    script = ["mode GUIDED\n", "arm throttle\n", "takeoff 30\n"]
    deadline = time.time() + 60
    try:
        while time.time() < deadline and "NAV_TAKEOFF:" not in text:
            ready, _, _ = select.select([mp.stdout], [], [], 0.5)
            if ready:
                text += mp.stdout.read() or ""
            due = [("Received" in text and "parameters" in text), "GUIDED>" in text,
                   "ARM_DISARM: ACCEPTED" in text]
            if step < len(script) and due[step]:
                mp.stdin.write(script[step])
                mp.stdin.flush()
                step += 1
    finally:
        try:
            mp.stdin.write("quit\n")
            mp.stdin.flush()
        except BrokenPipeError:
            pass
        try:
            mp.wait(timeout=10)
        except subprocess.TimeoutExpired:
            mp.kill()
    try:
        assert "Detected vehicle 1:1" in text
        from companion.mavlink.frames import Frame
        from companion.vehicles import FRAME_CLASSES, load_vehicle_classes
        from simulator.mavlink.params import default_params

        cls = load_vehicle_classes()[FRAME_CLASSES[frame]]
        count = len(default_params(1, cls, 12.0, Frame(frame)))
        assert f"Received {count} parameters" in text
        assert "DO_SET_MODE: ACCEPTED" in text and "GUIDED>" in text
        expected = "FAILED" if frame == "plane" else "ACCEPTED"
        assert f"NAV_TAKEOFF: {expected}" in text, text[-800:]
        m = connect(base)  # and the vehicle itself says GUIDED
        assert wait(m, "HEARTBEAT", lambda h: h.custom_mode == guided, 10) is not None
    finally:
        proc.terminate()
        proc.wait(timeout=10)


@pytest.mark.parametrize("frame", ["copter", "quadplane", "plane"])
def test_mavsdk_arms_takes_off_and_goes_to_a_location(tmp_path, frame):
    """MAVSDK-Python flies each frame the way its ArduPilot support does: arm, take off
    (NAV_TAKEOFF: a copter and a QuadPlane climb; a plain ArduPlane refuses it
    (``handle_command_MAV_CMD_NAV_TAKEOFF``) and is launched by TAKEOFF mode instead),
    then goto_location (DO_REPOSITION) takes every frame there."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    from tests.fixtures import M, ack, set_param

    proc, base = start(tmp_path, "--frame", frame, vehicles=1)

    async def fly():
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as sdk:
            await sdk.add_any_connection(f"tcpout://127.0.0.1:{base}")
            system = await sdk.first_autopilot(timeout_s=20)
            assert system is not None
            action, tel = ActionAsync(system), TelemetryAsync(system)
            await action.set_takeoff_altitude(40.0)
            await action.arm()
            if frame == "plane":
                with pytest.raises(ActionError):
                    await action.takeoff()
                m = connect(base)  # ArduPlane's way: TKOFF_ALT and TAKEOFF mode
                set_param(m, "TKOFF_ALT", 40.0)
                m.set_mode("TAKEOFF")
                assert ack(m, M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_ACCEPTED
                m.close()
            else:
                await action.takeoff()
            async for pos in tel.subscribe_position():
                if pos.relative_altitude_m > 38:
                    break
            goal = pos.latitude_deg + 0.003  # ~330 m north
            await action.goto_location(goal, pos.longitude_deg, pos.absolute_altitude_m + 10, 0)
            async for p in tel.subscribe_position():
                if abs(p.latitude_deg - goal) < 0.0008:
                    return p
        return None

    try:
        arrived = asyncio.run(asyncio.wait_for(fly(), 150))
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    assert arrived is not None and arrived.relative_altitude_m > 40


def test_ground_truth_records_a_crash_into_the_default_city(tmp_path):
    """With terrain: a vehicle sent into a tower crashes, and the truth log says so."""
    from companion.terrain.citygen import generate_city

    city = generate_city()
    tallest = int(city.z_range[:, 1].argmax())
    x, y = city.footprints[tallest].mean(axis=0)
    base = None
    proc = None
    try:
        import socket

        from tests.fixtures import M, airborne, free_base_port, reposition

        base = free_base_port(1)
        proc = subprocess.Popen([sys.executable, "-m", "companion.cli", "simulator",
                                 "--vehicles", "1", "--base-port", str(base), "--speedup",
                                 "8", "--log-dir", str(tmp_path)], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        deadline = time.time() + 60
        while time.time() < deadline:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", base)) == 0:
                    break
            time.sleep(0.2)
        m = connect(base)
        airborne(m, 40)
        # straight into the tallest building, 40 m above its base
        g = wait(m, "GLOBAL_POSITION_INT")
        home = wait(m, "LOCAL_POSITION_NED")
        lat = g.lat + int((y - home.x) / 111_320 * 1e7)
        lon = g.lon + int((x - home.y) / (111_320 * np.cos(np.radians(g.lat / 1e7))) * 1e7)
        assert reposition(m, lat, lon, 40.0) == M.MAV_RESULT_ACCEPTED
        assert wait(m, "STATUSTEXT", lambda s: "Crash" in s.text, 60) is not None
        events = [json.loads(line) for line in (tmp_path / "ground_truth.jsonl").open()]
        assert any(e["event"] == "terrain_collision" and e["sysid"] == 1 for e in events)
    finally:
        if proc is not None:
            proc.terminate()
            proc.wait(timeout=10)


def test_bench_sitl_reports_realtime_and_cost():
    proc = subprocess.run([sys.executable, "-m", "companion.cli", "bench", "sitl", "--vehicles",
                           "20", "--duration", "4", "--base-port", "31760", "--json"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    d = json.loads(proc.stdout.strip().splitlines()[-1])
    # how fast it runs is the benchmark's figure (0.65x was seen with a core busy); the test
    # holds it to its streams: ~26 messages per simulated second per vehicle at default rates
    assert d["vehicles"] == 20 and d["realtime_factor"] > 0
    assert d["messages_per_s"] / d["realtime_factor"] > 20 * 15
    assert 0 < d["cpu_percent"] < 200

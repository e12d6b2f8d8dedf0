"""Helpers shared by several test modules: the simulator process and its MAVLink clients
(pymavlink), the head-on ``skylane sitl`` stack, the MAVLink fuzzer, free ports, Rerun
recordings read back, and campaign database contents."""

from __future__ import annotations

import importlib.util
import json
import os
import socket
import sqlite3
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

os.environ.setdefault("MAVLINK20", "1")  # tests are clients: MAVLink 2 like ArduPilot's links
from pymavlink import mavutil

from companion.vehicles import load_vehicle_classes
from simulator import sitl
from simulator.fleet import straight_routes
from tests.conftest import REPO

# -- the simulator process and its MAVLink clients ---------------------------------------------

M = mavutil.mavlink
SPEEDUP = 4.0


def free_base_port(n: int = 2) -> int:
    """Free ports for n vehicles, searched in a range of their own (the sitl tests use 23000+)."""
    return sitl.free_base_port(n, start=20000)


def start(tmp_path: Path, *args: str, vehicles: int = 2):
    base = free_base_port(vehicles)
    proc = subprocess.Popen(
        [sys.executable, "-m", "companion.cli", "simulator", "--vehicles", str(vehicles),
         "--base-port", str(base), "--speedup", str(SPEEDUP), "--log-dir", str(tmp_path),
         "--no-terrain", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while time.time() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", base + 10 * (vehicles - 1))) == 0:
                return proc, base
        if proc.poll() is not None:
            raise RuntimeError(proc.stderr.read())
        time.sleep(0.2)
    proc.kill()
    raise RuntimeError("simulator did not start")


def connect(port: int, **kw):
    m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255, **kw)
    hb = m.wait_heartbeat(timeout=15)
    assert hb is not None
    return m


def keepalive(m) -> None:
    """A GCS heartbeat every 0.2 s of wall time (1 Hz in simulated time at 4x): the
    simulator's lost-control failsafe runs on simulated time, as ArduPilot SITL's does."""
    now = time.time()
    if getattr(m, "silent", False) or now - getattr(m, "last_hb", 0.0) < 0.2:
        return
    m.last_hb = now
    m.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)


def ack(m, command, timeout=5.0):
    end = time.time() + timeout
    while time.time() < end:
        keepalive(m)
        a = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
        if a is not None and a.command == command:
            return a.result
    return None


def wait(m, kind, cond=lambda _m: True, timeout=20.0):
    end = time.time() + timeout
    while time.time() < end:
        keepalive(m)
        msg = m.recv_match(type=kind, blocking=True, timeout=0.2)
        if msg is not None and cond(msg):
            return msg
    return None


def set_param(m, name: str, value: float) -> None:
    m.mav.param_set_send(m.target_system, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
    assert wait(m, "PARAM_VALUE", lambda p: p.param_id == name, 5).param_value == value


def airborne(m, alt=40.0):
    """A plain ArduPlane departure: TKOFF_ALT, arm, TAKEOFF mode (``ModeTakeoff::update``;
    NAV_TAKEOFF as a command is QuadPlane-only), then GUIDED once the climb is over."""
    set_param(m, "TKOFF_ALT", alt)
    m.arducopter_arm()
    assert ack(m, M.MAV_CMD_COMPONENT_ARM_DISARM) == M.MAV_RESULT_ACCEPTED
    m.set_mode("TAKEOFF")
    assert ack(m, M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_ACCEPTED
    assert wait(m, "GLOBAL_POSITION_INT", lambda g: g.relative_alt > (alt - 2) * 1000, 60)
    m.set_mode("GUIDED")
    assert ack(m, M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_ACCEPTED


def reposition(m, lat_e7: int, lon_e7: int, rel_alt: float, radius: float = 0.0) -> int:
    """DO_REPOSITION as ArduPlane takes it: COMMAND_INT, CHANGE_MODE flag."""
    m.mav.command_int_send(m.target_system, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                           M.MAV_CMD_DO_REPOSITION, 0, 0, -1,
                           M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, radius, 0, lat_e7, lon_e7,
                           rel_alt)
    return ack(m, M.MAV_CMD_DO_REPOSITION)


# -- the head-on sitl stack --------------------------------------------------------------------

HEAD_ON = REPO / "missions" / "head-on.yaml"
CLI = [sys.executable, "-m", "companion.cli"]


def wait_port(port: int, timeout: float = 60.0) -> None:
    """Until the simulator accepts connections on ``port`` (its last vehicle)."""
    import socket

    deadline = time.time() + timeout
    while time.time() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.2)
    raise AssertionError(f"nothing listens on {port}")


def start_head_on_simulator(log_dir, *extra: str):
    """The head-on mission's simulator process at 4x, listening: (process, base port, the
    companion's --connect arguments)."""
    base = free_base_port(2)
    sim = subprocess.Popen([*CLI, "simulator", "--mission", str(HEAD_ON), "--base-port",
                            str(base), "--speedup", "4", "--log-dir", str(log_dir), *extra],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wait_port(base + 10)
    urls = ["--connect", f"tcp:127.0.0.1:{base}", "--connect", f"tcp:127.0.0.1:{base + 10}"]
    return sim, base, urls


def wait_en_route(comp: subprocess.Popen, n: int, timeout: float = 300.0) -> None:
    """Read a ``--progress jsonl`` companion's stderr until ``n`` vehicles fly their routes."""
    deadline = time.time() + timeout
    for line in comp.stderr:
        msg = json.loads(line) if line.startswith("{") else {}
        if msg.get("progress", {}).get("phases", {}).get("en route", 0) >= n:
            return
        assert time.time() < deadline, f"fewer than {n} vehicles en route"
    raise AssertionError(f"the companion ended before {n} vehicles were en route")


def max_relative_alt(tlog) -> float:
    log = mavutil.mavlink_connection(str(tlog))
    best = 0.0
    while (m := log.recv_match(type="GLOBAL_POSITION_INT")) is not None:
        best = max(best, m.relative_alt / 1000.0)
    return best


# -- the MAVLink fuzzer ------------------------------------------------------------------------


def _load_fuzzer():
    spec = importlib.util.spec_from_file_location("fuzz_mavlink",
                                                  REPO / "tools" / "fuzz_mavlink.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["fuzz_mavlink"] = module
    spec.loader.exec_module(module)
    return module


fuzz = _load_fuzzer()


# -- a free UDP port ---------------------------------------------------------------------------


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# -- Rerun recordings --------------------------------------------------------------------------

SMALL = load_vehicle_classes()["fixed-wing-small"]


class Column:
    """One component of one entity: its rows' times [s] (NaN if static) and values."""

    def __init__(self) -> None:
        self.times: list[float] = []
        self.values: list = []

    def sort(self) -> None:
        order = np.argsort(self.times, kind="stable")
        self.times = np.array(self.times)[order]
        self.values = [self.values[i] for i in order]


def read_rrd(path) -> dict:
    """{entity path: {component: Column}} over every chunk of the recording's first store,
    rows sorted by ``sim_time``; only non-null rows of each component."""
    from rerun.chunk import RrdReader

    out: dict = defaultdict(lambda: defaultdict(Column))
    for chunk in RrdReader(path).stream():
        rb = chunk.to_record_batch()
        n = rb.num_rows
        times = (rb.column("sim_time").cast("int64").to_numpy() * 1e-9
                 if "sim_time" in rb.schema.names else np.full(n, np.nan))
        for name in rb.schema.names:
            if ":" not in name:
                continue
            values = rb.column(name).to_pylist()
            col = out[chunk.entity_path][name]
            for t, v in zip(times, values, strict=True):
                if v is not None:
                    col.times.append(float(t))
                    col.values.append(v)
    for entity in out.values():
        for col in entity.values():
            col.sort()
    return out


def three_routes():
    """Three parallel 600 m routes 200 m apart (no conflicts), uav2 departs at 5 s."""
    start = np.array([[0.0, 0.0, 100.0], [0.0, 200.0, 100.0], [0.0, 400.0, 100.0]])
    goal = start + [600.0, 0.0, 0.0]
    return straight_routes(start, goal, np.full(3, 15.0), np.array([3.0, 4.0, 5.0]),
                           [SMALL] * 3, departure=[0.0, 0.0, 5.0])


# -- campaign databases ------------------------------------------------------------------------


def contents(db) -> dict:
    """Everything in a campaign database except wall-clock times, order-independent."""
    con = sqlite3.connect(db)
    cols = [r[1] for r in con.execute("PRAGMA table_info(simulations)") if r[1] != "wall_s"]
    out = {"simulations": sorted(con.execute(f"SELECT {', '.join(cols)} FROM simulations"))}
    for table in ("uavs", "los_events", "terrain_events", "snapshots", "campaign"):
        out[table] = sorted(con.execute(f"SELECT * FROM {table}"))
    con.close()
    return out

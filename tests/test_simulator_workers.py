"""The simulator's fleet split over worker processes (``skylane simulator --workers K``):
one MAVLink network (vehicle i on TCP base + 10 i with sysid i + 1, as ArduPilot SITL's
``-I i`` instances: ``libraries/AP_HAL_SITL/SITL_cmdline.cpp`` ``SITL_State::_parse_command_line``,
case 'I': ``_base_port += _instance * 10``), one ground-truth log, clean stops."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
import numpy as np
from pymavlink import mavutil

from companion.terrain.mesh import Mesh
from companion.terrain.terrain import Terrain
from simulator import sitl
from simulator.mavlink.server import PHYSICS_DT_S, ServerConfig, VehicleSpec
from simulator.mavlink.workers import SharedFleet, WorkerClock, WorkerFleet, split

SPEEDUP = 4.0


def start(tmp_path: Path, vehicles: int = 6, workers: int = 2, session: bool = False):
    """The CLI simulator (``session``: in a process group of its own); returns (process, base
    port, worker pids) once every port listens (it prints its banner after every worker has
    bound its ports)."""
    base = sitl.free_base_port(vehicles, start=41000)
    proc = subprocess.Popen(
        [sys.executable, "-m", "companion.cli", "simulator", "--vehicles", str(vehicles),
         "--workers", str(workers), "--base-port", str(base), "--speedup", str(SPEEDUP),
         "--log-dir", str(tmp_path), "--no-terrain", "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=session)
    banner = proc.stdout.readline()
    assert "worker processes (pids" in banner, (banner, proc.stderr.read())
    pids = [int(p) for p in banner.rsplit("(pids", 1)[1].strip(" )\n").split()]
    assert len(pids) == workers
    return proc, base, pids


def alive(pid: int) -> bool:
    """The process exists and is not a zombie (an orphan's zombie waits for a reaper)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state not in ("Z", "X")


def wait_gone(pids: list[int], bound_s: float = 15.0) -> list[int]:
    """The pids still alive after at most ``bound_s`` (a bound, not a measurement)."""
    end = time.monotonic() + bound_s
    while time.monotonic() < end and any(alive(p) for p in pids):
        time.sleep(0.1)
    return [p for p in pids if alive(p)]


def test_split_is_contiguous_and_even():
    """Workers get contiguous vehicle slices covering the fleet, sizes within one."""
    parts = split(250, 2)
    assert [(r.start, r.stop) for r in parts] == [(0, 125), (125, 250)]
    parts = split(7, 3)
    assert [i for r in parts for i in r] == list(range(7))
    assert max(map(len, parts)) - min(map(len, parts)) <= 1


def test_no_worker_runs_more_than_one_step_ahead():
    """The shared clock: with the wall clock far ahead, a worker may take the step after
    the slowest worker's last one, never two; and no step whose buffer slot (step - 2)
    the coordinator has not checked yet."""
    sh = SharedFleet(4, 2)
    sh.wall0[0] = time.monotonic() - 1e6  # wall time is not the limit here
    clock = WorkerClock(sh, 1.0, None)
    clock._next_check = float("inf")  # no coordinator pipe in this test
    sh.done[:] = 5, 6
    sh.checked[0] = 5
    allowed = clock.now()
    assert allowed >= 6 * PHYSICS_DT_S  # the slow worker may take step 6
    assert allowed < 7 * PHYSICS_DT_S  # the fast one may not take step 7 yet
    sh.done[:] = 6, 6
    sh.checked[0] = 4
    assert clock.now() < 7 * PHYSICS_DT_S  # step 7 would overwrite unchecked step 5
    sh.checked[0] = 6
    assert 7 * PHYSICS_DT_S <= clock.now() < 8 * PHYSICS_DT_S


def test_every_vehicle_answers_on_its_port_with_its_sysid_and_sigterm_stops_all(tmp_path):
    """6 vehicles over 2 workers: vehicle i answers on TCP base + 10 i with sysid i + 1
    (HEARTBEAT source and its SYSID_THISMAV parameter, ArduPilot
    ``libraries/GCS_MAVLink/GCS_Param.cpp`` ``GCS_MAVLINK::handle_param_request_read``),
    whichever worker it lives in; SIGTERM to the coordinator stops every worker, exit code 0,
    one JSON summary with per-process CPU."""
    proc, base, pids = start(tmp_path)
    try:
        for i in range(6):
            m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{base + 10 * i}", source_system=255)
            try:
                hb = m.wait_heartbeat(timeout=15)
                assert hb is not None and hb.get_srcSystem() == i + 1
                m.mav.param_request_read_send(i + 1, 1, b"SYSID_THISMAV", -1)
                pv = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=10)
                assert pv is not None and pv.param_id == "SYSID_THISMAV"
                assert int(pv.param_value) == i + 1 and pv.get_srcSystem() == i + 1
            finally:
                m.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["workers"] == 2 and summary["vehicles"] == 6
    procs = summary["cpu_per_process"]
    assert [p["process"] for p in procs] == ["coordinator", "worker 0", "worker 1"]
    assert [p["vehicles"] for p in procs[1:]] == [[1, 3], [4, 6]]
    assert all(p["cpu_percent"] is not None for p in procs)
    assert wait_gone(pids) == []
    assert sorted(p.name for p in tmp_path.glob("*.tlog")) == \
        [f"vehicle_{i}.tlog" for i in range(1, 7)]


def test_ctrl_c_to_the_process_group_stops_everything_cleanly(tmp_path):
    """Ctrl-C at a terminal signals the whole foreground process group (coordinator and
    workers): exit code 0 and the summary, every worker gone."""
    proc, base, pids = start(tmp_path, session=True)
    m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{base}", source_system=255)
    try:  # telemetry flows: the fleet's clock runs (before, Ctrl-C ends the start-up: 130)
        assert m.wait_heartbeat(timeout=15) is not None
    finally:
        m.close()
    os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["workers"] == 2 and "worker_errors" not in summary
    assert all(p["cpu_percent"] is not None for p in summary["cpu_per_process"])
    assert wait_gone(pids) == []


def test_sigkill_of_the_coordinator_leaves_no_worker(tmp_path):
    """A SIGKILLed coordinator cannot clean up: its workers notice the closed pipe (and
    the kernel's parent-death signal) and exit on their own."""
    proc, _, pids = start(tmp_path)
    assert all(alive(p) for p in pids)
    proc.kill()
    proc.wait(timeout=10)
    assert wait_gone(pids) == []


def _climb_pairs(server) -> None:
    """In each worker: vehicles 2, 3 (one per side of the split) and 5, 6 (both in worker
    1) take off, and vehicle 4 (worker 1) alone, towards a wall; vehicle 1 stays on the
    ground (no separation check for it)."""
    for k, pilot in enumerate(server.pilots):
        if server.index_offset + k in (1, 2, 3, 4, 5):
            pilot.armed = True
            pilot.params["TKOFF_ALT"].value = 60.0
            pilot.start_takeoff()


def _wall() -> Terrain:
    """A 100 m wide, 300 m tall wall across y = 30 m for x in 250..350 m."""
    v = np.array([[250.0, 30.0, 0.0], [350.0, 30.0, 0.0], [350.0, 30.0, 300.0],
                  [250.0, 30.0, 300.0]])
    return Terrain.from_mesh(Mesh(v, np.array([[0, 1, 2], [0, 2, 3]]), source="wall"))


def test_ground_truth_of_every_worker_lands_in_the_one_log(tmp_path):
    """Two vehicles 1 m apart climbing side by side, one in each worker, and a close pair
    within worker 1: both losses of separation are in the single ground_truth.jsonl, written
    by the coordinator from the shared positions, once each (when the overlap starts); a
    vehicle of worker 1 flying into a wall: its terrain contact, sent by its worker, too."""
    homes = [(-300.0, 0.0), (0.0, 0.0), (1.0, 0.0), (300.0, 0.0), (600.0, 0.0), (601.0, 0.0)]
    specs = [VehicleSpec((x, y, 0.0), 0.0) for x, y in homes]  # noses north, +y
    base = sitl.free_base_port(6, start=43000)
    config = ServerConfig(base_port=base, speedup=SPEEDUP, log_dir=tmp_path)
    fleet = WorkerFleet(specs, config, _wall(), 2, prepare=_climb_pairs)
    try:
        stats = fleet.run(6.0)  # simulated seconds
    finally:
        fleet.close()
    assert stats["workers"] == 2 and stats["sim_s"] >= 6.0
    records = [json.loads(line) for line in (tmp_path / "ground_truth.jsonl").open()]
    losses = [r for r in records if r["event"] == "loss_of_separation"]
    assert sorted(r["sysids"] for r in losses) == [[2, 3], [5, 6]]
    assert all(0.0 < r["t"] <= 0.1 for r in losses)  # at the first airborne step
    hits = [r for r in records if r["event"] == "terrain_collision"]
    assert [r["sysid"] for r in hits] == [4] and abs(hits[0]["position"][1] - 30.0) < 5.0
    assert list(tmp_path.glob("ground_truth*")) == [tmp_path / "ground_truth.jsonl"]


def test_more_workers_than_vehicles_is_a_user_error():
    """Bad input: exit code 2 and one line naming the flag."""
    proc = subprocess.run([sys.executable, "-m", "companion.cli", "simulator", "--vehicles", "3",
                           "--workers", "5", "--no-terrain"], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "--workers" in proc.stderr


def test_a_dead_worker_stops_the_fleet_with_exit_code_1(tmp_path):
    """A worker killed under the coordinator: its vehicles' clock share stops, so the
    coordinator stops the other workers and exits 1, naming the lost worker."""
    proc, _, pids = start(tmp_path)
    os.kill(pids[1], signal.SIGKILL)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 1, err
    assert "simulator worker lost" in out, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert len(summary["worker_errors"]) == 1
    assert wait_gone(pids) == []

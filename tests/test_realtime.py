"""The companion as a real-time flight process: ready before it arms anything (no kernel first
used in flight, proved from an empty numba cache with a core burning), a link loop that a slow
autonomy cannot silence, progress on stderr, and a stop that leaves vehicles safe."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

from companion import progress, readiness
from companion.control import ControlWorker
from simulator.cold_start import burning_core
from tests.conftest import REPO
from tests.fixtures import CLI, HEAD_ON, start_head_on_simulator, wait_en_route


def test_kernel_inventory_names_a_kernel_first_used_later():
    from companion import model

    before = readiness.kernel_signatures()
    assert "companion.avoidance.prediction.predict" in before
    model.velocity(np.zeros((2, 7), dtype=np.float32))  # a signature nothing else uses
    assert "companion.model.velocity" in readiness.first_used_since(before)
    assert readiness.first_used_since(readiness.kernel_signatures()) == []


def test_worker_reports_a_late_job_once_and_returns_its_result():
    release = threading.Event()

    def step(inp):
        if inp == "boom":
            raise ValueError("bad cycle")
        return release.wait(30) and inp

    worker = ControlWorker(step)
    worker.submit(42, deadline=10.0)
    assert worker.busy and worker.harvest() is None
    assert not worker.overdue(9.9) and not worker.late
    assert worker.overdue(10.5) and worker.late
    assert not worker.overdue(11.0)  # counted once per job
    with pytest.raises(RuntimeError):
        worker.submit(1)  # one job at a time
    release.set()
    deadline = time.monotonic() + 30
    while (out := worker.harvest()) is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert out == 42 and not worker.busy

    worker.submit("boom")
    while worker.busy and worker._job is not None and not worker._job.done():
        time.sleep(0.01)
    with pytest.raises(ValueError, match="bad cycle"):
        worker.harvest()
    worker.close()


def _first_fortran_velocity(inp):
    from companion import model

    if inp == "boom":
        raise ValueError("bad cycle")
    model.velocity(np.asfortranarray(np.zeros((2, 7))))  # a layout nothing else uses
    return inp * 2


def test_compute_process_answers_counts_late_steps_and_reports_its_kernels():
    """The forked compute process: results, a step's error raised in the parent, a late
    step counted once, and the kernels it used first (which the parent cannot see)."""
    from companion.control import ControlProcess

    base = readiness.kernel_signatures()
    proc = ControlProcess(_first_fortran_velocity, lambda: readiness.first_used_since(base))
    try:
        proc.submit(21, deadline=5.0)
        assert proc.busy and not proc.overdue(4.0)
        assert proc.overdue(6.0) and proc.late and not proc.overdue(7.0)
        deadline = time.monotonic() + 60
        while (out := proc.harvest()) is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert out == 42 and not proc.busy
        proc.submit("boom")
        while proc.busy:
            try:
                proc.harvest()
            except RuntimeError as exc:
                assert "bad cycle" in str(exc)
                break
            time.sleep(0.01)
        else:
            raise AssertionError("the step's error was not raised")
        assert proc.report() == ["companion.model.velocity"]
        assert "companion.model.velocity" not in readiness.first_used_since(base)
    finally:
        proc.close()


_ORPHAN = """
import sys, time
from companion.control import ControlProcess
proc = ControlProcess(lambda inp: inp)
print(proc._proc.pid, flush=True)
time.sleep(600)
"""


def test_compute_process_ends_with_its_parent_even_when_the_parent_is_killed():
    parent = subprocess.Popen([sys.executable, "-c", _ORPHAN], stdout=subprocess.PIPE,
                              text=True, cwd=REPO)
    child = int(parent.stdout.readline())
    parent.kill()
    parent.wait(timeout=30)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        try:
            os.kill(child, 0)
        except ProcessLookupError:
            return
        time.sleep(0.1)
    os.kill(child, signal.SIGKILL)
    raise AssertionError("the compute process outlived its SIGKILLed parent")


def test_a_runtime_whose_link_cannot_open_leaves_no_compute_process(default_city):
    import multiprocessing

    from companion.errors import UserError
    from companion.mavlink.geo import GeoFrame
    from companion.routes import straight_routes
    from companion.runtime import CompanionRuntime
    from companion.vehicles import load_vehicle_classes

    cls = load_vehicle_classes()["multirotor-delivery"]
    routes = straight_routes([[0.0, 0.0, 150.0]], [[300.0, 0.0, 150.0]], [10.0], [3.0], [cls])
    before = set(multiprocessing.active_children())
    with pytest.raises((UserError, OSError)):
        CompanionRuntime(routes, ["tcp:127.0.0.1:1"], GeoFrame.from_frame(
            default_city.mesh.frame), default_city.collider)
    assert set(multiprocessing.active_children()) == before


def test_progress_lines_round_trip_through_a_parent():
    buf = io.StringIO()
    child = progress.open_progress("jsonl", buf)
    child.stage("compiling kernels")
    snap = {"phases": {"preparing": 0, "waiting": 1, "climbing": 0, "en route": 2,
                       "arrived": 1, "landed": 0, "lost": 0},
            "activations": 3, "resolution_failures": 0, "deadline_misses": 1,
            "vehicle_time_s": 12.5, "wall_s": 4.0}
    child.update(snap)
    out = io.StringIO()
    parent = progress.PlainProgress(out)
    lines = buf.getvalue().splitlines()
    assert all(progress.relay(line, parent) for line in lines)
    assert not progress.relay("Traceback (most recent call last):", parent)
    assert not progress.relay('{"progress": 3}', parent)
    assert not progress.relay("{not json", parent)
    text = out.getvalue()
    assert "skylane: compiling kernels" in text
    assert "2 en route" in text and "3 activations" in text and "1 deadline misses" in text
    assert isinstance(progress.open_progress("auto", io.StringIO()), progress.PlainProgress)
    quiet = io.StringIO()
    progress.open_progress("none", quiet).stage("x")
    assert quiet.getvalue() == ""


@pytest.mark.slow
def test_fresh_machine_main_job_with_a_busy_core(tmp_path):
    """The README main job in a fresh process, every kernel compiled from an empty numba
    cache, while another process burns a core: 4/4 arrive, no collision, no loss of
    separation, and no kernel was loaded or compiled for the first time in flight. On the way
    the companion identified SITL's default wind (3 m/s from 225 deg: SIM_WIND_DIR is where it
    blows from, `SIM_Aircraft.cpp` `Aircraft::update_wind`) on the fixed-wings within 0.6 m/s,
    none for the copter, and the agile plane's climb angle well below its class value (its
    TECS_CLMB_MAX climb, `AP_TECS::_update_height_demand`)."""
    cache = tempfile.mkdtemp(prefix="numba-", dir=tmp_path)
    env = dict(os.environ, NUMBA_CACHE_DIR=cache)
    with burning_core():
        proc = subprocess.run([*CLI, "sitl", str(REPO / "missions" / "crossing.yaml"),
                               "--json", "--strict", "--log-dir", str(tmp_path / "logs")], env=env,
                              capture_output=True, text=True, timeout=1500, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    assert r["arrived"] == r["uavs"] == 4, r
    assert r["terrain_collisions"] == 0 and r["losses_of_separation"] == 0, r
    assert r["kernels_first_used_in_flight"] == [], r
    assert r["conformance"]["entries"] == 0, r["conformance"]  # nothing ArduPilot refuses
    assert r["tlogs"] == [f"vehicle_{i}.tlog" for i in range(1, 5)]
    assert r["ready_s"] > 0 and r["autonomy_cycles"] > 0
    ident = r["identified"]
    for sysid in ("1", "3", "4"):  # fixed-wings: wind (+2.12, +2.12) ENU
        assert np.hypot(*(np.array(ident[sysid]["wind_mps"]) - 2.12)) < 0.6, ident
    assert ident["2"]["wind_mps"] == [0.0, 0.0], ident  # the copter holds its track
    assert ident["3"]["gamma_max_deg"] < 20.0, ident  # class 25 deg; TECS climbs 5 m/s
    assert os.listdir(cache), "the kernels were not compiled into the empty cache"
    # progress went to stderr (stdout is the JSON alone), the preparation included
    assert "ready in" in proc.stderr and "arrived" in proc.stderr
    assert len(proc.stdout.strip().splitlines()) == 3  # two summary lines + the JSON


def _fly_head_on(tmp_path, stall_every: int, stall_s: float) -> dict:
    """The companion in this process against a simulator process; every ``stall_every``-th
    control step that runs an avoidance cycle stalls ``stall_s`` wall seconds (a machine too
    slow for its fleet)."""
    from companion import runtime as rt
    from companion.mavlink.geo import GeoFrame
    from companion.mission import load_mission
    from companion.planner.planner import RoutePlanner, plan_mission
    from companion.routes import routes_from_mission
    from companion.terrain.terrain import load_terrain
    from companion.vehicles import load_vehicle_classes

    classes = load_vehicle_classes()
    mission = load_mission(HEAD_ON, classes)
    terrain = load_terrain(mission.resolved_terrain(HEAD_ON), seed=mission.seed)
    plans = plan_mission(RoutePlanner(terrain), mission, classes)
    routes = routes_from_mission(mission, classes, plans)
    real = rt.control_step
    calls = {"n": 0}

    def slow_step(autonomy, gains, inp):
        out = real(autonomy, gains, inp)
        if out.cycled:
            calls["n"] += 1
            if calls["n"] % stall_every == 0:
                time.sleep(stall_s)
        return out

    sim, _, urls = start_head_on_simulator(tmp_path)
    try:
        rt.control_step = slow_step
        runtime = rt.CompanionRuntime(routes, urls[1::2], GeoFrame.from_frame(
            terrain.mesh.frame), terrain.collider, mission.avoidance.config(),
            sysids=mission.sysids)
        result = runtime.run(timeout_s=400, link_timeout_s=mission.companion.link_timeout_s)
    finally:
        rt.control_step = real
        sim.terminate()
        sim.wait(timeout=10)
    truth = [json.loads(line) for line in (tmp_path / "ground_truth.jsonl").open()]
    result["truth"] = [e["event"] for e in truth]
    return result


@pytest.mark.slow
def test_a_stalled_autonomy_is_counted_and_never_silences_the_link(tmp_path):
    """Every 4th avoidance cycle takes 3 s of wall time (12 s of vehicle time at 4x, four
    times the vehicles' GCS failsafe timeout): each is a deadline miss, the loop keeps the
    heartbeats and the guided targets going on the last validated intent, no vehicle goes
    to failsafe, both arrive, and the ground truth has no collision."""
    r = _fly_head_on(tmp_path, stall_every=4, stall_s=3.0)
    assert r["deadline_misses"] >= 2, r
    assert r["fallback_steps"] >= 4, r  # the loop flew the routes itself meanwhile
    assert r["max_heartbeat_gap_s"] < 1.5, r  # a blocked loop would show >= 3 s
    assert r["links_lost"] == 0 and r["vehicles_lost"] == 0
    assert r["arrived"] == 2
    assert "terrain_collision" not in r["truth"] and "loss_of_separation" not in r["truth"]
    assert not any(e["event"].startswith("disarmed") for e in r["events"])


@pytest.mark.slow
def test_sigterm_in_flight_leaves_airborne_vehicles_loitering_and_says_which(tmp_path):
    sim, base, urls = start_head_on_simulator(tmp_path)
    try:
        comp = subprocess.Popen([*CLI, "companion", str(HEAD_ON), *urls, "--json",
                                 "--progress", "jsonl"], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        wait_en_route(comp, 2)
        comp.send_signal(signal.SIGTERM)
        out, err = comp.communicate(timeout=60)
        assert comp.returncode == 143, err
        r = json.loads(out.strip().splitlines()[-1])
        assert r["stopped_by"] == "signal 15"
        assert r["left_safe"] == {"uav1": "LOITER", "uav2": "LOITER"}
        assert "left in a safe state: uav1 (LOITER), uav2 (LOITER)" in out
        watch = mavutil.mavlink_connection(f"tcp:127.0.0.1:{base}", source_system=203)
        modes = set()
        end = time.time() + 20
        while time.time() < end and 5 not in modes:
            hb = watch.recv_match(type="HEARTBEAT", blocking=True, timeout=1)
            if hb is not None and hb.get_srcComponent() == 1:
                modes.add(hb.custom_mode)
        watch.close()
        assert 5 in modes  # the copters' LOITER (ArduCopter/mode.h), still armed and flying
    finally:
        sim.terminate()
        sim.wait(timeout=10)


def test_a_link_that_never_carries_a_frame_ends_the_run(default_city, monkeypatch):
    """A vehicle never heard (its link up, but silent: --link-loss 1.0 in the issue) is left on
    the ground as not launched after NEVER_HEARD_S, and the run ends instead of waiting for
    its 30-minute timeout (found: a link never heard was never counted as lost)."""
    import socket as socket_

    from companion import runtime
    from companion.mavlink.geo import GeoFrame
    from companion.routes import straight_routes
    from companion.vehicles import load_vehicle_classes

    monkeypatch.setattr(runtime, "NEVER_HEARD_S", 2.0)
    with socket_.socket(socket_.AF_INET, socket_.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cls = load_vehicle_classes()["multirotor-delivery"]
    routes = straight_routes([[0.0, 0.0, 150.0]], [[300.0, 0.0, 150.0]], [10.0], [3.0], [cls])
    rt = runtime.CompanionRuntime(routes, [f"udpin:127.0.0.1:{port}"], GeoFrame.from_frame(
        default_city.mesh.frame), default_city.collider)
    t0 = time.monotonic()
    summary = rt.run(timeout_s=120.0, link_timeout_s=1.0)
    assert time.monotonic() - t0 < 30.0  # not the timeout
    assert summary["not_launched"] == 1
    assert summary["not_launched_why"][routes.ids[0]].startswith("never heard")
    assert summary["stopped_by"] is None

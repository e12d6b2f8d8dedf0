"""The fleet view in a child process: the same recording as in-process, errors surfaced,
nothing half-written when either side dies."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from companion.avoidance.config import AvoidanceConfig
from companion.errors import UserError
from companion.telemetry.rerun_view import FleetView
from companion.telemetry.static import log_scene
from companion.telemetry.view_process import ViewProcess
from simulator.fleet import SimConfig, simulate, straight_routes
from tests.conftest import REPO
from tests.fixtures import SMALL, read_rrd, three_routes


def head_on_routes():
    start = np.array([[0.0, 0.0, 100.0], [1000.0, 0.0, 100.0], [0.0, 300.0, 100.0]])
    goal = np.array([[1000.0, 0.0, 100.0], [0.0, 0.0, 100.0], [1000.0, 300.0, 100.0]])
    return straight_routes(start, goal, np.full(3, 15.0), np.full(3, 3.0), [SMALL] * 3)


def test_process_view_records_what_the_in_process_view_records(tmp_path):
    routes = head_on_routes()
    config = SimConfig(t_max=60.0, avoidance=AvoidanceConfig())
    recs = {}
    for name, kind in (("inline", FleetView), ("child", ViewProcess)):
        with kind.open(routes.ids, record=tmp_path / f"{name}.rrd") as view:
            log_scene(view, routes)
            result = simulate(routes, None, config, view=view)
        assert result.avoidance.activations >= 1
        recs[name] = read_rrd(tmp_path / f"{name}.rrd")
    inline, child = recs["inline"], recs["child"]
    assert set(inline) == set(child) and "/events/activation" in child
    for entity, components in inline.items():
        if entity.startswith("/__properties"):  # the recording's start time
            continue
        assert set(components) == set(child[entity]), entity
        for comp, col in components.items():
            other = child[entity][comp]
            np.testing.assert_array_equal(col.times, other.times, err_msg=f"{entity} {comp}")
            assert col.values == other.values, f"{entity} {comp}"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["child.rrd", "inline.rrd"]


def test_callers_may_reuse_their_buffers(tmp_path):
    out = tmp_path / "r.rrd"
    pos = np.zeros((2, 3))
    with ViewProcess(["a", "b"], record=out) as view:
        for k in range(5):
            pos[:, 0] = k  # the same buffer, changed after each call
            view.log_fleet(float(k), pos, np.zeros(2), np.zeros(2, np.uint8))
    got = read_rrd(out)["/world/uavs"]["Points3D:positions"]
    assert [v[0][0] for v in got.values] == [0, 1, 2, 3, 4]


def test_rates_are_answered_in_the_caller_like_the_view(tmp_path):
    with ViewProcess(["a"], record=tmp_path / "r.rrd", every_s=0.5) as view:
        logged = [view.log_fleet(t, np.zeros((1, 3)), np.zeros(1), np.zeros(1, np.uint8))
                  for t in np.arange(0.0, 2.01, 0.1)]
        assert view.stats_due(0.0) and view.log_stats(0.0, {"x": 1})
        assert not view.stats_due(0.5) and not view.log_stats(0.5, {"x": 2})
    assert [round(t, 1) for t, ok in zip(np.arange(0.0, 2.01, 0.1), logged, strict=True) if ok] == [
        0.0, 0.5, 1.0, 1.5, 2.0]
    assert len(read_rrd(tmp_path / "r.rrd")["/world/uavs"]["Points3D:positions"].times) == 5


def test_bad_paths_fail_in_the_caller_before_a_child_starts(tmp_path):
    with pytest.raises(UserError, match=r"must end in \.rrd"):
        ViewProcess(["a"], record=tmp_path / "x.txt")
    with pytest.raises(UserError, match="choose a recording"):
        ViewProcess(["a"])
    assert list(tmp_path.iterdir()) == []


def test_an_error_in_the_child_is_raised_here_and_leaves_no_file(tmp_path):
    out = tmp_path / "r.rrd"
    view = ViewProcess(["a", "b"], record=out)
    with pytest.raises(ValueError):  # 3 rows for 2 vehicles: refused here, at once
        view.log_fleet(0.0, np.zeros((3, 3)), np.zeros(3), np.zeros(3, np.uint8))
    view.log_terrain(np.zeros((3, 3)), np.array([[0, 1, 7]]))  # no vertex 7: fails there
    with pytest.raises(UserError, match="rerun view"):
        view.flush()
    with pytest.raises(UserError, match="rerun view"):
        view.log_stats(1.0, {"x": 1.0})  # and every later call
    view.abort()
    assert list(tmp_path.iterdir()) == []


def test_abort_leaves_no_file(tmp_path):
    routes = three_routes()
    with pytest.raises(RuntimeError), ViewProcess(routes.ids, record=tmp_path / "r.rrd") as v:
        v.log_fleet(0.0, routes.waypoints[:, 0], np.zeros(3), np.zeros(3, np.uint8))
        raise RuntimeError("simulation died")
    assert list(tmp_path.iterdir()) == []


def test_the_child_removes_its_partial_file_when_the_caller_is_killed(tmp_path):
    script = textwrap.dedent(f"""
        import sys, time
        import numpy as np
        from companion.telemetry.view_process import ViewProcess
        view = ViewProcess(["a"], record={str(tmp_path / "r.rrd")!r})
        for k in range(100):
            view.log_fleet(0.1 * k, np.zeros((1, 3)), np.zeros(1), np.zeros(1, np.uint8))
        view.flush()
        print(view._proc.pid, flush=True)
        time.sleep(60)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=REPO, stdout=subprocess.PIPE,
                            text=True)
    child = int(proc.stdout.readline())
    assert any(p.name.endswith(".tmp") for p in tmp_path.iterdir())  # being written
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    deadline = time.time() + 20
    while time.time() < deadline and (_alive(child) or list(tmp_path.iterdir())):
        time.sleep(0.1)
    assert not _alive(child) and list(tmp_path.iterdir()) == []


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:
        return f.read().split()[2] != "Z"

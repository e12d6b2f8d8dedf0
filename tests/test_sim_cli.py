"""``skylane sim`` and ``skylane bench sim`` as a user runs them (subprocess, real files)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.conftest import REPO

CROSSING = REPO / "missions" / "crossing.yaml"


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "companion.cli", *args], capture_output=True,
                          text=True, timeout=300)


def test_sim_crossing_mission_json_summary():
    proc = run("sim", str(CROSSING), "--json")
    assert proc.returncode == 0, proc.stderr
    d = json.loads(proc.stdout.strip().splitlines()[-1])
    for key in ("uavs", "sim_s", "wall_s", "realtime_factor", "arrived", "terrain_collisions",
                "uav_conflicts"):
        assert key in d
    assert d["uavs"] == 4 and d["arrived"] == 4 and d["terrain_collisions"] == 0
    # the file times two pairs to meet: avoidance resolves both, without it both happen
    assert d["avoidance"] and d["activations"] >= 2 and d["resolution_failures"] == 0
    assert d["losses_of_separation"] == 0
    off = run("sim", str(CROSSING), "--json", "--no-avoidance")
    d_off = json.loads(off.stdout.strip().splitlines()[-1])
    assert not d_off["avoidance"] and d_off["losses_of_separation"] == 2


def test_bench_sim_reports_throughput():
    proc = run("bench", "sim", "--uavs", "20", "--sim-seconds", "30", "--json",
               "--no-avoidance")
    assert proc.returncode == 0, proc.stderr
    d = json.loads(proc.stdout.strip().splitlines()[-1])
    assert d["uavs"] == 20 and d["steps"] == 300 and not d["avoidance"]
    assert d["realtime_factor"] > 10 and d["uav_steps_per_s"] > 0


def test_bench_sim_with_avoidance_reports_counters():
    proc = run("bench", "sim", "--uavs", "12", "--sim-seconds", "40", "--json")
    assert proc.returncode == 0, proc.stderr
    d = json.loads(proc.stdout.strip().splitlines()[-1])
    assert d["avoidance"] and d["uavs"] == 12
    for key in ("activations", "resolution_failures", "losses_of_separation", "avoidance_s"):
        assert key in d


MISSION = """version: 1
defaults: {{vehicle_class: fixed-wing-small, cruise_speed_mps: 15, exclusion_radius_m: 3,
            altitude_m: 150}}
vehicles:
  - {{id: a, start: [-438.8, -214.1], goal: [-89.8, 415.6]{extra}}}
{more}"""


@pytest.mark.parametrize(("extra", "more", "needle"), [
    (", vehicle_class: blimp", "", "vehicles[0].vehicle_class"),
    (", cruise_speed_mps: -3", "", "vehicles[0].cruise_speed_mps"),
    (", altitude_m: .nan", "", "vehicles[0].altitude_m"),
    ("", "  - {id: a, start: [0, 0], goal: [10, 10]}\n", "vehicles[1].id"),
])
def test_bad_missions_exit_2_with_one_line(tmp_path, extra, more, needle):
    path = tmp_path / "m.yaml"
    path.write_text(MISSION.format(extra=extra, more=more))
    proc = run("sim", str(path), "--json")
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and str(path) in lines[0]


def test_start_inside_a_building(tmp_path):
    from companion.terrain.citygen import generate_city

    city = generate_city()
    tallest = int(city.z_range[:, 1].argmax())
    x, y = city.footprints[tallest].mean(axis=0)
    path = tmp_path / "inside.yaml"
    path.write_text(MISSION.format(extra="", more="") + f"  - {{id: b, start: [{x}, {y}], "
                    f"goal: [-89.8, 415.6], altitude_m: {city.z_range[tallest, 1] / 2}}}\n")
    proc = run("sim", str(path))
    assert proc.returncode == 2
    assert "vehicles[1].start: inside a building" in proc.stderr


def test_sim_bad_step():
    proc = run("sim", str(CROSSING), "--dt", "0")
    assert proc.returncode == 2 and "--dt: must be in (0, 1] s" in proc.stderr

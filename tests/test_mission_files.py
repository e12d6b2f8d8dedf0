"""The shipped missions validate; malformed mission files fail with exit 2 and one line naming
the file, the field and the problem."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import yaml

from companion.cli import main
from companion.mission import load_mission
from tests.conftest import REPO

MISSIONS = sorted((REPO / "missions").glob("*.yaml"))
CLI = [sys.executable, "-m", "companion.cli"]
GOOD = {"version": 1, "terrain": None,
        "defaults": {"vehicle_class": "multirotor-delivery", "cruise_speed_mps": 10,
                     "exclusion_radius_m": 3, "altitude_m": 60},
        "vehicles": [{"id": "uav1", "start": [-242.4, -437.3], "goal": [242.4, 437.3]},
                     {"id": "uav2", "start": [242.4, 437.3], "goal": [-242.4, -437.3]}]}


def test_every_shipped_mission_validates():
    assert len(MISSIONS) >= 6
    for path in MISSIONS:
        mission = load_mission(path)
        assert len(mission.vehicles) >= 2, path
        assert len(set(mission.sysids)) == len(mission.vehicles)


def _with(change):
    doc = yaml.safe_load(yaml.safe_dump(GOOD))
    change(doc)
    return doc


def _set(path, value):
    def change(doc):
        node = doc
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value
    return change


def _drop(path):
    def change(doc):
        node = doc
        for key in path[:-1]:
            node = node[key]
        del node[path[-1]]
    return change


CASES = [
    ("wrong-type-altitude", _set(("defaults", "altitude_m"), "high"), "altitude_m"),
    ("wrong-type-start", _set(("vehicles", 0, "start"), "origin"), "vehicles[0].start"),
    ("start-3-numbers", _set(("vehicles", 0, "start"), [1, 2, 3]), "vehicles[0].start"),
    ("nan-goal", _set(("vehicles", 1, "goal"), [float("nan"), 0]), "vehicles[1].goal"),
    ("negative-speed", _set(("defaults", "cruise_speed_mps"), -3), "cruise_speed_mps"),
    ("speed-above-class", _set(("vehicles", 0, "cruise_speed_mps"), 90), "cruise_speed_mps"),
    ("unknown-key", _set(("vehicles", 0, "colour"), "red"), "vehicles[0].colour"),
    ("unknown-top-key", _set(("weather",), "rain"), "weather"),
    ("missing-start", _drop(("vehicles", 1, "start")), "vehicles[1].start"),
    ("missing-vehicles", _drop(("vehicles",)), "vehicles"),
    ("missing-version", _drop(("version",)), "version"),
    ("bad-version", _set(("version",), 7), "version"),
    ("unknown-class", _set(("vehicles", 0, "vehicle_class"), "jumbo"), "vehicle_class"),
    ("duplicate-id", _set(("vehicles", 1, "id"), "uav1"), "vehicles[1].id"),
    ("duplicate-sysid", lambda d: [v.update(sysid=7) for v in d["vehicles"]],
     "vehicles[1].sysid"),
    ("sysid-out-of-range", _set(("vehicles", 0, "sysid"), 300), "vehicles[0].sysid"),
    ("bad-url", _set(("vehicles", 0, "connect"), "serial:/dev/ttyUSB0"), "vehicles[0].connect"),
    ("bad-port", _set(("vehicles", 0, "connect"), "tcp:127.0.0.1:99999"), "vehicles[0].connect"),
    ("bad-gcs", _set(("companion",), {"gcs": "tcp:127.0.0.1:14550"}), "companion.gcs"),
    ("goal-and-waypoints", _set(("vehicles", 0, "waypoints"), [[0, 0]]), "vehicles[0]"),
    ("bad-avoidance-mode", _set(("avoidance",), {"mode": "chaos"}), "avoidance.mode"),
    ("negative-departure", _set(("vehicles", 0, "departure_s"), -1), "departure_s"),
    ("missing-plan-file", lambda d: d["vehicles"][0].update(plan="nowhere.plan"),
     "vehicles[0].plan"),
    ("goal-in-building", _set(("vehicles", 1, "goal"), None), "vehicles[1]"),
]


@pytest.fixture(scope="module")
def building_point():
    """A point inside a building of the default city (for the goal-in-building case)."""
    from companion.terrain.terrain import load_terrain

    t = load_terrain(None, seed=0)
    tri = t.mesh.vertices[t.mesh.faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    roof = np.flatnonzero((normal[:, 2] > 1e-3 * np.linalg.norm(normal, axis=1).clip(1e-9))
                          & (tri[:, :, 2].min(axis=1) > 100.0))[0]
    c = tri[roof].mean(axis=0)  # a roof above 100 m: at 60 m this point is inside
    assert t.collider.inside(np.array([[c[0], c[1], 60.0]]))[0]
    return [float(c[0]), float(c[1])]


@pytest.mark.parametrize("name, change, field", CASES, ids=[c[0] for c in CASES])
def test_malformed_mission_exits_2_with_one_line(tmp_path, capsys, name, change, field,
                                                 building_point):
    doc = _with(change)
    if name == "goal-in-building":
        doc["vehicles"][1]["goal"] = building_point
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(doc))
    code = main(["sim", str(path)])  # in-process: the same handler, without the start-up
    out = capsys.readouterr()
    assert code == 2, (name, out.out, out.err)
    lines = out.err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in out.err, out.err
    assert str(path) in lines[0] and field in lines[0], lines[0]


def test_not_yaml_and_duplicate_keys(tmp_path):
    for name, text, needle in [("tabs.yaml", "version: 1\nvehicles: [\n", "not valid YAML"),
                               ("dup.yaml", "version: 1\nversion: 1\n", "version")]:
        path = tmp_path / name
        path.write_text(text)
        proc = subprocess.run([*CLI, "sim", str(path)], capture_output=True, text=True,
                              timeout=60)
        assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
        assert needle in proc.stderr and str(path) in proc.stderr


def test_plan_files_become_vehicles(tmp_path):
    """A mission whose vehicles come from QGroundControl .plan files flies like the YAML one."""
    plans = tmp_path / "plans"
    plans.mkdir()
    proc = subprocess.run([*CLI, "plan", str(REPO / "missions" / "head-on.yaml"),
                           "--export-plan", str(plans)], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    doc = {"version": 1, "terrain": None,
           "defaults": {"vehicle_class": "multirotor-delivery", "exclusion_radius_m": 3},
           "vehicles": [{"id": "uav1", "plan": "plans/uav1.plan"},
                        {"id": "uav2", "plan": "plans/uav2.plan", "sysid": 9}]}
    path = tmp_path / "from-plans.yaml"
    path.write_text(yaml.safe_dump(doc))
    mission = load_mission(path)
    ref = load_mission(REPO / "missions" / "head-on.yaml")
    for got, want in zip(mission.vehicles, ref.vehicles, strict=True):
        assert abs(got.altitude_m - want.altitude_m) < 0.5
        assert max(abs(a - b) for a, b in zip(got.start, want.start, strict=True)) < 1.0
        assert max(abs(a - b) for a, b in zip(got.final_goal, want.final_goal,
                                              strict=True)) < 1.0
    assert mission.sysids == [1, 9]


def _laughs(levels: int, width: int = 10) -> str:
    """A "billion laughs" alias chain: ``width ** levels`` values from a few hundred bytes."""
    lines = ["x0: &x0 [" + ", ".join(["lol"] * width) + "]"]
    lines += [f"x{k}: &x{k} [" + ", ".join([f"*x{k - 1}"] * width) + "]"
              for k in range(1, levels + 1)]
    return "\n".join(lines)


_VALID = ("version: 1\ndefaults: {vehicle_class: multirotor-delivery, cruise_speed_mps: 10, "
          "exclusion_radius_m: 3, altitude_m: 60}\n")
_UAVS = ("vehicles:\n  - {id: uav1, start: [-242.4, -437.3], goal: [242.4, 437.3]}\n"
         "  - {id: uav2, start: [242.4, 437.3], goal: [-242.4, -437.3]}\n")

#: (id, document text, what the one line must say): hostile documents, bounded before they
#: are validated or quoted (companion/documents.py)
HOSTILE = [
    ("laughs-as-name", "version: 1\n" + _laughs(9) + "\nname: *x9\n", "aliases expand"),
    ("laughs-as-start", _VALID + "vehicles:\n  - id: uav1\n    goal: [1, 2]\n    start: "
     + "&s0 [" + ", ".join(["1.0"] * 10) + "]\n" + "\n".join(
         f"    w{k}: &s{k} [" + ", ".join([f"*s{k - 1}"] * 10) + "]" for k in range(1, 10))
     + "\n", "aliases expand"),
    ("laughs-as-waypoints", _VALID + "vehicles:\n  - {id: uav1, start: [0, 0], waypoints: "
     "&w0 [[1, 2], [3, 4]]}\n" + "\n".join(f"x{k}: &w{k} [" + ", ".join(
         [f"*w{k - 1}"] * 10) + "]" for k in range(1, 8)) + "\n", "aliases expand"),
    ("nested-1000-lists", _VALID + "name: " + "[" * 1000 + "]" * 1000 + "\n" + _UAVS,
     "nested too deeply"),
    ("nested-100-mappings", _VALID + "name: " + "{a: " * 100 + "1" + "}" * 100 + "\n" + _UAVS,
     "nested too deeply"),
    ("nested-block-70", _VALID + _UAVS + "name:\n" + "".join(
        "  " * (k + 1) + f"k{k}:\n" for k in range(70)) + "  " * 71 + "v\n",
     "nested too deeply"),
    ("alias-cycle", "version: 1\nname: &x [*x]\n", "refers to the value that contains it"),
    ("alias-cycle-mapping", "version: 1\nname: &m {a: *m}\n", "refers to the value"),
    ("huge-name-quoted", _VALID + _UAVS + "name: [" + ", ".join(["word"] * 50000) + "]\n",
     "name: must be a string"),
]


@pytest.mark.parametrize("name, text, needle", HOSTILE, ids=[c[0] for c in HOSTILE])
def test_hostile_mission_documents_are_refused_in_one_bounded_line(tmp_path, capsys, name,
                                                                   text, needle):
    path = tmp_path / f"{name}.yaml"
    path.write_text(text)
    code = main(["plan", str(path)])
    err = capsys.readouterr().err
    assert code == 2, (name, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert str(path) in lines[0] and needle in lines[0], lines[0]
    assert len(lines[0]) < 400 + len(str(path))  # the value is quoted in a few words


def test_a_mission_larger_than_the_document_limit_is_refused(tmp_path, capsys, monkeypatch):
    import companion.documents as documents

    monkeypatch.setattr(documents, "MAX_BYTES", 1000)
    path = tmp_path / "big.yaml"
    path.write_text(_VALID + _UAVS + "# " + "x" * 2000 + "\n")
    assert main(["plan", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith("bytes, larger than the 1,000 bytes such a file may be")
    assert str(path) in err


def test_many_waypoints_are_checked_in_linear_time(tmp_path):
    """100,000 waypoints: every leg is checked once (the check rebuilt the route per leg:
    minutes at this size)."""
    import time

    from companion.mission import parse_mission

    pts = [[float(k), float(k % 2)] for k in range(1, 100001)]
    doc = {**GOOD, "vehicles": [{"id": "uav1", "start": [0.0, 0.0], "waypoints": pts}]}
    t0 = time.process_time()
    mission = parse_mission(doc, "many")
    assert len(mission.vehicles[0].route) == 100001
    assert time.process_time() - t0 < 30.0  # linear: well under a second


def test_exported_json_schema_takes_every_example_and_refuses_a_bad_field(tmp_path):
    """`skylane mission schema -o FILE` writes a JSON Schema (draft 2020-12) that every shipped
    example mission satisfies, and that refuses what the loader refuses as a shape: an
    unknown field, a start that is not two numbers, a missing vehicles list."""
    import json

    import jsonschema

    out = tmp_path / "mission.schema.json"
    proc = subprocess.run([*CLI, "mission", "schema", "-o", str(out)], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    schema = json.loads(out.read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    validator = jsonschema.Draft202012Validator(schema)
    for path in MISSIONS:
        doc = yaml.safe_load(path.read_text())
        assert not list(validator.iter_errors(doc)), path.name
    good = yaml.safe_load((REPO / "missions" / "head-on.yaml").read_text())
    bad_start = {**good, "vehicles": [{**good["vehicles"][0], "start": [1.0]}]}
    for bad in ({**good, "colour": "red"}, bad_start,
                {k: v for k, v in good.items() if k != "vehicles"}):
        assert list(validator.iter_errors(bad))

"""Mission files: schema validation, one-line errors, terrain checks, fleet arrays, examples."""

from __future__ import annotations

import copy
import itertools
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from companion.errors import UserError
from companion.mission import (
    Mission,
    check_against_terrain,
    load_mission,
    parse_mission,
    points_inside,
)
from companion.model import V_MAX
from companion.routes import routes_from_mission
from companion.terrain.citygen import CityConfig, generate_city, grid_axes
from companion.terrain.mesh import make_mesh
from companion.terrain.terrain import Terrain, load_terrain
from companion.vehicles import load_vehicle_classes

MISSIONS = Path(__file__).resolve().parents[1] / "missions"
CLASSES = load_vehicle_classes()


def base_doc() -> dict:
    """A valid three-vehicle mission using defaults, overrides and waypoints."""
    return {
        "version": 1,
        "name": "test",
        "seed": 3,
        "terrain": None,
        "defaults": {"vehicle_class": "fixed-wing-small", "cruise_speed_mps": 15,
                     "exclusion_radius_m": 3, "altitude_m": 60},
        "vehicles": [
            {"id": "uav1", "start": [0, 0], "goal": [100, 50]},
            {"id": "uav2", "vehicle_class": "multirotor-delivery", "cruise_speed_mps": 8,
             "altitude_m": 80.5, "exclusion_radius_m": 2, "departure_s": 12,
             "start": [-10, 5], "waypoints": [[0, 100], [50, 100], [50, -20]]},
            {"id": "uav3", "start": [5, 5], "goal": [-5, -5], "cruise_speed_mps": 22},
        ],
    }  # fmt: skip


def write(tmp_path: Path, doc: object, name: str = "m.yaml") -> Path:
    path = tmp_path / name
    path.write_text(doc if isinstance(doc, str) else yaml.safe_dump(doc, sort_keys=False))
    return path


def error_of(path: Path) -> str:
    with pytest.raises(UserError) as info:
        load_mission(path)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(f"{path}: ")
    return msg


# -- valid files --------------------------------------------------------------------------------


def test_valid_mission_round_trips_into_arrays(tmp_path):
    path = write(tmp_path, base_doc())
    m = load_mission(path)
    assert (m.name, m.seed, m.terrain, len(m.vehicles)) == ("test", 3, None, 3)
    v1, v2, _ = m.vehicles
    assert (v1.vehicle_class, v1.cruise_speed_mps, v1.altitude_m) == ("fixed-wing-small", 15, 60)
    assert (v1.exclusion_radius_m, v1.departure_s, v1.final_goal) == (3, 0, (100, 50))
    assert v2.route == ((-10, 5), (0, 100), (50, 100), (50, -20)) and v2.goal is None
    a = routes_from_mission(m, CLASSES)
    assert a.ids == ("uav1", "uav2", "uav3")
    assert a.waypoints.shape == (3, 4, 3)
    np.testing.assert_array_equal(a.waypoints[:, 0], [[0, 0, 60], [-10, 5, 80.5], [5, 5, 60]])
    np.testing.assert_array_equal(a.n_waypoints, [2, 4, 2])
    assert a.n_waypoints.dtype == np.int64
    np.testing.assert_array_equal(a.waypoints[0], [[0, 0, 60], [100, 50, 60], [100, 50, 60],
                                                   [100, 50, 60]])  # fmt: skip
    np.testing.assert_array_equal(a.waypoints[1, :, :2], [[-10, 5], [0, 100], [50, 100], [50, -20]])
    np.testing.assert_array_equal(a.waypoints[:, :, 2], np.repeat([[60], [80.5], [60]], 4, axis=1))
    np.testing.assert_array_equal(a.altitude, [60, 80.5, 60])
    np.testing.assert_array_equal(a.cruise_speed, [15, 8, 22])
    np.testing.assert_array_equal(a.radius, [3, 2, 3])
    np.testing.assert_array_equal(a.departure, [0, 12, 0])
    small, multi = CLASSES["fixed-wing-small"], CLASSES["multirotor-delivery"]
    assert a.params.shape == (3, 8) and a.params.dtype == np.float64
    for column, key in enumerate(("tau_gamma", "tau_phi", "tau_v", "v_min", "v_max", "phi_max",
                                  "gamma_min", "gamma_max")):
        np.testing.assert_array_equal(a.params[:, column],
                                      [getattr(c, key) for c in (small, multi, small)])


def test_mission_is_frozen_and_validates_without_context():
    m = Mission.model_validate(base_doc())
    with pytest.raises(ValidationError):
        m.seed = 5
    with pytest.raises(ValidationError):
        m.vehicles[0].altitude_m = 1.0


def test_resolved_terrain(tmp_path):
    doc = base_doc()
    assert parse_mission(doc, "m.yaml").resolved_terrain(tmp_path / "m.yaml") is None
    doc["terrain"] = "city/manhattan.ply"
    m = parse_mission(doc, "m.yaml")
    assert m.resolved_terrain(tmp_path / "m.yaml") == tmp_path / "city" / "manhattan.ply"
    doc["terrain"] = str(tmp_path / "abs.ply")
    assert parse_mission(doc, "m.yaml").resolved_terrain("elsewhere/m.yaml") == tmp_path / "abs.ply"


# -- invalid files ------------------------------------------------------------------------------


def _set(*keys_and_value):
    """Mutator setting doc[k0][k1]... = value (the last argument)."""
    *keys, value = keys_and_value

    def mutate(doc: dict) -> None:
        target = doc
        for k in keys[:-1]:
            target = target[k]
        target[keys[-1]] = value

    return mutate


def _drop(*keys):
    def mutate(doc: dict) -> None:
        target = doc
        for k in keys[:-1]:
            target = target[k]
        del target[keys[-1]]

    return mutate


SPEED = "cruise_speed_mps"
BAD_DOCS = [  # (mutation, field path, start of the problem)
    (_set("version", 2), "version", "unsupported mission version 2"),
    (_set("version", "1"), "version", "unsupported mission version '1'"),
    (_drop("version"), "version", "required field missing"),
    (_set("seed", -1), "seed", "must be >= 0 (got -1)"),
    (_set("seed", 1.5), "seed", "must be an integer"),
    (_set("terrain", ""), "terrain", "must not be empty"),
    (_set("planner", {}), "planner", "unknown field"),
    (_set("vehicles", []), "vehicles", "must list at least one vehicle"),
    (_set("vehicles", 0, SPEED, -3), "vehicles[0].cruise_speed_mps", "must be > 0 (got -3)"),
    (_set("vehicles", 1, SPEED, 0), "vehicles[1].cruise_speed_mps", "must be > 0"),
    (_set("vehicles", 0, SPEED, 25), "vehicles[0].cruise_speed_mps",
     "must be within [9, 22] m/s for vehicle class 'fixed-wing-small' (got 25)"),
    (_set("vehicles", 1, SPEED, 2.5), "vehicles[1].cruise_speed_mps", "must be within [3, 20]"),
    (_set("defaults", SPEED, 30), "defaults.cruise_speed_mps", "must be within [9, 22]"),
    (_set("vehicles", 0, SPEED, "fast"), "vehicles[0].cruise_speed_mps", "must be a number"),
    (_set("vehicles", 0, SPEED, True), "vehicles[0].cruise_speed_mps", "must be a number"),
    (_set("vehicles", 2, SPEED, math.nan), "vehicles[2].cruise_speed_mps", "must be a finite"),
    (_set("vehicles", 1, "altitude_m", math.inf), "vehicles[1].altitude_m", "must be a finite"),
    (_set("defaults", "altitude_m", math.nan), "defaults.altitude_m", "must be a finite number"),
    (_set("vehicles", 0, "altitude_m", 0), "vehicles[0].altitude_m", "must be > 0"),
    (_set("vehicles", 0, "exclusion_radius_m", -1), "vehicles[0].exclusion_radius_m", "must be >"),
    (_set("vehicles", 1, "departure_s", -0.5), "vehicles[1].departure_s", "must be >= 0 (got -0.5"),
    (_drop("defaults"), "vehicles[0].vehicle_class",
     "required field missing (give it here or in defaults)"),
    (_drop("vehicles", 0, "id"), "vehicles[0].id", "required field missing"),
    (_set("vehicles", 1, "id", ""), "vehicles[1].id", "must not be empty"),
    (_set("vehicles", 1, "id", 7), "vehicles[1].id", "must be a string"),
    (_set("vehicles", 2, "id", "uav1"), "vehicles[2].id", "duplicate id 'uav1' (also vehicles[0]"),
    (_set("vehicles", 2, "id", "UAV1"), "vehicles[2].id",
     "duplicate id 'UAV1' (also vehicles[0]; ids are compared"),
    (_set("vehicles", 1, "id", "../../../escape"), "vehicles[1].id", "must be letters, digits"),
    (_set("vehicles", 1, "id", "./uav2"), "vehicles[1].id", "must be letters, digits"),
    (_set("vehicles", 1, "id", ".hidden"), "vehicles[1].id",
     "must be letters, digits, '.', '_' or '-', not starting with '.'"),
    (_set("vehicles", 1, "id", "a/b"), "vehicles[1].id", "must be letters, digits"),
    (_set("vehicles", 1, "id", "uav 2"), "vehicles[1].id", "must be letters, digits"),
    (_set("vehicles", 1, "id", "x" * 65), "vehicles[1].id", "is too long (at most 64 characters)"),
    (_set("vehicles", 1, "altitude_m", 1e308), "vehicles[1].altitude_m", "must be <= 5000"),
    (_set("defaults", "altitude_m", 6000.0), "defaults.altitude_m", "must be <= 5000"),
    (_set("vehicles", 0, "exclusion_radius_m", 1e9), "vehicles[0].exclusion_radius_m",
     "must be <= 200"),
    (_set("vehicles", 1, "departure_s", 1e300), "vehicles[1].departure_s", "must be <= 86400"),
    (_set("avoidance", {"horizon_s": 1e-9}), "avoidance.horizon_s", "must be >= 1"),
    (_set("avoidance", {"horizon_s": 1e6}), "avoidance.horizon_s", "must be <= 300"),
    (_set("avoidance", {"cycle_s": 1e9}), "avoidance.cycle_s", "must be <= 60"),
    (_set("avoidance", {"manoeuvres": []}), "avoidance.manoeuvres", "must not be empty"),
    (_set("companion", {"timeout_s": 1e300}), "companion.timeout_s", "must be <= 86400"),
    (_set("companion", {"design_wind_mps": 99.0}), "companion.design_wind_mps",
     "must be <= 30"),
    (_set("vehicles", 0, "vehicle_class", "blimp"), "vehicles[0].vehicle_class",
     "unknown vehicle class 'blimp' (known: fixed-wing-agile, fixed-wing-small, "
     "multirotor-delivery, quadplane-small)"),
    (_set("defaults", "vehicle_class", "blimp"), "defaults.vehicle_class", "unknown vehicle class"),
    (_set("vehicles", 0, "speed", 3), "vehicles[0].speed", "unknown field"),
    (_set("defaults", "departure", 3), "defaults.departure", "unknown field"),
    (_set("vehicles", 0, "waypoints", [[1, 2]]), "vehicles[0]",
     "give exactly one of goal or waypoints (got both)"),
    (_drop("vehicles", 2, "goal"), "vehicles[2]",
     "give exactly one of goal or waypoints (got neither)"),
    (_set("vehicles", 1, "waypoints", []), "vehicles[1].waypoints", "must list at least one point"),
    (_set("vehicles", 0, "start", [1, 2, 3]), "vehicles[0].start", "must be 2 numbers [x, y]"),
    (_set("vehicles", 0, "start", [1]), "vehicles[0].start", "must be 2 numbers [x, y]"),
    (_set("vehicles", 0, "goal", "north"), "vehicles[0].goal", "must be 2 numbers [x, y]"),
    (_set("vehicles", 0, "goal", [True, 1]), "vehicles[0].goal", "must be 2 numbers [x, y]"),
    (_set("vehicles", 0, "goal", {"x": 1, "y": 2}), "vehicles[0].goal", "must be 2 numbers"),
    (_set("vehicles", 0, "start", [0, math.nan]), "vehicles[0].start", "must be finite numbers"),
    (_set("vehicles", 1, "waypoints", 1, ["a", 2]), "vehicles[1].waypoints[1]", "must be 2 num"),
    (_set("vehicles", 1, "waypoints", 2, [0, -math.inf]), "vehicles[1].waypoints[2]",
     "must be finite"),
    (_set("vehicles", 1, "waypoints", 1, [0, 100]), "vehicles[1].waypoints[1]",
     "repeats the previous route point"),
    (_set("vehicles", 0, "goal", [0, 0]), "vehicles[0].goal", "repeats the previous route point"),
    (_set("vehicles", 1, "not a mapping"), "vehicles[1]", "must be a mapping"),
]  # fmt: skip


@pytest.mark.parametrize(("mutate", "field", "problem"), BAD_DOCS,
                         ids=[f"{f}: {p[:30]}" for _, f, p in BAD_DOCS])  # fmt: skip
def test_bad_field_names_its_path(tmp_path, mutate, field, problem):
    doc = base_doc()
    mutate(doc)
    path = write(tmp_path, doc)
    assert error_of(path).startswith(f"{path}: {field}: {problem}")


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("", "the top level must be a mapping of fields (got an empty file)"),
        ("- 1\n- 2\n", "the top level must be a mapping of fields (got a list)"),
        ("just text\n", "the top level must be a mapping of fields (got a str)"),
        ("version: 1\nvehicles: [unclosed\n", "not valid YAML (line 3:"),
        ("version: 1\nseed: 0\nseed: 1\n", "not valid YAML (line 3: duplicate key 'seed')"),
        ("version: 1\nseed: .nan\n", "seed: must be an integer (got nan)"),
    ],
)
def test_bad_file_is_one_line(tmp_path, text, expected):
    assert expected in error_of(write(tmp_path, text))


def test_missing_and_binary_files(tmp_path):
    assert error_of(tmp_path / "nope.yaml").endswith("nope.yaml: no such file")
    path = tmp_path / "bin.yaml"
    path.write_bytes(b"\xff\xfe\x00garbage")
    assert error_of(path).endswith("bin.yaml: not UTF-8 text (byte 0)")


def test_error_count_is_reported(tmp_path):
    doc = base_doc()
    doc["vehicles"][0]["cruise_speed_mps"] = -3
    doc["vehicles"][1]["altitude_m"] = -1
    doc["vehicles"][2]["start"] = "here"
    msg = error_of(write(tmp_path, doc))
    assert msg.endswith("vehicles[0].cruise_speed_mps: must be > 0 (got -3) (+2 more errors)")
    doc = base_doc()
    doc["defaults"]["altitude_m"] = -1  # inherited by two vehicles: reported once
    assert error_of(write(tmp_path, doc)).endswith("defaults.altitude_m: must be > 0 (got -1)")


# -- property tests ----------------------------------------------------------------------------

_coord = st.floats(-5000, 5000, allow_nan=False)
_xy = st.tuples(_coord, _coord)


@st.composite
def vehicles(draw, index: int) -> dict:
    name = draw(st.sampled_from(sorted(CLASSES)))
    vc = CLASSES[name]
    v = {"id": f"v{index}", "vehicle_class": name, "start": list(draw(_xy)),
         "altitude_m": draw(st.floats(0.5, 2000)),
         "cruise_speed_mps": draw(st.floats(vc.v_min, vc.v_max)),
         "exclusion_radius_m": draw(st.floats(0.1, 50)),
         "departure_s": draw(st.floats(0, 1e4))}  # fmt: skip
    points = draw(st.lists(_xy, min_size=1, max_size=5))
    route = [tuple(v["start"]), *points]
    if any(math.dist(p, q) < 1e-2 for p, q in itertools.pairwise(route)):
        points = [(x + 20 * (k + 1), y) for k, (x, y) in enumerate(points)]  # spread repeats
    if len(points) == 1 and draw(st.booleans()):
        v["goal"] = list(points[0])
    else:
        v["waypoints"] = [list(p) for p in points]
    return v


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 6).flatmap(lambda n: st.tuples(*[vehicles(i) for i in range(n)])))
def test_random_valid_vehicles_load(fleet):
    doc = {"version": 1, "vehicles": [copy.deepcopy(v) for v in fleet]}
    m = parse_mission(doc, "random.yaml", CLASSES)
    a = routes_from_mission(m, CLASSES)
    assert a.ids == tuple(v["id"] for v in fleet)
    for i, v in enumerate(fleet):
        route = [v["start"], *(v["waypoints"] if "waypoints" in v else [v["goal"]])]
        assert a.n_waypoints[i] == len(route)
        np.testing.assert_array_equal(a.waypoints[i, : len(route), :2], route)
        np.testing.assert_array_equal(a.waypoints[i, len(route):, :2],
                                      np.repeat([route[-1]], a.waypoints.shape[1] - len(route), 0))
        assert (a.waypoints[i, :, 2] == v["altitude_m"]).all()
        assert a.cruise_speed[i] == v["cruise_speed_mps"] and a.radius[i] == v["exclusion_radius_m"]
        assert a.params[i, V_MAX] == CLASSES[v["vehicle_class"]].v_max


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2), st.floats(max_value=0, allow_nan=False, allow_infinity=False))
def test_random_nonpositive_speeds_are_rejected(index, speed):
    doc = base_doc()
    doc["vehicles"][index]["cruise_speed_mps"] = speed
    with pytest.raises(UserError, match=rf"^m\.yaml: vehicles\[{index}\]\.cruise_speed_mps: "
                                        r"must be > 0"):  # fmt: skip
        parse_mission(doc, "m.yaml", CLASSES)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2),
       st.sampled_from(["altitude_m", "cruise_speed_mps", "exclusion_radius_m", "departure_s"]),
       st.sampled_from([math.nan, math.inf, -math.inf]))  # fmt: skip
def test_random_non_finite_values_are_rejected(index, field, value):
    doc = base_doc()
    doc["vehicles"][index][field] = value
    with pytest.raises(UserError, match=rf"vehicles\[{index}\]\.{field}: must be a finite number"):
        parse_mission(doc, "m.yaml", CLASSES)


# -- terrain checks -----------------------------------------------------------------------------


def _one_vehicle(start, altitude, goal=(0.0, 0.0), radius=3.0, **extra) -> Mission:
    v = {"id": "u", "vehicle_class": "fixed-wing-small", "cruise_speed_mps": 15,
         "exclusion_radius_m": radius, "altitude_m": altitude, "start": list(start), **extra}
    if "waypoints" not in extra:
        v["goal"] = list(goal)  # (0, 0) is an intersection of the default city: always clear
    return parse_mission({"version": 1, "vehicles": [v]}, "t.yaml", CLASSES)  # fmt: skip


def _unit_normals(mesh):
    tri = mesh.vertices[mesh.faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(n, axis=1)
    return tri, n / area2[:, None], area2


def test_start_inside_a_building(default_city):
    tri, n, area2 = _unit_normals(default_city.mesh)
    roof = np.flatnonzero((n[:, 2] > 0.99) & (tri[:, :, 2].min(axis=1) > 20))
    k = roof[np.argmax(area2[roof])]
    centre = tri[k].mean(axis=0)
    m = _one_vehicle(centre[:2], centre[2] / 2)
    with pytest.raises(UserError, match=r"^t\.yaml: vehicles\[0\]\.start: inside a building$"):
        check_against_terrain(m, default_city, "t.yaml")
    m = _one_vehicle((0, 0), centre[2] / 2, waypoints=[centre[:2].tolist()])
    with pytest.raises(UserError, match=r"vehicles\[0\]\.waypoints\[0\]: inside a building$"):
        check_against_terrain(m, default_city, "t.yaml")


def test_start_close_to_a_wall(default_city):
    tri, n, area2 = _unit_normals(default_city.mesh)
    walls = np.flatnonzero(np.abs(n[:, 2]) < 1e-9)
    for k in walls[np.argsort(-area2[walls])][:50]:  # a wall facing open space, 1.5 m out
        p = tri[k].mean(axis=0) + 1.5 * n[k]
        if abs(default_city.collider.clearance(p)[0] - 1.5) < 1e-6:
            break
    else:
        pytest.fail("no free-standing wall found")
    m = _one_vehicle(p[:2], p[2], radius=3.0)
    with pytest.raises(UserError, match=r"vehicles\[0\]\.start: within 3\.0 m of terrain "
                                        r"\(clearance 1\.5 m\)$"):  # fmt: skip
        check_against_terrain(m, default_city, "t.yaml")
    check_against_terrain(_one_vehicle(p[:2], p[2], radius=1.4), default_city, "t.yaml")


def test_outside_bounds_and_counts(default_city):
    m = _one_vehicle((5000, 0), 100, goal=(0, -9000))
    with pytest.raises(UserError, match=r"vehicles\[0\]\.start: outside the terrain bounds "
                                        r"\[-698\.7, 698\.2\] x \[-499\.9, 499\.3\] m "
                                        r"\(got \[5000, 0\]\) \(\+1 more\)$"):  # fmt: skip
        check_against_terrain(m, default_city, "t.yaml")


def _box(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """Closed box, faces CCW seen from outside."""
    v = np.array([[x, y, z] for z in (lo[2], hi[2]) for y in (lo[1], hi[1])
                  for x in (lo[0], hi[0])])  # fmt: skip
    f = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                  [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]])  # fmt: skip
    return v.astype(float), f


def test_points_inside_stacked_tiers_and_overhang():
    parts = [_box((0, 0, 0), (10, 10, 10)), _box((2, 2, 10), (8, 8, 20)),  # a 3-tier tower:
             _box((3, 3, 20), (7, 7, 30)),  # each floor coincides with the roof below
             _box((30, 0, 40), (40, 10, 50))]  # an overhang (a bridge deck) over open ground
    verts = np.vstack([v for v, _ in parts])
    faces = np.vstack([f + 8 * i for i, (_, f) in enumerate(parts)])
    terrain = Terrain.from_mesh(make_mesh(verts, faces))
    pts = {(5, 5, 5): True, (5, 5, 9.99): True, (5, 5, 15): True, (5, 5, 25): True,
           (1, 1, 15): False, (2.5, 2.5, 25): False, (5, 5, 35): False, (20, 5, 5): False,
           (35, 5, 10): False, (35, 5, 45): True, (35, 5, 55): False}  # fmt: skip
    inside = points_inside(terrain, np.array(list(pts), dtype=float))
    np.testing.assert_array_equal(inside, list(pts.values()))


def test_points_inside_matches_city_ground_truth(default_city):
    city = generate_city(CityConfig(seed=0))
    axes = grid_axes(city.config)
    ab = city.footprints @ axes.T  # prisms are boxes in grid coordinates
    lo, hi = ab.min(axis=1), ab.max(axis=1)
    rng = np.random.default_rng(7)
    k = rng.integers(0, len(ab), 1500)  # points in random prisms, then anywhere
    u = rng.uniform(0.001, 0.999, (1500, 3))
    z = city.z_range[k, 0] + u[:, 2] * (city.z_range[k, 1] - city.z_range[k, 0])
    pts = np.vstack([np.column_stack([(lo[k] + u[:, :2] * (hi[k] - lo[k])) @ axes, z]),
                     rng.uniform([-690, -490, 0.1], [690, 490, 300], (1500, 3))])  # fmt: skip
    q = pts[:, :2] @ axes.T
    truth = ((q[:, None] >= lo) & (q[:, None] <= hi)).all(axis=2)
    truth &= (pts[:, None, 2] >= city.z_range[:, 0]) & (pts[:, None, 2] <= city.z_range[:, 1])
    np.testing.assert_array_equal(points_inside(default_city, pts), truth.any(axis=1))


# -- the example corpus -------------------------------------------------------------------------

CORPUS = sorted(MISSIONS.glob("*.yaml"))


def test_corpus_is_not_empty():
    assert MISSIONS / "crossing.yaml" in CORPUS


@pytest.mark.parametrize("path", CORPUS, ids=[p.name for p in CORPUS])
def test_example_missions_load_and_clear_terrain(path, default_city):
    m = load_mission(path)
    where = m.resolved_terrain(path)
    terrain = default_city if where is None and m.seed == 0 else load_terrain(where, seed=m.seed)
    check_against_terrain(m, terrain, str(path))
    a = routes_from_mission(m, load_vehicle_classes())
    assert len(a.ids) == len(m.vehicles)
    if path.name == "crossing.yaml":  # straight legs are flyable without any planning
        assert len(m.vehicles) == 4 and (a.altitude == 150).all()
        for i in range(len(a.ids)):
            legs = a.waypoints[i, : a.n_waypoints[i]]
            assert not terrain.collider.sweep_hits(legs[:-1], legs[1:], a.radius[i]).any()

"""Route planner: obstacle maps, Voronoi roadmap, routes, validation and the paper's counting."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import shapely

from companion.errors import UserError
from companion.model import ModelParams
from companion.planner.obstacles import build_obstacle_map
from companion.planner.planner import PlannerConfig, PlanResult, RoutePlanner, Vehicle, rates
from companion.planner.roadmap import build_roadmap
from companion.planner.route import polyline_length
from companion.vehicles import load_vehicle_classes
from tests.conftest import REPO, boxes_terrain, shared_file

CLASSES = load_vehicle_classes()


def vehicle(cls="multirotor-delivery", speed=10.0, radius=2.0) -> Vehicle:
    return Vehicle(speed, radius, ModelParams.from_classes([CLASSES[cls]]).array[0])


# the four corner posts fix the map bounds to [-100, 100]^2
POSTS = [(-100, -100, -99, -99, 5), (99, -100, 100, -99, 5), (-100, 99, -99, 100, 5),
         (99, 99, 100, 100, 5)]


def test_roadmap_between_parallel_walls_is_the_midline():
    terrain = boxes_terrain([(-30, -80, -20, 80, 100), (20, -80, 30, 80, 100), *POSTS])
    omap = build_obstacle_map(terrain, 50.0, 2.0)
    roadmap = build_roadmap(omap)
    v = roadmap.vertices
    corridor = (np.abs(v[:, 0]) < 15) & (np.abs(v[:, 1]) < 60)
    assert corridor.sum() >= 5
    assert np.abs(v[corridor, 0]).max() < 1e-6  # equidistant from both walls: x = 0
    # and its recorded clearance is the distance to the inflated walls (20 - 3 = 17 m)
    e = roadmap.edges
    mid = 0.5 * (v[e[:, 0]] + v[e[:, 1]])
    inside = (np.abs(mid[:, 0]) < 1) & (np.abs(mid[:, 1]) < 60)
    np.testing.assert_allclose(roadmap.clearance[inside], 17.0, atol=0.5)


@pytest.mark.parametrize(("radius", "passes"), [(3.0, True), (5.0, False)])
def test_gap_narrower_than_the_inflated_vehicle_is_rejected(radius, passes):
    # a wall across the whole map with a 10 m gap; inflation is radius + 1 m on each side
    terrain = boxes_terrain([(-100, -2, -5, 2, 80), (5, -2, 100, 2, 80), *POSTS])
    planner = RoutePlanner(terrain)
    result = planner.plan(np.array([0.0, -60]), np.array([0.0, 60]), 40.0,
                          vehicle(radius=radius))
    assert result.failed is not passes
    if passes:
        path = shapely.LineString(result.waypoints[:, :2])
        assert path.intersects(shapely.box(-5, -2, 5, 2))  # through the gap
    else:
        assert "not reachable" in result.reason and result.replans == 0


def test_enclosed_courtyard_goal_fails_cleanly():
    ring = [(-50, -50, 50, -40, 60), (-50, 40, 50, 50, 60), (-50, -50, -40, 50, 60),
            (40, -50, 50, 50, 60)]
    terrain = boxes_terrain([*ring, *POSTS])
    result = RoutePlanner(terrain).plan(np.array([-80.0, 0]), np.array([0.0, 0]), 30.0,
                                        vehicle())
    assert result.failed and "not reachable" in result.reason
    above = RoutePlanner(terrain).plan(np.array([-80.0, 0]), np.array([0.0, 0]), 100.0,
                                       vehicle())
    assert not above.failed and len(above.waypoints) == 2  # open sky: the straight line


def test_routes_stay_in_free_space_and_clear_of_the_mesh(default_city):
    rng = np.random.default_rng(3)
    lo, hi = default_city.mesh.bounds()[:, :2]
    for mode in ("paper", "improved"):
        planner = RoutePlanner(default_city, PlannerConfig(mode=mode))
        omap, _ = planner.maps(60.0, 2.0)
        pts = rng.uniform(lo, hi, (200, 2))
        pts = pts[omap.points_free(pts)][:40]
        for a, b in zip(pts[::2], pts[1::2], strict=True):
            route = planner.route(a, b, 60.0, vehicle())
            assert route is not None
            line = shapely.LineString(route)
            assert omap.free.contains(line)
            assert not line.intersects(omap.footprints)
            p = np.column_stack([route, np.full(len(route), 60.0)])
            assert not default_city.collider.sweep_hits(p[:-1], p[1:], 2.0).any()


def test_accounting_matches_the_papers_definitions(default_city):
    """Sluggish fixed-wing in paper mode: replans happen; counts follow eqs 11-12 exactly."""
    rng = np.random.default_rng(4)
    planner = RoutePlanner(default_city, PlannerConfig(mode="paper", alternatives=3))
    omap, _ = planner.maps(40.0, 3.0)
    lo, hi = omap.bounds
    pts = rng.uniform(lo, hi, (400, 2))
    pts = pts[omap.points_free(pts)][:60]
    fw = vehicle("fixed-wing-small", 20.0, 3.0)
    results = planner.plan_many(pts[::2], pts[1::2], [40.0] * 30, [fw] * 30)
    assert sum(r.replans for r in results) > 0
    for r in results:
        assert r.candidates <= 3 and r.limited == (r.failed and r.candidates == 3)
        if not r.failed:  # every candidate before the flown one collided or timed out
            assert r.replans + r.timeouts == r.candidates - 1 and r.waypoints.shape[1] == 3
            assert r.cause == ""
        elif r.cause == "collision":  # the paper's failure: every alternative collided
            assert r.waypoints is None and r.replans == r.candidates - 1 and r.timeouts == 0
        elif r.cause == "timeout":  # not a terrain collision: counted apart, never a replan
            hit = r.candidates - r.timeouts  # collided candidates; the last one tried is
            assert r.timeouts >= 1 and r.replans in (hit, hit - 1)  # not replaced
        else:
            assert r.cause == "unreachable" and r.candidates == 0
    m = rates(results)
    assert m["attempts"] == 30
    assert m["replan_rate"] == pytest.approx(100 * sum(r.replans for r in results) / 30)
    assert m["failure_rate"] == pytest.approx(
        100 * sum(r.cause == "collision" for r in results) / 30)
    assert m["without_route"] == m["failures"] + m["unreachable"] + m["timed_out"]
    assert m["attempts_replanned"] == sum(r.replans > 0 for r in results)
    collided = PlanResult(None, np.nan, 2, True, "x", 3, "collision")
    timed_out = PlanResult(None, np.nan, 0, True, "x", 1, "timeout", 1)
    assert rates([collided] * 4)["failure_rate"] == 100.0
    assert rates([timed_out] * 4)["failure_rate"] == 0.0
    assert rates([timed_out] * 4)["timed_out"] == 4


def test_maps_are_cached_per_quantised_altitude(default_city):
    planner = RoutePlanner(default_city)
    planner.maps(55.2, 2.0)
    planner.maps(54.9, 1.8)  # same 1 m altitude bin, radius rounded up to 2.0
    assert planner.cold_builds == 1
    planner.maps(56.0, 2.0)
    assert planner.cold_builds == 2


def test_bad_planner_input(default_city):
    with pytest.raises(UserError, match="altitude"):
        build_obstacle_map(default_city, -5.0, 2.0)
    with pytest.raises(UserError, match="radius"):
        build_obstacle_map(default_city, 50.0, 0.0)
    with pytest.raises(UserError, match=r"planner\.mode"):
        PlannerConfig(mode="fast")
    with pytest.raises(UserError, match=r"planner\.alternatives"):
        PlannerConfig(alternatives=0)


# -- real Manhattan -----------------------------------------------------------------------------


@pytest.mark.manhattan
def test_manhattan_obstacle_map_matches_the_footprints(manhattan):
    """The slab map at 55 m equals the union of the GeoJSON footprints meeting [50, 60] m."""
    import pyproj
    from shapely.geometry import shape

    doc = json.loads(shared_file("manhattan_midtown_buildings.geojson").read_text())
    to_local = pyproj.Transformer.from_crs("EPSG:4326", doc["local_frame"]["proj4"],
                                           always_xy=True)
    geoms = [shapely.transform(shape(f["geometry"]),
                               lambda c: np.column_stack(to_local.transform(c[:, 0], c[:, 1])))
             for f in doc["features"]
             if f["properties"]["in_lod1_mesh"] and f["properties"]["height_m"] >= 50
             and f["properties"]["min_height_m"] <= 60]
    truth = shapely.union_all(shapely.make_valid(np.array(geoms)))
    omap = build_obstacle_map(manhattan, 55.0, 3.0)  # slab half-thickness 3 + 2 = 5 m
    assert omap.half_thickness == 5.0
    diff = shapely.symmetric_difference(omap.footprints, truth).area
    assert diff < 0.01 * truth.area


@pytest.mark.manhattan
def test_manhattan_routes_are_straighter_higher_up(manhattan):
    """Fig. 16: sparse obstacles at 200 m give straighter routes than at 50 m."""
    rng = np.random.default_rng(6)
    planner = RoutePlanner(manhattan, PlannerConfig(mode="paper"))
    low, _ = planner.maps(50.0, 2.0)
    high, _ = planner.maps(200.0, 2.0)
    lo, hi = low.bounds
    pts = rng.uniform(lo, hi, (600, 2))
    pts = pts[low.points_free(pts) & high.points_free(pts)][:60]
    ratio = {50.0: [], 200.0: []}
    for a, b in zip(pts[::2], pts[1::2], strict=True):
        for h in ratio:
            route = planner.route(a, b, h, vehicle())
            ratio[h].append(polyline_length(route) / np.linalg.norm(b - a))
    assert np.mean(ratio[200.0]) < np.mean(ratio[50.0])
    assert np.mean(ratio[200.0]) < 1.2


@pytest.mark.manhattan
def test_improved_mode_needs_fewer_replans_than_paper_mode(manhattan):
    rng = np.random.default_rng(8)
    paper = RoutePlanner(manhattan, PlannerConfig(mode="paper"))
    improved = RoutePlanner(manhattan, PlannerConfig(mode="improved"))
    omap, _ = paper.maps(55.0, 2.0)
    lo, hi = omap.bounds
    pts = rng.uniform(lo, hi, (800, 2))
    pts = pts[omap.points_free(pts)][:120]
    args = (pts[::2], pts[1::2], [55.0] * 60, [vehicle()] * 60)
    rp, ri = rates(paper.plan_many(*args)), rates(improved.plan_many(*args))
    assert ri["replan_rate"] < 0.25 * rp["replan_rate"]
    assert ri["failure_rate"] <= rp["failure_rate"]


def test_plan_cli_json_and_plot(tmp_path):
    out = tmp_path / "plan.png"
    proc = subprocess.run([sys.executable, "-m", "companion.cli", "plan",
                           str(REPO / "missions" / "crossing.yaml"), "--json", "--plot", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout.strip().splitlines()[-1])
    assert doc["attempts"] == len(doc["vehicles"]) > 0
    for v in doc["vehicles"]:
        assert {"id", "waypoints", "length_m", "replans", "failed"} <= v.keys()
    assert out.is_file() and out.stat().st_size > 10_000


def _fly_as_a_fleet(collider, routes, altitude, speed, radius, params, dt, wind):
    """The validation flight as the fleet loop it replaced: every route stepped together by
    guidance.closed_loop_step, each step swept by TerrainCollider.sweep_hits."""
    from companion import guidance, model

    m, width = len(routes), max(len(w) for w in routes)
    wp = np.zeros((m, width, 3))
    n_wp = np.array([len(w) for w in routes])
    for i, w in enumerate(routes):
        wp[i, :len(w), :2], wp[i, len(w):, :2], wp[i, :, 2] = w, w[-1], altitude[i]
    t_limit = 1.5 * np.array([polyline_length(w) for w in routes]) / speed + 60.0
    gains = guidance.design_gains(params, speed, 1.0).array
    state = model.initial_state(wp[:, 0].copy(), guidance.initial_heading(wp), speed)
    leg, active = np.zeros(m, dtype=np.int64), np.ones(m, dtype=bool)
    collided, completed = np.zeros(m, dtype=bool), np.zeros(m, dtype=bool)
    t_hit, t = np.full(m, np.nan), 0.0
    while active.any():
        idx = np.flatnonzero(active)
        s = state[idx]
        new, leg[idx], done, _ = guidance.closed_loop_step(
            s, model.velocity(s) + wind[idx], wp[idx], n_wp[idx], leg[idx], altitude[idx],
            speed[idx], np.zeros(len(idx)), gains[idx], params[idx], np.full(len(idx), 5.0),
            dt, wind[idx])
        hit = collider.sweep_hits(np.ascontiguousarray(s[:, :3]),
                                  np.ascontiguousarray(new[:, :3]), radius[idx])
        collided[idx[hit]], t_hit[idx[hit]] = True, t
        state[idx] = new
        t += dt
        completed[idx] = done & ~hit
        active[idx] = ~(hit | done) & (t < t_limit[idx])
    return collided, completed, t_hit


def test_validation_flights_are_the_fleet_loop_vehicle_by_vehicle(default_city):
    """fly_routes flies each route alone in one kernel: the same collisions, completions and
    contact steps, to the bit, as the fleet loop of closed_loop_step, in still air and wind."""
    from companion.planner.validate import fly_routes

    planner = RoutePlanner(default_city, PlannerConfig(mode="paper"))
    rng = np.random.default_rng(4)
    lo, hi = default_city.mesh.bounds()[:, :2]
    params = ModelParams.from_classes([load_vehicle_classes()["multirotor-delivery"]]).array[0]
    omap, _ = planner.maps(40.0, 2.0)
    routes = []
    while len(routes) < 40:
        pair = rng.uniform(lo, hi, (2, 2))
        if omap.points_free(pair).all():
            r = planner.plan_many([pair[0]], [pair[1]], [40.0], [Vehicle(10.0, 2.0, params)])[0]
            if r.waypoints is not None:
                routes.append(r.waypoints[:, :2])
    m = len(routes)
    alt, speed, radius = np.full(m, 40.0), rng.uniform(8, 12, m), rng.uniform(1, 4, m)
    for wind in (np.zeros((m, 3)), np.tile([2.0, -3.0, 0.1], (m, 1))):
        check = fly_routes(default_city.collider, routes, alt, speed, radius,
                           np.tile(params, (m, 1)), dt=0.1, wind=wind)
        collided, completed, t_hit = _fly_as_a_fleet(default_city.collider, routes, alt, speed,
                                                     radius, np.tile(params, (m, 1)), 0.1, wind)
        assert collided.any() and completed.any()  # both outcomes are exercised
        assert np.array_equal(check.collided, collided)
        assert np.array_equal(check.completed, completed)
        # the contact lies within the step that touched
        assert np.all((check.t_contact[collided] >= t_hit[collided]) &
                      (check.t_contact[collided] <= t_hit[collided] + 0.1))

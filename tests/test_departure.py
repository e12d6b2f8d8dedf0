"""Fixed-wing departures: the climb profile, the straight climb-out out of a canyon, the plan's
launch headings over Manhattan, and a companion that will not launch an aircraft that is not
the one it planned for (real simulator, real companion, real sockets)."""

from __future__ import annotations

import json
import math
import subprocess

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.departure import (
    CLEARANCE_M,
    HEADING_STEP_DEG,
    LIFT_M,
    climb_outs,
    climb_profile,
    heading_error,
    profile_clear,
)
from tests.conftest import REPO, boxes_terrain, shared_file
from tests.fixtures import CLI, start_head_on_simulator

# a north-south street 20 m wide between 100 m walls, closed 150 m north of the start
CANYON = [(-30, -600, -10, 600, 100), (10, -600, 30, 600, 100), (-10, 150, 10, 170, 100)]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(-500, 500), st.floats(-500, 500)), min_size=2, max_size=6),
       st.floats(12, 200), st.floats(0.05, 0.6), st.floats(0.5, 10))
def test_climb_profile_rises_along_the_route_to_the_top(route, top, gradient, radius):
    xy = np.array(route)  # (a mission altitude is above the sphere resting on the ground)
    p = climb_profile(xy, 0.0, top, radius, gradient)
    assert p[0, 2] == radius + LIFT_M and np.allclose(p[0, :2], xy[0])
    assert np.all(np.diff(p[:, 2]) >= -1e-9) and p[:, 2].max() <= max(top, p[0, 2]) + 1e-9
    along = np.concatenate([[0], np.cumsum(np.hypot(*np.diff(p[:, :2], axis=0).T))])
    # the height is the gradient times the distance flown, wherever it is still climbing
    # from the ground, held at radius + LIFT_M above it until the climb gets there
    climbing = p[:, 2] < top - 1e-9
    assert np.allclose(p[climbing, 2], np.maximum(gradient * along[climbing], p[0, 2]),
                       atol=1e-6)
    length = np.hypot(*np.diff(xy, axis=0).T).sum()
    if top / gradient <= length:
        assert math.isclose(p[-1, 2], top)


def test_the_climb_out_of_a_canyon_is_down_its_middle():
    terrain = boxes_terrain(CANYON)
    top, radius, gradient = 60.0, 3.0, 0.25
    found = climb_outs(terrain.collider, np.zeros(2), 0.0, top, radius, gradient, 0.0)
    assert found, "the street is open to the south"
    heading, end = found[0]
    # north (preferred) is closed by the wall across the street: south, along the centreline
    assert heading_error(heading, math.pi) < math.radians(2 * HEADING_STEP_DEG)
    assert np.allclose(end, [0.0, -top / gradient], atol=2.0)
    straight = climb_profile(np.array([[0.0, 0.0], end]), 0.0, top, radius, gradient)
    assert profile_clear(terrain.collider, straight, radius + CLEARANCE_M)
    # every climb-out found is clear, and one along the wall's face is not among them
    for _, e in found:
        assert profile_clear(terrain.collider, np.array([[0, 0, radius + LIFT_M], [*e, top]]),
                             radius)
    assert not any(heading_error(h, 0.0) < math.radians(10) for h, _ in found)


def test_open_sky_climbs_out_on_the_preferred_heading():
    terrain = boxes_terrain([(900, 900, 910, 910, 5)])  # nothing near the start
    (heading, _), = climb_outs(terrain.collider, np.zeros(2), 0.0, 50.0, 3.0, 0.25, 1.0)
    assert math.isclose(heading, 1.0)


@settings(max_examples=40, deadline=None)
@given(st.floats(0, 2 * math.pi), st.floats(-200, 200))
def test_climb_outs_of_a_wide_opening_keep_clear_of_its_edges(preferred, gap_x):
    """A start in a corner of towers open to the south between two blocks: every climb-out
    offered is clear when flown HEADING_TOLERANCE_DEG to either side of it (the companion
    launches a plane facing that far off), the first one is the clear heading nearest the
    preferred one, and more than one is offered (fallbacks when a route cannot start from
    the first one's end)."""
    from companion.departure import HEADING_TOLERANCE_DEG

    walls = [(-400, 10, 400, 30, 100), (-30, -10, -10, 10, 100), (10, -10, 30, 10, 100),
             (-400, -1000, gap_x - 60, -400, 100), (gap_x + 60, -1000, 400, -400, 100)]
    terrain = boxes_terrain(walls)
    top, radius, gradient = 60.0, 3.0, 0.25
    found = climb_outs(terrain.collider, np.zeros(2), 0.0, top, radius, gradient, preferred)
    assert len(found) > 1
    tol = math.radians(HEADING_TOLERANCE_DEG)
    for h, end in found:
        assert np.isclose(np.hypot(*end), top / gradient)
        for off in (-tol, 0.0, tol):
            e = (top / gradient) * np.array([math.sin(h + off), math.cos(h + off)])
            climb = climb_profile(np.array([[0.0, 0.0], e]), 0.0, top, radius, gradient)
            assert profile_clear(terrain.collider, climb, radius), (h, off)
    errors = [heading_error(h, preferred) for h, _ in found]
    assert errors == sorted(errors)


def test_plan_gives_every_plane_a_clear_departure_over_manhattan(tmp_path):
    """``skylane plan --frame plane --from-the-ground`` on the Midtown mission: each plane
    departs along its route or on a climb-out whose straight climb is clear of the real mesh
    (re-checked here), or it is grounded with a reason; none is silently lost."""
    from companion.departure import climb_gradient
    from companion.terrain.terrain import load_terrain

    mission = REPO / "missions" / "manhattan-midtown-8.yaml"
    out = subprocess.run([*CLI, "plan", str(mission), "--frame", "plane", "--from-the-ground",
                          "--json"], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    vehicles = json.loads(out.stdout.strip().splitlines()[-1])["vehicles"]
    terrain = load_terrain(shared_file("manhattan_midtown_lod1.ply"))
    gradient = climb_gradient(math.radians(20.0))  # fixed-wing-small: PTCH_LIM_MAX_DEG 20
    flying = [v for v in vehicles if not v["failed"]]
    # all eight: two of them start at the city's edge, where the middle of their wide run of
    # clear headings leads off the map, and take a neighbouring climb-out
    assert len(flying) == len(vehicles) == 8, [v["reason"] for v in vehicles if v["failed"]]
    assert all(v["reason"].startswith(("departure: ", "arrival: ")) for v in vehicles
               if v["failed"])
    for v in flying:
        wp = np.array(v["waypoints"])
        assert v["departure"] in ("along its route", "climb-out")
        h = math.radians(v["launch_heading_deg"])
        first = wp[1, :2] - wp[0, :2]
        assert heading_error(math.atan2(first[0], first[1]), h) < 1e-3  # it faces its 1st leg
        profile = climb_profile(wp[:, :2], 0.0, wp[0, 2], 3.0, gradient)
        assert profile_clear(terrain.collider, profile, 3.0), v["id"]


def test_a_vehicle_that_is_not_the_planned_frame_is_not_launched(tmp_path):
    """The simulator runs ArduPlanes; the companion plans head-on's multirotor class (no
    --frame): it learns the frame from HEARTBEAT and Q_ENABLE, keeps both on the ground and
    says why; neither vehicle is ever armed."""
    sim, _, urls = start_head_on_simulator(tmp_path, "--frame", "plane")
    try:
        out = subprocess.run([*CLI, "companion", str(REPO / "missions" / "head-on.yaml"), *urls,
                              "--json", "--quiet", "--timeout", "120"], capture_output=True,
                             text=True, timeout=300)
    finally:
        sim.terminate()
        sim.wait(timeout=30)
    assert out.returncode == 1, out.stderr
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["not_launched"] == 2 and result["arrived"] == 0
    assert all("planned as a copter, it reports a plane" in why
               for why in result["not_launched_why"].values())
    assert "not launched: uav1, planned as a copter" in out.stdout
    from tests.fixtures import max_relative_alt

    assert max(max_relative_alt(tmp_path / f"vehicle_{k}.tlog") for k in (1, 2)) < 1.0


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.floats(-500, 500), st.floats(-500, 500), st.booleans()),
                min_size=1, max_size=8), st.data())
def test_a_departure_waits_only_for_another_vehicle_climbing_near_its_start(rows, data):
    """climbing_near is true exactly when some other vehicle that is climbing starts within
    the spacing; a vehicle never waits for itself."""
    from companion.departure import DEPARTURE_SPACING_M, climbing_near

    starts = np.array([r[:2] for r in rows])
    climbing = np.array([r[2] for r in rows])
    i = data.draw(st.integers(0, len(rows) - 1))
    expected = any(climbing[j] and np.hypot(*(starts[j] - starts[i])) < DEPARTURE_SPACING_M
                   for j in range(len(rows)) if j != i)
    assert climbing_near(starts, climbing, i) == expected
    alone = np.zeros(len(rows), bool)
    alone[i] = True
    assert not climbing_near(starts, alone, i)


def test_a_climb_round_a_corner_is_checked_as_the_plane_cuts_it():
    """A plane's carrot runs ahead and it cuts the corners of its route: a climb whose route
    polyline keeps clear of a block inside a corner is still refused there if the chord it
    cuts crosses the block below its roof (corners_clear), and accepted with a short cut."""
    from companion.departure import corners_clear

    terrain = boxes_terrain([(10, 130, 60, 190, 100)])  # inside the corner, 10 m off both legs
    route = np.array([[0.0, 0.0], [0.0, 200.0], [200.0, 200.0]])
    radius, top, gradient = 5.0, 150.0, 0.25
    assert profile_clear(terrain.collider, climb_profile(route, 0.0, top, radius, gradient),
                         radius)
    assert not corners_clear(terrain.collider, route, 0.0, top, radius, gradient, 100.0)
    assert corners_clear(terrain.collider, route, 0.0, top, radius, gradient, 5.0)
    # once the climb is above the roof at the corner, the cut is flown over it
    assert corners_clear(terrain.collider, route, 0.0, top, radius, 0.8, 100.0)


def test_a_plane_boxed_in_between_towers_is_grounded_with_its_reason(tmp_path):
    """Midtown-50's uav001 as drawn starts in a street whose every straight climb meets a roof
    (the longest clear one ends below 65 m): a plane there is grounded with that reason, and
    20 m east, where the example mission now starts it, the same flight departs on a
    climb-out. A VTOL takes off from either."""
    mission = tmp_path / "boxed.yaml"
    goal, alt = [-649.0, 1032.8], 129.4
    mission.write_text(
        "version: 1\nname: boxed\ndefaults: {vehicle_class: fixed-wing-small, "
        "cruise_speed_mps: 10, exclusion_radius_m: 3}\nvehicles:\n"
        f"  - {{id: drawn, start: [-537.2, 27.1], goal: {goal}, altitude_m: {alt}}}\n"
        f"  - {{id: moved, start: [-517.2, 27.1], goal: {goal}, altitude_m: {alt}, "
        "departure_s: 30}\n")
    terrain = str(shared_file("manhattan_midtown_lod1.ply"))
    runs = {}
    for frame in ("plane", "quadplane"):
        out = subprocess.run([*CLI, "plan", str(mission), "--terrain", terrain, "--frame", frame,
                              "--from-the-ground", "--json"], capture_output=True, text=True,
                             timeout=600)
        assert out.returncode == 0, out.stderr
        runs[frame] = {v["id"]: v for v in json.loads(out.stdout.strip().splitlines()[-1])
                       ["vehicles"]}
    drawn, moved = runs["plane"]["drawn"], runs["plane"]["moved"]
    assert drawn["failed"] and drawn["reason"].startswith(
        "departure: no straight climb from its start"), drawn["reason"]
    assert not moved["failed"] and moved["departure"] == "climb-out", moved
    assert not any(v["failed"] for v in runs["quadplane"].values())


def test_a_plane_departure_is_planned_for_the_design_wind(tmp_path):
    """Midtown-50's uav044 as drawn departs on a climb-out to the north-east that ends in a
    hairpin onto its route: clear in still air, but a 5 m/s wind from the south-west (the
    default design wind) carries the turn into a tower, as ArduPlane flew it in the
    simulator. Planned for the design wind it is grounded with that reason (no other
    climb-out there is clear); 20 m north, where the example mission starts it, it departs;
    planned for still air (``design_wind_mps: 0``) the drawn start departs again."""
    goal, alt = [-1778.3, -145.6], 120.6
    body = ("defaults: {vehicle_class: fixed-wing-small, cruise_speed_mps: 10, "
            "exclusion_radius_m: 3}\nvehicles:\n"
            f"  - {{id: drawn, start: [-718.8, 817.0], goal: {goal}, altitude_m: {alt}}}\n"
            f"  - {{id: moved, start: [-718.8, 837.0], goal: {goal}, altitude_m: {alt}, "
            "departure_s: 30}\n")
    terrain = str(shared_file("manhattan_midtown_lod1.ply"))
    runs = {}
    for wind in (None, 0):
        mission = tmp_path / f"wind{wind}.yaml"
        mission.write_text("version: 1\nname: windy\n" + body + (
            "" if wind is None else f"companion: {{design_wind_mps: {wind}}}\n"))
        out = subprocess.run([*CLI, "plan", str(mission), "--terrain", terrain, "--frame",
                              "plane", "--from-the-ground", "--json"], capture_output=True,
                             text=True, timeout=600)
        assert out.returncode == 0, out.stderr
        runs[wind] = {v["id"]: v for v in json.loads(out.stdout.strip().splitlines()[-1])
                      ["vehicles"]}
    drawn = runs[None]["drawn"]
    assert drawn["failed"] and drawn["reason"].startswith(
        "departure: the turn from its climb-out onto the route hits terrain"), drawn["reason"]
    assert not runs[None]["moved"]["failed"], runs[None]["moved"]
    assert runs[None]["moved"]["departure"] == "climb-out"
    assert not runs[0]["drawn"]["failed"] and runs[0]["drawn"]["departure"] == "climb-out"


def test_a_copter_whose_take_off_point_is_inside_terrain_is_not_launched():
    """reorder-3's uav3 starts (at 50 m, in its tunnel) over the solid block below the
    tunnel: from the ground even a copter's short climb is inside it. Planned from the
    ground it is grounded with that reason (launched, it crashed on lifting off); the two
    in the open take off as before."""
    from companion.planner.departures import DEPARTURE
    from companion.prepare import prepare_mission
    from tests.conftest import REPO

    prepared = prepare_mission(REPO / "missions" / "reorder-3.yaml", frame="copter")
    _, plans = prepared.plan(from_the_ground=True)
    assert [p.failed for p in plans] == [False, False, True]
    assert plans[2].reason.startswith(DEPARTURE) and "inside or under terrain" in plans[2].reason
    assert [p.departure for p in plans[:2]] == ["vertical", "vertical"]

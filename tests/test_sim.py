"""The fast fleet simulator: ground truth events, departures/arrivals, disturbances."""

from __future__ import annotations

import numpy as np
import pytest

from companion.avoidance.config import AvoidanceConfig
from companion.errors import UserError
from companion.vehicles import load_vehicle_classes
from simulator.fleet import SimConfig, overlap_pairs, simulate, straight_routes
from simulator.truth import TruthConfig

SMALL = load_vehicle_classes()["fixed-wing-small"]


def routes(start, goal, speed=15.0, radius=3.0, departure=None):
    start = np.atleast_2d(np.asarray(start, float))
    goal = np.atleast_2d(np.asarray(goal, float))
    n = len(start)
    return straight_routes(start, goal, np.full(n, speed), np.full(n, radius), [SMALL] * n,
                           departure)


@pytest.mark.manhattan
def test_uav_flown_into_the_empire_state_building_is_detected(manhattan):
    v = manhattan.mesh.vertices
    top = v[np.argmax(v[:, 2])]  # Empire State Building antenna, 443 m
    start = top + [-600.0, 0.0, 0.0]
    start[2] = 150.0
    goal = start + [1200.0, 0.0, 0.0]
    result = simulate(routes(start, goal), manhattan, SimConfig())
    assert len(result.terrain_collisions) == 1
    event = result.terrain_collisions[0]
    assert not result.arrived[0]
    hit = np.array(event["position"])
    # contact at exactly the exclusion radius from a building on the way
    dist, _ = manhattan.collider.clearance(hit)
    assert dist == pytest.approx(3.0, abs=2e-3)  # event positions are rounded to 1 mm
    assert 0 < np.linalg.norm(hit[:2] - start[:2]) < 600  # before (or at) the tower itself
    assert event["t"] == pytest.approx(np.linalg.norm(hit[:2] - start[:2]) / 15.0, rel=0.02)


def test_free_flight_arrives_and_departure_is_respected(default_city):
    lo = default_city.mesh.bounds()[0]
    start = np.array([[lo[0] + 50, 0.0, 420.0], [lo[0] + 50, 40.0, 420.0]])  # above every roof
    goal = start + [600.0, 0.0, 0.0]
    result = simulate(routes(start, goal, departure=[0.0, 30.0]), default_city, SimConfig())
    assert result.arrived.all() and not result.terrain_collisions
    assert result.arrival_time[0] == pytest.approx(595 / 15.0, abs=1.0)
    assert result.arrival_time[1] == pytest.approx(30 + 595 / 15.0, abs=1.0)
    assert np.linalg.norm(result.final_state[:, :2] - goal[:, :2], axis=1).max() < 6.0


def test_head_on_pair_records_one_conflict():
    start = np.array([[0.0, 0.0, 100.0], [1000.0, 0.0, 100.0]])
    goal = np.array([[1000.0, 0.0, 100.0], [0.0, 0.0, 100.0]])
    result = simulate(routes(start, goal), None, SimConfig())
    assert len(result.uav_conflicts) == 1
    event = result.uav_conflicts[0]
    assert sorted(event["ids"]) == ["uav0", "uav1"]
    assert event["t"] == pytest.approx(994 / 30.0, abs=0.2)  # spheres of 3 m meet at 6 m gap
    assert event["distance"] < 6.0


def test_steady_crosswind_leaves_no_cross_track_offset():
    start, goal = [[0.0, 0.0, 100.0]], [[0.0, 3000.0, 100.0]]
    cfg = SimConfig(t_max=120.0, truth=TruthConfig(wind_enu_mps=(5.0, 0.0, 0.0)))
    result = simulate(routes(start, goal), None, cfg)
    assert abs(result.final_state[0, 0]) < 0.5  # x is the cross-track error here
    # the autonomy's model knows nothing of the wind: it had to crab into it
    assert abs(np.sin(result.final_state[0, 3]) * 15.0 + 5.0) < 0.2


def test_disturbances_change_truth_but_are_seeded():
    start, goal = [[0.0, 0.0, 100.0]], [[2000.0, 2000.0, 100.0]]
    truth = TruthConfig(gust_std_mps=2.0, position_noise_m=1.0, tau_mismatch=0.2)
    a = simulate(routes(start, goal), None, SimConfig(t_max=60, truth=truth, seed=4))
    b = simulate(routes(start, goal), None, SimConfig(t_max=60, truth=truth, seed=4))
    c = simulate(routes(start, goal), None, SimConfig(t_max=60, truth=truth, seed=5))
    calm = simulate(routes(start, goal), None, SimConfig(t_max=60))
    assert np.array_equal(a.final_state, b.final_state)
    assert not np.array_equal(a.final_state, c.final_state)
    assert not np.array_equal(a.final_state, calm.final_state)


def test_overlap_pairs_matches_bruteforce():
    rng = np.random.default_rng(3)
    p = rng.uniform(0, 200, (300, 3))
    r = rng.uniform(1, 8, 300)
    d = np.linalg.norm(p[:, None] - p[None], axis=2)
    ref = {(i, j) for i, j in zip(*np.nonzero(d < r[:, None] + r[None]), strict=True) if i < j}
    got = {tuple(x) for x in overlap_pairs(p, r)}
    assert got == ref and len(ref) > 10


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"dt": 0.0}, "sim.dt"), ({"dt": float("nan")}, "sim.dt"), ({"t_max": -1.0}, "sim.t_max"),
])
def test_bad_sim_config(kwargs, field):
    with pytest.raises(UserError, match=field):
        SimConfig(**kwargs)


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"gust_std_mps": -1.0}, "gust_std_mps"), ({"gust_tau_s": 0.0}, "gust_tau_s"),
    ({"wind_enu_mps": (np.nan, 0, 0)}, "wind_enu_mps"), ({"tau_mismatch": 0.7}, "tau_mismatch"),
])
def test_bad_truth_config(kwargs, field):
    with pytest.raises(UserError, match=field):
        TruthConfig(**kwargs)


def test_release_holds_a_departure_into_traffic_and_one_onto_another_released_now():
    from companion.avoidance.release import release_departures

    k = np.arange(81)[:, None] * 0.25
    through = np.hstack([-100.0 + 10.0 * k, 0.0 * k, 50.0 + 0.0 * k])  # east along y = 0
    east = np.hstack([0.0 * k, 500.0 + 10.0 * k, 50.0 + 0.0 * k])  # far north, no one near
    cands = np.stack([np.hstack([0.0 * k, -30.0 + 0.0 * k, 50.0 + 0.0 * k]) +  # on its path
                      np.hstack([0.0 * k, 3.0 * k, 0.0 * k]),
                      east, east])
    go = release_departures(cands, np.full(3, 3.0), through[None], np.array([3.0]), 1.0)
    # the first meets the traffic at x = 0 (10 s in); the second is clear; the third starts
    # where the second does, which was released before it
    assert go.tolist() == [False, True, False]
    assert release_departures(cands[1:2], np.full(1, 3.0), np.zeros((0, 81, 3)), np.zeros(0),
                              1.0).tolist() == [True]


def test_held_departures_wait_for_the_traffic_and_then_fly():
    # B departs 2 s after A from a point on A's path 40 m ahead, flying back along it: at
    # its departure time A is 10 m away, head-on, too near for any manoeuvre
    r = routes(np.array([[-40.0, 0.0, 60.0], [0.0, 0.0, 60.0]]),
               np.array([[800.0, 0.0, 60.0], [-800.0, 0.0, 60.0]]),
               departure=np.array([0.0, 2.0]))
    held = simulate(r, None, SimConfig(t_max=90.0, avoidance=AvoidanceConfig(),
                                       hold_departures=True)).summary()
    assert held["departures_held"] == 1 and held["never_departed"] == 0
    assert held["departure_hold_s_max"] > 1.0
    assert held["losses_of_separation"] == 0 and held["arrived"] == 2
    paper = simulate(r, None, SimConfig(t_max=90.0, avoidance=AvoidanceConfig())).summary()
    assert "departures_held" not in paper and paper["losses_of_separation"] == 1


@pytest.mark.manhattan
def test_two_avoidance_threads_fly_the_same_flight(manhattan, monkeypatch):
    """80 straight routes across Manhattan at 50-160 m (into the towers) with avoidance on
    one and on two threads (the fleet-wide prediction and terrain checks split between
    them, here from 16 rows up): the same final states bit for bit, the same conflicts,
    activations and failures."""
    from simulator.bench import bench_routes

    monkeypatch.setattr("companion.avoidance.threads.MIN_ROWS", 16)
    r = bench_routes(manhattan, 80, np.random.default_rng(3))
    out = [simulate(r, manhattan, SimConfig(t_max=40.0, seed=3,
                                            avoidance=AvoidanceConfig(threads=k)))
           for k in (1, 2)]
    assert out[0].avoidance.activations > 0
    np.testing.assert_array_equal(out[0].final_state, out[1].final_state)
    assert out[0].summary() | {"wall_s": 0, "realtime_factor": 0, "uav_steps_per_s": 0} == \
        out[1].summary() | {"wall_s": 0, "realtime_factor": 0, "uav_steps_per_s": 0}


def test_split_rows_joins_what_one_call_gives():
    from companion.avoidance.threads import MIN_ROWS, HelperThreads

    def f(a, b, scale):
        return a * scale, (b.sum(axis=1) if b.ndim > 1 else b)

    helpers = HelperThreads(1)
    try:
        for n in (1, MIN_ROWS - 1, MIN_ROWS, 257):
            a, b = np.arange(n, dtype=float), np.arange(3 * n, dtype=float).reshape(n, 3)
            got, want = helpers.split_rows(f, n, (a, b), (2.0,)), f(a, b, 2.0)
            for g, w in zip(got, want, strict=True):
                np.testing.assert_array_equal(g, w)
    finally:
        helpers.close()


def test_a_horizontal_fallback_resolves_a_head_on_pair_between_floor_and_ceiling():
    """A head-on pair at 60 m in a 30 m gap between a floor (to 50 m) and a ceiling (from
    70 m): a 15 m climb or descent meets the terrain, so the paper's vertical manoeuvres
    leave them without a conflict-free sequence and they lose separation; with the
    horizontal fallback the cluster is resolved again, offset sideways, and they pass."""
    from tests.conftest import boxes_terrain

    terrain = boxes_terrain([(-200, -300, 1200, 300, 50), (-200, -300, 1200, 300, 90, 70)])
    r = routes(np.array([[0.0, 0.0, 60.0], [1000.0, 0.0, 60.0]]),
               np.array([[1000.0, 0.0, 60.0], [0.0, 0.0, 60.0]]), radius=3.0)
    flown = {fb: simulate(r, terrain, SimConfig(t_max=80.0, avoidance=AvoidanceConfig(
        fallback=fb))) for fb in ((), ("horizontal",))}
    paper, wide = flown[()], flown[("horizontal",)]
    assert paper.avoidance.failures > 0 and len(paper.uav_conflicts) == 1
    assert wide.avoidance.failures == 0 and wide.avoidance.decoupled_failures > 0
    assert not wide.uav_conflicts and not wide.terrain_collisions and wide.arrived.all()


def test_the_widened_table_keeps_the_configured_rows_first():
    cfg = AvoidanceConfig(manoeuvres=("speed",), fallback=("vertical", "speed"))
    wide = cfg.widened()
    np.testing.assert_array_equal(wide.actions()[:3], cfg.actions())
    assert wide.actions().shape == (5, 3) and wide.fallback == ()
    np.testing.assert_array_equal(cfg.applied_actions(), wide.actions())
    np.testing.assert_array_equal(AvoidanceConfig().applied_actions(),
                                  AvoidanceConfig().actions())
    with pytest.raises(UserError, match=r"avoidance\.fallback"):
        AvoidanceConfig(fallback=("sideways",))

"""Collision avoidance scenarios, black-box on simulated time (paper Figs 14, 15, 17)."""

from __future__ import annotations

import numpy as np
import pytest

from companion.avoidance.config import AvoidanceConfig
from companion.avoidance.conflicts import clusters, trajectory_conflicts
from companion.errors import UserError
from companion.routes import straight_routes
from companion.vehicles import load_vehicle_classes
from simulator.fleet import SimConfig, simulate
from tests.conftest import boxes_terrain

MR = load_vehicle_classes()["multirotor-delivery"]
H = 50.0


def fly(start, goal, terrain=None, speed=10.0, radius=2.0, **avoid):
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    n = len(start)
    routes = straight_routes(start, goal, np.full(n, speed), np.full(n, radius), [MR] * n)
    cfg = SimConfig(avoidance=AvoidanceConfig(**avoid), record_track=True)
    return simulate(routes, terrain, cfg)


def test_head_on_pair_fig17_lower_priority_climbs():
    res = fly([[0, 0, H], [600, 0, H]], [[600, 0, H], [0, 0, H]])
    assert res.arrived.all()
    assert not res.uav_conflicts and not res.terrain_collisions
    assert res.avoidance.activations >= 1 and res.avoidance.failures == 0
    z = res.track[:, :, 2]
    assert np.abs(z[:, 0] - H).max() < 0.5  # uav0 (higher priority) keeps its route
    assert z[:, 1].max() > H + 10  # uav1 climbs (climb is tried before descend)
    assert abs(z[-1, 1] - H) < 1.0  # ... and returns to its route afterwards
    off = fly([[0, 0, H], [600, 0, H]], [[600, 0, H], [0, 0, H]], enabled=False)
    assert len(off.uav_conflicts) == 1  # without avoidance they meet


# three UAVs meet at the origin; uav2 comes from the west through a tunnel (a low roof 4 m
# below and a slab 4 m above, ending 6 m before the crossing), so it cannot leave its altitude
TUNNEL = [(-160, -6, -6, 6, H - 4), (-160, -6, -6, 6, H + 20, H + 4)]
POSTS = [(-200, -200, -199, -199, 5), (199, 199, 200, 200, 5)]
FIG15 = ([[0, -150, H], [0, 150, H], [-150, 0, H]], [[0, 150, H], [0, -150, H], [150, 0, H]])


def tunnel_terrain():
    return boxes_terrain([*TUNNEL, *POSTS])


def test_fig15_fixed_priority_fails_and_reordering_solves():
    terrain = tunnel_terrain()
    fixed = fly(*FIG15, terrain=terrain, mode="decoupled")
    assert fixed.avoidance.failures >= 1
    assert 2 in fixed.avoidance.failed_vehicles  # the lowest priority one, as in Fig. 15
    reorder = fly(*FIG15, terrain=terrain, mode="reorder")
    assert reorder.avoidance.failures == 0 and reorder.avoidance.decoupled_failures >= 1
    assert reorder.avoidance.orders_tried > reorder.avoidance.activations
    assert reorder.arrived.all()
    assert not reorder.uav_conflicts and not reorder.terrain_collisions
    z = reorder.track[:, 2, 2]
    assert np.abs(z - H).max() < 1.0  # reordered first, uav2 keeps its (only) altitude


def test_blocked_vertical_escape_uses_horizontal_or_speed():
    # a wide tunnel around the meeting point: no room to climb or descend, room to the side
    terrain = boxes_terrain([(-150, -40, 150, 40, H - 6), (-150, -40, 150, 40, H + 30, H + 6),
                             *POSTS])
    start, goal = [[-300, 0, H], [300, 0, H]], [[300, 0, H], [-300, 0, H]]
    vertical = fly(start, goal, terrain=terrain)
    assert vertical.avoidance.failures >= 1
    for kinds in (("vertical", "horizontal"), ("vertical", "speed", "horizontal")):
        res = fly(start, goal, terrain=terrain, manoeuvres=kinds)
        assert res.avoidance.failures == 0, kinds
        assert not res.uav_conflicts and not res.terrain_collisions and res.arrived.all()
        lateral = np.abs(res.track[:, :, 1]).max()
        assert lateral > 5.0  # someone moved off the centreline




@pytest.mark.manhattan
def test_dense_crossing_of_50_uavs_over_manhattan(manhattan):
    from simulator.bench import planned_routes

    routes = planned_routes(manhattan, 50, np.random.default_rng(11), band=(55.0, 55.0))
    res = simulate(routes, manhattan, SimConfig(t_max=240.0, avoidance=AvoidanceConfig()))
    stats = res.avoidance
    assert stats.activations > 0
    ids = {name: i for i, name in enumerate(routes.ids)}
    for event in res.uav_conflicts:  # separation is only lost where resolution failed
        assert {ids[n] for n in event["ids"]} & stats.failed_vehicles
    for event in res.terrain_collisions:
        assert ids[event["id"]] in stats.failed_vehicles
    assert len(res.uav_conflicts) <= stats.vehicle_failures


def test_conflict_detection_matches_bruteforce():
    rng = np.random.default_rng(2)
    traj = np.cumsum(rng.normal(0, 3, (60, 41, 3)), axis=1) + rng.uniform(0, 150, (60, 1, 3))
    radius = rng.uniform(1, 4, 60)
    pairs, _ = trajectory_conflicts(traj, radius, 1.0)
    dense = np.linspace(0, 1, 41)[:-1]
    ref = set()
    for i in range(60):
        for j in range(i + 1, 60):
            a = traj[i, :-1, None] + dense[None, :, None] * (traj[i, 1:] - traj[i, :-1])[:, None]
            b = traj[j, :-1, None] + dense[None, :, None] * (traj[j, 1:] - traj[j, :-1])[:, None]
            if (np.linalg.norm(a - b, axis=2) < radius[i] + radius[j] + 1.0).any():
                ref.add((i, j))
    got = {tuple(p) for p in pairs}
    assert ref <= got  # dense sampling can only miss, never invent, closest approaches
    assert len(got - ref) <= max(2, len(ref) // 20)
    groups = clusters(60, pairs, np.array([59]))
    assert sum(len(g) for g in groups) == len({*pairs.ravel().tolist(), 59})


def test_bad_avoidance_config():
    for kwargs, field in [({"horizon_s": 0}, "horizon_s"), ({"manoeuvres": ("teleport",)},
                          "manoeuvres"), ({"mode": "centralised-ish"}, "mode"),
                          ({"segments": 0}, "segments"), ({"dt_s": 30.0}, "dt_s")]:
        with pytest.raises(UserError, match=field):
            AvoidanceConfig(**kwargs)

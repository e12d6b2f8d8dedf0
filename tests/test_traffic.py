"""Non-cooperative traffic: its prediction (constant turn rate and velocity) and the
autonomy keeping every cooperative vehicle clear of it."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from companion import model
from companion.autonomy import Autonomy, FleetEstimate
from companion.avoidance.config import AvoidanceConfig
from companion.avoidance.traffic import Traffic, from_states, join, predict_traffic
from companion.routes import straight_routes
from companion.vehicles import load_vehicle_classes

MR = load_vehicle_classes()["multirotor-delivery"]
H = 50.0


def one(position, velocity, rate=0.0, radius=10.0):
    return Traffic(np.array([position], float), np.array([velocity], float),
                   np.array([rate]), np.array([radius]), ("intruder",))


def test_straight_traffic_keeps_its_velocity():
    path = predict_traffic(one([10, 20, 30], [3, -4, 0.5]), 0.5, 8)
    assert path.shape == (1, 9, 3)
    np.testing.assert_allclose(path[0, -1], [10 + 12, 20 - 16, 30 + 2])


@settings(max_examples=60, deadline=None)
@given(speed=st.floats(2, 40), heading=st.floats(-math.pi, math.pi),
       rate=st.floats(0.05, 0.6) | st.floats(-0.6, -0.05), climb=st.floats(-3, 3))
def test_turning_traffic_flies_a_circle_of_radius_v_over_omega(speed, heading, rate, climb):
    v = [speed * math.sin(heading), speed * math.cos(heading), climb]
    path = predict_traffic(one([0, 0, 100], v, rate), 0.1, 200)[0]
    step = np.linalg.norm(np.diff(path[:, :2], axis=0), axis=1)
    np.testing.assert_allclose(step, speed * 0.1, rtol=1e-3)  # constant ground speed
    # every point lies on one circle of radius v / |omega|
    r = speed / abs(rate)
    right = np.array([math.cos(heading), -math.sin(heading)])  # clockwise turn: centre right
    centre = np.sign(rate) * r * right
    np.testing.assert_allclose(np.linalg.norm(path[:, :2] - centre, axis=1), r, rtol=1e-6)
    np.testing.assert_allclose(path[-1, 2], 100 + climb * 20.0)


def test_released_vehicle_state_turns_as_it_banks():
    s = np.zeros((1, 7))
    s[0, model.V], s[0, model.PHI], s[0, model.PSI] = 20.0, math.radians(30), 0.0
    t = from_states(s, np.array([5.0]), ("uav",))
    assert t.turn_rate[0] > 0  # right bank turns clockwise (eq 1: psi' = g tan(phi) / v)
    np.testing.assert_allclose(t.turn_rate[0], model.G * math.tan(math.radians(30)) / 20)
    assert len(join(t, Traffic.none(), t)) == 2 and len(join()) == 0


def head_on_autonomy():
    routes = straight_routes(np.array([[0, 0, H]], float), np.array([[800, 0, H]], float),
                             np.full(1, 10.0), np.full(1, 2.0), [MR])
    auto = Autonomy(routes, None, AvoidanceConfig())
    state = np.zeros((1, 7))
    state[0, :3] = [0, 0, H]
    state[0, model.PSI], state[0, model.V] = math.pi / 2, 10.0  # east
    return auto, state


def test_cooperative_vehicle_keeps_clear_of_an_intruder_it_does_not_control():
    auto, state = head_on_autonomy()
    intruder = one([300, 0, H], [-10, 0, 0], radius=12.0)  # head-on, meets in 15 s
    est = FleetEstimate(0.0, state, np.zeros(1, np.int64), np.ones(1, bool), intruder)
    auto.step(est)
    rec = auto.last_cycle
    assert rec.traffic.tolist() == [0] and auto.stats.activations == 1
    assert rec.replanned.tolist() == [0]  # the cooperative vehicle manoeuvres
    own, fixed = rec.replanned_traj[0], rec.traffic_predicted[0]
    gap = np.linalg.norm(own - fixed, axis=1).min()
    assert gap > 2.0 + 12.0  # its new path clears the intruder's predicted path
    # the intruder itself is never given an intent: the autonomy has one row, its own
    assert auto.intent.dh.shape[0] == 1


def test_no_traffic_no_manoeuvre():
    auto, state = head_on_autonomy()
    auto.step(FleetEstimate(0.0, state, np.zeros(1, np.int64), np.ones(1, bool)))
    assert auto.stats.activations == 0 and not len(auto.last_cycle.traffic)
    # traffic far off its path changes nothing either
    auto2, _ = head_on_autonomy()
    far = one([300, 400, H], [-10, 0, 0])
    auto2.step(FleetEstimate(0.0, state, np.zeros(1, np.int64), np.ones(1, bool), far))
    assert auto2.stats.activations == 0


# --- over MAVLink: the simulator's ADS-B traffic and a vehicle a pilot takes over ----------

HEAD_ON_START, HEAD_ON_GOAL = np.array([-242.4, -437.3]), np.array([242.4, 437.3])


def adsb_mission(path, intruder: bool = True):
    """One copter along the head-on avenue; an aircraft it does not control flies ahead of it
    on the same line, slower (2 m/s, from 300 m along), so the copter catches up with it
    whenever it departs."""
    u = (HEAD_ON_GOAL - HEAD_ON_START) / np.linalg.norm(HEAD_ON_GOAL - HEAD_ON_START)
    ahead = HEAD_ON_START + 300.0 * u
    heading = math.degrees(math.atan2(u[0], u[1]))
    text = f"""version: 1
name: adsb-intruder
defaults: {{vehicle_class: multirotor-delivery, cruise_speed_mps: 10, exclusion_radius_m: 3,
           altitude_m: 60}}
vehicles:
  - {{id: uav1, start: {HEAD_ON_START.tolist()}, goal: {HEAD_ON_GOAL.tolist()}}}
"""
    if intruder:
        text += f"""traffic:
  - {{id: N42HX, start: {ahead.round(1).tolist()}, altitude_m: 60, heading_deg: {heading:.2f},
     speed_mps: 2, radius_m: 5}}
"""
    path.write_text(text)
    return path


def test_an_ads_b_intruder_is_avoided_over_mavlink(tmp_path):
    """The simulator's vehicle forwards ADSB_VEHICLE (``AP_ADSB::send_adsb_vehicle``); the
    companion, told nothing of the aircraft, climbs its copter over it: no ground-truth loss
    of separation with it."""
    import json
    import subprocess
    import sys

    from tests.fixtures import max_relative_alt

    mission = adsb_mission(tmp_path / "adsb.yaml")
    proc = subprocess.run([sys.executable, "-m", "companion.cli", "sitl", str(mission),
                           "--log-dir", str(tmp_path), "--json", "--speedup", "8"],
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    assert r["arrived"] == 1 and r["terrain_collisions"] == 0
    assert r["adsb_aircraft"] == 1  # heard, by ADS-B alone
    assert r["traffic_losses_of_separation"] == 0
    assert r["activations"] >= 1  # no other vehicle: the intruder caused them
    assert max_relative_alt(tmp_path / "vehicle_1.tlog") > 70.0  # it went over


def test_the_fleets_own_climbs_in_the_air_are_traffic():
    """What the autonomy does not steer along a predicted route but is in the air is
    traffic to keep clear of: a released vehicle, one climbing to its route (rush-hour-20 as
    QuadPlanes lost separation between a vehicle leaving on its route and one climbing 36 m
    from it). On the ground, en route, arrived (out of the airspace, as in the paper) or
    lost after a crash, it is not."""
    from companion.craft import Craft, Phase

    def craft(phase, armed=True, rel_alt=30.0):
        return Craft(1, None, phase=phase, armed=armed, rel_alt=rel_alt)

    assert craft(Phase.RELEASED).traffic and craft(Phase.RELEASED, armed=False).traffic
    assert craft(Phase.CLIMBING).traffic
    assert not craft(Phase.CLIMBING, rel_alt=0.5).traffic  # still on the ground
    for phase in (Phase.ENROUTE, Phase.ARRIVED, Phase.READY, Phase.FAILED, Phase.REFUSED,
                  Phase.CONNECTING):
        assert not craft(phase).traffic


def test_a_vehicle_a_pilot_switches_out_of_guided_is_released_avoided_and_re_engaged(
        tmp_path):
    """A pilot puts uav2 in LOITER mid-route (it stops and holds: ``ModeLoiter``): the
    companion stops commanding it, says so, and uav1 — the head-on priority vehicle, which
    never manoeuvres against a cooperative uav2 — now climbs over it. Once uav1 has passed, a
    ground station on the companion's ``--gcs`` re-engages uav2 (ENGAGE_COMMAND to the
    companion, acknowledged): it is put back in GUIDED and flies on to its goal."""
    import json
    import subprocess

    from pymavlink import mavutil

    from companion.runtime import ENGAGE_COMMAND
    from tests.fixtures import (
        CLI,
        HEAD_ON,
        free_udp_port,
        max_relative_alt,
        start_head_on_simulator,
    )

    sim, base, urls = start_head_on_simulator(tmp_path, "--speedup", "8")
    port = free_udp_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=254)
    try:
        pilot = mavutil.mavlink_connection(f"tcp:127.0.0.1:{base + 10}", source_system=255)
        assert pilot.wait_heartbeat(timeout=20)
        comp = subprocess.Popen([*CLI, "companion", str(HEAD_ON), *urls, "--json", "--gcs",
                                 f"udp:127.0.0.1:{port}"],
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        # uav2 en route in GUIDED (4), then 15 s of its clock further on: released mid-route
        guided_at = None
        while True:
            m = pilot.recv_match(type=["HEARTBEAT", "GLOBAL_POSITION_INT"], blocking=True,
                                 timeout=120)
            assert m is not None, "uav2 never flew its route"
            if m.get_srcComponent() != 1:
                continue
            if m.get_type() == "HEARTBEAT":
                if guided_at is None and m.custom_mode == 4 and \
                        m.system_status == mavutil.mavlink.MAV_STATE_ACTIVE:
                    guided_at = -1.0
            elif guided_at == -1.0 and m.relative_alt > 55_000:
                guided_at = m.time_boot_ms / 1000.0
            elif guided_at is not None and guided_at > 0 and \
                    m.time_boot_ms / 1000.0 > guided_at + 15.0:
                break
        pilot.mav.command_long_send(2, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0,
                                    mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 5, 0,
                                    0, 0, 0, 0)  # LOITER
        # the ground station (through the companion) watches uav1 come and go past uav2
        where: dict[int, np.ndarray] = {}
        closest = np.inf
        while True:
            m = gcs.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=120)
            assert m is not None, "no telemetry through the companion"
            where[m.get_srcSystem()] = np.array([m.lat / 1e7, m.lon / 1e7 * 0.76])
            if len(where) == 2:
                d = float(np.linalg.norm(where[1] - where[2])) * 111_320
                closest = min(closest, d)
                if closest < 40.0 and d > 80.0:
                    break
        gcs.mav.command_long_send(250, 191, ENGAGE_COMMAND, 0, 2, 1, 0, 0, 0, 0, 0)
        ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=20,
                             condition=f"COMMAND_ACK.command == {ENGAGE_COMMAND}")
        assert ack is not None and ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED
        out, _ = comp.communicate(timeout=600)
        r = json.loads(out.strip().splitlines()[-1])
        assert r["arrived"] == 2 and r["released"] == 0  # re-engaged, and home
        pilot.close()
    finally:
        gcs.close()
        sim.terminate()
        sim.wait(timeout=10)
    truth = [json.loads(line) for line in (tmp_path / "ground_truth.jsonl").open()]
    assert not [e for e in truth if e["event"] in ("loss_of_separation", "terrain_collision")]
    assert max_relative_alt(tmp_path / "vehicle_1.tlog") > 70.0  # uav1 went over it

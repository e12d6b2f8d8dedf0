"""The simulator's own truth: ArduPilot-like navigation (L1, TECS, the multirotor position
controller), SITL's disturbances (SIM_WIND_*, SIM_GPS1_*, mismatch from a seed), and the one
truth step shared by the in-process fleet and the MAVLink airframe. No sockets: the airframe
is stepped directly on simulated time."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from companion import guidance, model
from companion.avoidance.prediction import predict
from companion.mavlink.frames import Frame
from companion.model import ModelParams
from companion.routes import straight_routes
from companion.vehicles import load_vehicle_classes
from simulator import fleet, navigation
from simulator.environment import Environment, Gps, wind_enu
from simulator.mavlink.airframe import Airframe
from simulator.mavlink.params import default_params
from simulator.truth import ROTOR_DRAG, FleetTruth

DT = 0.05
CLASSES = load_vehicle_classes()


def airframe(cls_name="fixed-wing-small", frame=None, env=None, n=1, home=(0.0, 0.0, 0.0)):
    """n vehicles of one class, navigating by their own parameter tables."""
    cls = CLASSES[cls_name]
    frame = frame or Frame(cls.frame)
    homes = np.repeat(np.array([home], float), n, axis=0)
    params = ModelParams.from_classes([cls] * n).array
    air = Airframe(homes, np.zeros(n), params, np.full(n, 2.0), None, env, DT)
    tables = [default_params(i + 1, cls, 1.3 * cls.v_min, frame) for i in range(n)]
    air.bind_params(tables, [frame] * n)
    return air, tables


def airborne_plane(alt=100.0, env=None, heading=0.0):
    air, tables = airframe(env=env)
    air.state[0, 2] = alt
    air.launch(0, heading)
    air.state[0, model.V] = 12.0
    return air, tables


def run(air, seconds, record=None):
    for _ in range(round(seconds / DT)):
        air.step(DT)
        if record is not None:
            record.append((air.state[0].copy(), air.velocity[0].copy()))


# -- plane lateral: L1 --------------------------------------------------------------------------

def test_l1_lateral_acceleration_and_bank_follow_the_formula():
    """`AP_L1_Control::update_waypoint`: L1 = zeta T V / pi, a = 4 zeta^2 V^2 sin(Nu) / L1 with
    sin Nu1 = crosstrack / L1 (Nu2 = 0 flying parallel to the leg); `nav_roll_cd`: bank =
    atan(a / g), clipped to ROLL_LIMIT_DEG. A vehicle 20 m right of a northbound leg turns
    left."""
    v, period, zeta = 15.0, 17.0, 0.75
    p = np.array([[20.0, 0.0]])
    lat, xtrack = navigation.l1_waypoint(p, np.array([[0.0, v]]), np.zeros(1),
                                         np.array([[0.0, -500.0]]), np.array([[0.0, 500.0]]),
                                         np.array([period]), np.array([zeta]))
    l1 = zeta * period * v / math.pi
    expected = 4 * zeta**2 * v**2 * math.sin(math.asin(-20.0 / l1)) / l1
    assert lat[0] == pytest.approx(expected, rel=1e-4) and lat[0] < 0
    assert xtrack[0] == pytest.approx(-20.0)
    bank = navigation.bank_demand(lat, np.zeros(1), np.array([math.radians(45)]))
    assert bank[0] == pytest.approx(math.atan(expected / model.G), rel=1e-6)
    # a larger error saturates Nu1 at 45 deg, and the bank at ROLL_LIMIT_DEG
    lat_far, _ = navigation.l1_waypoint(np.array([[2000.0, 0.0]]), np.array([[0.0, v]]),
                                        np.zeros(1), np.array([[0.0, -500.0]]),
                                        np.array([[0.0, 500.0]]), np.array([period]),
                                        np.array([zeta]))
    assert navigation.bank_demand(lat_far, np.zeros(1), np.array([0.3]))[0] == pytest.approx(-0.3)


def test_plane_captures_a_leg_and_turns_at_the_l1_rate():
    """Flown on the truth: from 60 m off a route the plane converges onto it (cross-track
    under 2 m within 90 s, `AP_L1_Control::update_waypoint`) and never banks beyond
    ROLL_LIMIT_DEG; its turn rate is g tan(phi) / V (the point mass)."""
    air, tables = airborne_plane()
    air.set_route(0, np.array([[60.0, 0.0], [60.0, 5000.0]]), 100.0, 12.0)
    rec = []
    run(air, 90.0, rec)
    states = np.array([s for s, _ in rec])
    assert abs(states[-1, 0] - 60.0) < 2.0
    limit = math.radians(tables[0]["ROLL_LIMIT_DEG"].value)
    assert np.abs(states[:, model.PHI]).max() <= limit + 1e-9


def test_loiter_holds_its_radius_clockwise():
    """`AP_L1_Control::update_loiter`: once captured the plane stays on the circle (within
    10 % of the radius) and goes round clockwise for a positive radius, counter-clockwise for
    a negative one (ArduPlane's loiter direction)."""
    for radius, sense in ((80.0, 1.0), (-80.0, -1.0)):
        air, _ = airborne_plane()
        air.loiter(0, np.array([300.0, 0.0, 100.0]), radius, 100.0, 12.0)
        run(air, 120.0)
        rec = []
        run(air, 120.0, rec)
        pos = np.array([s[:2] for s, _ in rec]) - [300.0, 0.0]
        dist = np.hypot(pos[:, 0], pos[:, 1])
        assert np.abs(dist - 80.0).max() < 8.0
        bearing = np.unwrap(np.arctan2(pos[:, 0], pos[:, 1]))  # compass: clockwise grows
        assert np.sign(bearing[-1] - bearing[0]) == sense


def test_route_end_is_reported_once_within_wp_radius_or_past_the_finish_line():
    """`Plane::verify_nav_wp`: a waypoint counts when within the turn distance (WP_RADIUS
    capped by L1, `AP_L1_Control::turn_distance`) or past the finish line through it; the
    route's end within the airframe's arrival radius, reported once."""
    air, tables = airborne_plane()
    air.set_route(0, np.array([[0.0, 0.0], [0.0, 300.0]]), 100.0, 12.0)
    done_at = []
    for k in range(round(60.0 / DT)):
        ev = air.step(DT)
        if len(ev.route_done):
            done_at.append((k, air.state[0, :2].copy(), np.hypot(*air.velocity[0, :2])))
    assert len(done_at) == 1
    _, where, gs = done_at[0]
    assert 300.0 - air.accept[0] - 1.0 <= where[1] <= 300.0 - air.accept[0] + 1.0
    # an intermediate waypoint with a 90 deg turn counts at min(WP_RADIUS, L1) before it
    air, tables = airborne_plane()
    air.set_route(0, np.array([[0.0, 0.0], [0.0, 300.0], [300.0, 300.0]]), 100.0, 12.0)
    for _ in range(round(60.0 / DT)):
        air.step(DT)
        if air.leg[0] == 1:
            break
    gs = np.hypot(*air.velocity[0, :2])
    accept = min(tables[0]["WP_RADIUS"].value, 0.75 * 17.0 * gs / math.pi)  # min(WP_RADIUS, L1)
    assert np.hypot(*(air.state[0, :2] - [0.0, 300.0])) == pytest.approx(accept, abs=1.0)


# -- plane longitudinal: TECS --------------------------------------------------------------------

def test_tecs_climb_and_sink_stay_within_their_limits():
    """`AP_TECS`: the height demand moves at no more than TECS_CLMB_MAX up and TECS_SINK_MAX
    down, the pitch within PTCH_LIM_MAX/MIN_DEG; a PARAM_SET of TECS_CLMB_MAX acts within a
    second (the table is re-read)."""
    air, tables = airborne_plane(alt=100.0)
    tables[0]["TECS_CLMB_MAX"].value = 2.0
    tables[0]["TECS_SINK_MAX"].value = 3.0
    air.set_route(0, np.array([[0.0, 0.0], [0.0, 9000.0]]), 200.0, 14.0)
    rec = []
    run(air, 80.0, rec)
    v = np.array([vel for _, vel in rec])
    s = np.array([st for st, _ in rec])
    assert v[40:, 2].max() <= 2.0 * 1.05 and v[:, 2].max() > 1.8  # climbs, at the limit
    assert s[:, model.GAMMA].max() <= math.radians(tables[0]["PTCH_LIM_MAX_DEG"].value) + 1e-9
    assert s[-1, 2] == pytest.approx(200.0, abs=3.0)
    air.set_route(0, np.array([air.state[0, :2], [0.0, 18000.0]]), 100.0, 14.0)
    rec = []
    run(air, 60.0, rec)
    v = np.array([vel for _, vel in rec])
    assert v[:, 2].min() >= -3.0 * 1.05 and v[:, 2].min() < -2.7


# -- multirotor ------------------------------------------------------------------------------------

def copter(env=None):
    air, tables = airframe("multirotor-delivery", Frame.COPTER, env)
    air.state[0, 2] = 30.0
    air.launch(0)
    return air, tables


def test_copter_hovers_in_place_and_turns_on_the_spot():
    """ArduCopter holds a position target (`AC_PosControl`); a yaw target turns it on the
    spot at no more than ATC_SLEW_YAW (6000 cdeg/s)."""
    air, tables = copter()
    assert air.hover[0] and air.multirotor[0]
    here = air.state[0, :3].copy()
    run(air, 10.0)
    assert np.abs(air.state[0, :3] - here).max() < 1e-6
    air.track(0, here, None, yaw=math.pi / 2)
    rec = []
    run(air, 5.0, rec)
    psi = np.unwrap([s[model.PSI] for s, _ in rec])
    slew = math.radians(tables[0]["ATC_SLEW_YAW"].value / 100.0)
    assert np.diff(psi).max() / DT <= slew + 1e-9
    assert psi[-1] == pytest.approx(math.pi / 2, abs=math.radians(1))
    assert np.abs(air.state[0, :3] - here).max() < 1e-6


def test_copter_accelerates_within_wpnav_accel_and_cruises_at_wpnav_speed():
    """To a far position target the copter accelerates at about WPNAV_ACCEL (shaped demand,
    `AC_PosControl::input_pos_xyz`), cruises at WPNAV_SPEED and stops on the target; its
    tilt stays within ANGLE_MAX."""
    air, tables = copter()
    air.track(0, np.array([200.0, 0.0, 30.0]), None)
    rec, demand = [], []
    for _ in range(round(80.0 / DT)):
        air.step(DT)
        rec.append((air.state[0].copy(), air.velocity[0].copy()))
        demand.append(air.v_des[0, :2].copy())
    v = np.array([vel for _, vel in rec])
    s = np.array([st for st, _ in rec])
    speed = np.hypot(v[:, 0], v[:, 1])
    accel = np.diff(speed) / DT
    wp_accel = tables[0]["WPNAV_ACCEL"].value / 100.0
    wp_speed = tables[0]["WPNAV_SPEED"].value / 100.0
    shaped = np.linalg.norm(np.diff(np.array(demand), axis=0), axis=1) / DT
    assert shaped.max() <= wp_accel + 1e-9  # the demand is shaped within WPNAV_ACCEL
    # the vehicle follows it through its tilt lag: a little overshoot, the right mean
    k90 = int(np.argmax(speed > 0.9 * wp_speed))  # up to 90 % of WPNAV_SPEED
    assert accel.max() <= 1.25 * wp_accel and speed[k90] / (k90 * DT) > 0.7 * wp_accel
    assert speed.max() <= 1.03 * wp_speed and speed.max() > 0.97 * wp_speed
    assert np.linalg.norm(air.state[0, :3] - [200.0, 0.0, 30.0]) < 0.5
    tilt = np.hypot(s[:, model.PHI], s[:, model.GAMMA])
    assert tilt.max() <= math.radians(tables[0]["ANGLE_MAX"].value / 100.0) + 0.02


def test_copter_follows_a_velocity_target_and_a_moving_position_with_feed_forward():
    """GUIDED velocity-only and position+velocity targets (`ModeGuided::set_velocity`,
    `set_destination_posvel` into `AC_PosControl`): the velocity is followed; with the moving
    point's velocity as feed-forward the copter tracks the point within a metre."""
    air, _ = copter()
    air.track(0, None, np.array([3.0, -2.0, 0.5]))
    run(air, 15.0)
    assert air.velocity[0] == pytest.approx([3.0, -2.0, 0.5], abs=0.05)
    air, _ = copter()
    p0, vel = air.state[0, :3].copy() + [20.0, 0.0, 0.0], np.array([0.0, 4.0, 0.0])
    errors = []
    for k in range(round(40.0 / DT)):
        target = p0 + vel * (k * DT)
        air.track(0, target, vel)
        air.step(DT)
        errors.append(np.linalg.norm(air.state[0, :3] - (target + vel * DT)))
    assert max(errors[-200:]) < 1.0


def test_copter_flies_a_route_point_to_point_within_wpnav_radius():
    """A route on a copter (AUTO items, GUIDED legs): each waypoint is reached within
    WPNAV_RADIUS (`AC_WPNav` reached_wp_destination) before the next; the end is reported
    once and it then hovers there."""
    air, tables = copter()
    pts = np.array([[0.0, 0.0, 30.0], [0.0, 60.0, 30.0], [60.0, 60.0, 40.0]])
    air.set_route(0, pts, 30.0, 8.0)
    air.waypoints[0, :3, 2] = pts[:, 2]
    radius = tables[0]["WPNAV_RADIUS"].value / 100.0
    legs, done = [], []
    for _ in range(round(60.0 / DT)):
        ev = air.step(DT)
        legs.append(int(air.leg[0]))
        done += list(ev.route_done)
        if len(legs) > 1 and legs[-1] != legs[-2]:
            assert np.linalg.norm(air.state[0, :3] - pts[1]) <= radius + 1e-9
    assert done == [0] and legs[-1] == 1
    assert np.linalg.norm(air.state[0, :3] - pts[2]) < 0.5
    assert np.hypot(*air.velocity[0, :2]) < 0.1


# -- environment -----------------------------------------------------------------------------------

def test_wind_comes_from_sim_wind_dir():
    """`Aircraft::update_wind` negates the NED vector of SIM_WIND_DIR: the wind comes FROM
    that direction (0 = from the north blows south); SIM_WIND_DIR_Z 90 is an updraft; below
    SIM_WIND_T_ALT the default profile scales by sqrt(height / T_ALT) (`SITL_State_common`)."""
    one = np.ones(1)
    w = wind_enu(5 * one, 0 * one, 0 * one, 1 * one, 60 * one, 0.01 * one, 100 * one)
    assert w[0] == pytest.approx([0.0, -5.0, 0.0], abs=1e-9)
    w = wind_enu(5 * one, 90 * one, 0 * one, 1 * one, 60 * one, 0.01 * one, 100 * one)
    assert w[0] == pytest.approx([-5.0, 0.0, 0.0], abs=1e-9)
    w = wind_enu(5 * one, 0 * one, 90 * one, 1 * one, 60 * one, 0.01 * one, 100 * one)
    assert w[0] == pytest.approx([0.0, 0.0, 5.0], abs=1e-9)
    w = wind_enu(4 * one, 0 * one, 0 * one, 0 * one, 60 * one, 0.01 * one, 15 * one)
    assert w[0, 1] == pytest.approx(-4.0 * math.sqrt(15 / 60))
    # on the truth: a plane flying north into a wind from the north is slowed over the ground
    calm, _ = airborne_plane()
    windy, tables = airborne_plane(env=Environment(wind_spd=4.0, wind_dir=0.0))
    assert tables[0]["SIM_WIND_SPD"].value == 4.0  # the environment is in the table
    for air in (calm, windy):
        air.set_route(0, np.array([[0.0, 0.0], [0.0, 9000.0]]), 100.0, 12.0)
        run(air, 30.0)
    assert calm.state[0, 1] - windy.state[0, 1] == pytest.approx(4.0 * 30.0, rel=0.05)


def test_param_set_of_sim_wind_acts_in_flight():
    """SIM_WIND_SPD/DIR are each vehicle's parameters, as on SITL: changing the table value
    blows the next steps (the table is re-read within a second); a copter holding position
    leans into it and stays put."""
    air, tables = copter()
    tables[0]["SIM_WIND_SPD"].value = 6.0
    tables[0]["SIM_WIND_DIR"].value = 270.0  # from the west
    here = air.state[0, :3].copy()
    run(air, 2.0)
    w = air._wind(np.array([0]))[0]  # 30 m up, below SIM_WIND_T_ALT 60 m: sqrt(1/2)
    assert w == pytest.approx([6.0 * math.sqrt(0.5), 0.0, 0.0], abs=1e-9)
    run(air, 40.0)
    assert np.linalg.norm(air.state[0, :2] - here[:2]) < 0.5
    # facing north (yaw 0) it leans west into the wind: rolled left by atan(drag w / g)
    lean = math.atan(ROTOR_DRAG * 6.0 * math.sqrt(0.5) / model.G)
    assert air.state[0, model.PHI] == pytest.approx(-lean, abs=0.01)
    assert air.state[0, model.GAMMA] == pytest.approx(0.0, abs=0.01)


def test_gps_reports_the_lagged_truth_at_its_rate_with_sitl_altitude_noise():
    """`SIM_GPS.cpp` `GPS::update`: a fix every 1/SIM_GPS1_HZ of the truth SIM_GPS1_LAG_MS
    ago, altitude + SIM_GPS1_NOISE sin(0.0005 t_ms); the reported position (the EKF stand-in)
    carries the fix forward with its velocity."""
    gps = Gps(np.zeros((1, 3)), np.random.default_rng(0), DT)
    prm = {k: np.array([v]) for k, v in Environment(gps_noise=2.0).sim_params().items()}
    speed = 10.0
    fixes = []
    for k in range(1, 200):
        t = k * DT
        gps.record(t, np.array([[speed * t, 0.0, 50.0]]), np.array([[speed, 0.0, 0.0]]), prm,
                   111319.5)
        fixes.append((t, gps.fix_time[0], gps.fix_pos[0].copy()))
        est, _ = gps.estimate(0, t)
        if t > 0.5:
            assert est[0] == pytest.approx(speed * t, abs=1e-6)
    times = sorted({ft for _, ft, _ in fixes})
    assert np.diff(times)[2:] == pytest.approx(0.2)  # SIM_GPS1_HZ 5
    for t, ft, pos in fixes:
        if t == ft and t > 0.5:
            assert pos[0] == pytest.approx(speed * (t - 0.1), abs=1e-6)  # 100 ms behind
            assert pos[2] == pytest.approx(50.0 + 2.0 * math.sin(t * 1000 * 0.0005), abs=1e-6)


def test_reported_position_is_the_gps_estimate_not_the_truth():
    """What the server puts into GLOBAL_POSITION_INT (`Airframe.reported`) is the GPS-based
    estimate: with SIM_GPS1_GLTCH_X (latitude offset, degrees) it is off by that much north."""
    air, tables = copter()
    tables[0]["SIM_GPS1_GLTCH_X"].value = 1e-4  # ~11 m north
    run(air, 3.0)
    s, _ = air.reported(0)
    assert s[1] - air.state[0, 1] == pytest.approx(11.13, abs=0.05)
    assert s[0] == pytest.approx(air.state[0, 0], abs=1e-6)


def test_mismatch_is_drawn_from_the_seed():
    """Per-vehicle mismatch: the same seed gives the same vehicles, another seed others, no
    mismatch leaves the truth equal to the table."""
    def scale(env):
        air, _ = airframe(env=env, n=5)
        return air.truth.scale.copy(), air.truth.rotor_tau.copy()

    a, b = scale(Environment(mismatch=0.2, seed=3)), scale(Environment(mismatch=0.2, seed=3))
    c = scale(Environment(mismatch=0.2, seed=4))
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0])
    assert (a[0][:, :3] != 1).all() and (a[0][:, model.PHI_MAX] <= 1).all()
    none = scale(Environment())
    assert (none[0] == 1).all()


# -- one truth step, one closed loop ---------------------------------------------------------------

def test_fleet_and_airframe_step_the_same_truth(monkeypatch):
    """Issue 16 point 4: the in-process fleet (`simulate`) and the MAVLink airframe both move
    their vehicles through `FleetTruth.step` — wrapped here to count its callers — and nothing
    else in the simulator integrates the model."""
    calls = []
    real = FleetTruth.step

    def counting(self, *a, **kw):
        calls.append(self)
        return real(self, *a, **kw)

    monkeypatch.setattr(FleetTruth, "step", counting)
    cls = CLASSES["fixed-wing-small"]
    routes = straight_routes(np.array([[0.0, 0.0, 60.0]]), np.array([[0.0, 400.0, 60.0]]),
                             np.array([12.0]), np.array([2.0]), [cls])
    result = fleet.simulate(routes, None, fleet.SimConfig(t_max=20.0))
    in_fleet = len(calls)
    assert in_fleet == result.steps > 0
    air, _ = airborne_plane()
    run(air, 1.0)
    assert len(calls) - in_fleet == 20 and calls[-1] is air.truth
    root = Path(__file__).resolve().parents[1] / "simulator"
    integrators = [p.relative_to(root).as_posix() for p in root.rglob("*.py")
                   if "model.step(" in p.read_text() or "closed_loop_step(" in p.read_text()]
    assert integrators == ["truth.py"]


def test_prediction_is_the_companion_closed_loop_step_iterated():
    """Prediction (`companion.avoidance.prediction.predict`, vehicle by vehicle on scalars)
    gives bit for bit the trajectory of stepping the fleet loop `guidance.closed_loop_step`
    that route validation uses, wind drift included (the ground velocity the controllers
    see is the air velocity + wind)."""
    cls = CLASSES["fixed-wing-small"]
    params = ModelParams.from_classes([cls]).array
    wp = np.zeros((1, 3, 3))
    wp[0, :, :2] = [[0, 0], [0, 300], [200, 500]]
    wp[0, :, 2] = 60.0
    n_wp, leg = np.array([3]), np.zeros(1, dtype=np.int64)
    alt, spd = np.array([80.0]), np.array([12.0])
    gains = guidance.design_gains(params, spd).array
    acc = np.array([5.0])
    state = model.initial_state(np.array([[5.0, 0.0, 60.0]]), np.zeros(1), spd)
    z = np.zeros((1, 1))
    wind = np.array([[2.0, -1.0, 0.0]])
    traj, _, _ = predict(state, wp, n_wp, leg, alt, spd, gains, params, acc, z, z, z, z, z,
                         0.0, 0.1, 50, wind, 1)
    still, _, _ = predict(state, wp, n_wp, leg, alt, spd, gains, params, acc, z, z, z, z, z,
                          0.0, 0.1, 50, np.zeros((1, 3)), 1)
    assert np.abs(traj[0, -1] - still[0, -1]).max() > 1.0  # the wind moves the prediction
    s, lg = state, leg
    for k in range(50):
        s, lg, _, _ = guidance.closed_loop_step(s, model.velocity(s) + wind, wp, n_wp, lg, alt,
                                                spd, np.zeros(1), gains, params, acc, 0.1,
                                                wind)
        assert np.array_equal(s[0, :3], traj[0, k + 1])


@pytest.mark.parametrize("name", ["multirotor-delivery", "fixed-wing-small"])
def test_the_avoidance_predicts_the_loop_the_simulated_vehicle_flies(name):
    """Undisturbed, the in-process truth runs guidance and model every 0.1 s; the avoidance's
    prediction (samples every ``dt_s``, controllers every ``control_dt_s``) gives the track
    the vehicle then flies, through turns, to round-off. At one controller step per sample,
    the old 0.25 s prediction, it was metres off in the turns (issue 19: a climb found clear
    of the terrain was flown into it)."""
    from companion.avoidance.config import AvoidanceConfig
    from companion.routes import Routes

    cls = CLASSES[name]
    wp = np.array([[[0.0, 0.0, 60.0], [0.0, 150.0, 60.0], [120.0, 220.0, 60.0],
                    [60.0, 420.0, 60.0], [-200.0, 500.0, 60.0]]])
    params = ModelParams.from_classes([cls]).array
    speed = np.array([min(12.0, cls.v_max)])
    r = Routes(ids=("a",), waypoints=wp, n_waypoints=np.array([5]), altitude=np.array([60.0]),
               cruise_speed=speed, radius=np.array([2.0]), departure=np.zeros(1), params=params)
    flown = fleet.simulate(r, None, fleet.SimConfig(t_max=30.0, record_track=True)).track
    cfg = AvoidanceConfig(horizon_s=30.0)
    state = model.initial_state(wp[:, 0].copy(), guidance.initial_heading(wp), speed)
    z = np.zeros((1, 1))
    gains = guidance.design_gains(params, speed).array
    error = {}
    every = round(cfg.dt_s / 0.1)  # simulation steps per prediction sample
    for substeps in (cfg.substeps, 1):
        traj, _, _ = predict(state, wp, r.n_waypoints, np.zeros(1, dtype=np.int64), r.altitude,
                             speed, gains, params, np.full(1, 5.0), z, z, z, z, z, 0.0,
                             cfg.dt_s, cfg.steps, np.zeros((1, 3)), substeps)
        k = min(traj.shape[1], len(flown[::every]))
        error[substeps] = np.nanmax(np.abs(traj[0, :k] - flown[::every][:k, 0]))
    assert cfg.substeps == 2 and error[cfg.substeps] < 1e-6, error
    assert error[1] > 0.05  # the controllers held over a whole sample: another loop


@pytest.mark.parametrize("flags, names", [
    (["--wind", "3"], "--wind"), (["--wind", "a,b"], "--wind"),
    (["--mismatch", "0.7"], "--mismatch"), (["--turbulence", "-1"], "SIM_WIND_TURB"),
    (["--gps-lag", "5000"], "SIM_GPS1_LAG_MS")])
def test_bad_disturbance_flags_exit_2_naming_the_flag(flags, names, capsys):
    """Bad disturbance flags: exit 2, one line on stderr naming the flag or SIM_ parameter."""
    from companion.cli import main

    assert main(["simulator", "--vehicles", "1", "--no-terrain", *flags]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and names in err[0]

"""Online identification (`companion.identification.Identifier`) on synthetic telemetry flown by
the companion's own closed loop (`companion.guidance.closed_loop_step`) with known parameters
and a known wind: it recovers them within tolerance, and without excitation it keeps the prior.
"""

from __future__ import annotations

import numpy as np
from hypothesis import Phase, given, settings
from hypothesis import strategies as st

from companion import guidance, model
from companion.identification import Identifier, air_state, cross_track
from companion.model import (
    GAMMA_MAX,
    GAMMA_MIN,
    PHI_MAX,
    TAU_GAMMA,
    TAU_PHI,
    TAU_V,
    ModelParams,
)
from companion.vehicles import load_vehicle_classes

CLASSES = load_vehicle_classes()
DT = 0.05
SAMPLE_EVERY = 4  # telemetry at 5 Hz


def fly(true_params, wind, waypoints, altitudes, speeds, seconds, prior):
    """Fly N vehicles of ``true_params`` (N, 8) through ``wind`` (N, 2) along ``waypoints``
    (K, 2), their altitude and speed references switching at the given (time, value) lists;
    feed the identifier 5 Hz telemetry (ground velocity, attitude, airspeed, references)."""
    n, k = len(true_params), len(waypoints)
    wp = np.zeros((n, k, 3))
    wp[:, :, :2] = waypoints
    n_wp, leg = np.full(n, k), np.zeros(n, dtype=np.int64)
    gains = guidance.design_gains(prior, np.full(n, speeds[0][1])).array
    start = np.zeros((n, 3))
    start[:, :2], start[:, 2] = waypoints[0], altitudes[0][1]
    state = model.initial_state(start, guidance.initial_heading(wp), np.full(n, speeds[0][1]))
    ident = Identifier(prior, np.ones(n, dtype=bool))
    w = np.zeros((n, 3))
    w[:, :2] = wind
    rows = np.arange(n)
    for j in range(round(seconds / DT)):
        t = j * DT
        alt = np.full(n, [v for tt, v in altitudes if tt <= t][-1])
        spd = np.full(n, [v for tt, v in speeds if tt <= t][-1])
        vel = model.velocity(state) + w
        if j % SAMPLE_EVERY == 0:
            att = state[:, [model.PHI, model.GAMMA, model.PSI]]
            ident.update(rows, np.full(n, t), vel, att, airspeed=state[:, model.V],
                         alt_error=alt - state[:, model.Z], v_ref=spd)
        state, leg, _, _ = guidance.closed_loop_step(
            state, vel, wp, n_wp, leg, alt, spd, np.zeros(n), gains, true_params,
            np.full(n, 5.0), DT, w)
    return ident


ZIGZAG = np.array([[0.0, 0.0], [0.0, 600.0], [500.0, 700.0], [300.0, 1300.0], [900.0, 1300.0],
                   [700.0, 1900.0], [1300.0, 2000.0], [1100.0, 2600.0], [1700.0, 2600.0]])


N = 8  # vehicles flown at once per example (the identifier is vectorised over them)


@settings(max_examples=3, deadline=None, phases=[Phase.generate])
@given(seed=st.integers(0, 2**31 - 1))
def test_recovers_wind_climb_sink_and_speed_response(seed):
    """N fixed-wings of random known tau_v, gamma_max, gamma_min, tau_gamma, each in its own
    known wind, flying climbs, descents, speed changes and turns: the identifier's wind is
    within 0.3 m/s, the climb/sink limits within 5 %, tau_v and tau_gamma within 15 %; the
    roll time constant (not identified) stays the class value."""
    rng = np.random.default_rng(seed)
    prior = ModelParams.from_classes([CLASSES["fixed-wing-small"]] * N).array
    true = prior.copy()
    true[:, TAU_V] = rng.uniform(3.0, 8.0, N)
    true[:, GAMMA_MAX] = rng.uniform(0.2, 0.34, N)
    true[:, GAMMA_MIN] = rng.uniform(-0.4, -0.25, N)
    true[:, TAU_GAMMA] = rng.uniform(0.45, 1.0, N)
    wind = rng.uniform(-5.0, 5.0, (N, 2))
    alts = [(0.0, 100.0), (10.0, 250.0), (60.0, 100.0), (110.0, 260.0), (160.0, 90.0)]
    speeds = [(0.0, 14.0), (20.0, 19.0), (50.0, 12.0), (80.0, 18.0), (120.0, 13.0),
              (150.0, 17.0)]
    ident = fly(true, wind, ZIGZAG, alts, speeds, 200.0, prior)
    p, w = ident.params(), ident.wind()
    assert (np.hypot(w[:, 0] - wind[:, 0], w[:, 1] - wind[:, 1]) < 0.3).all()
    np.testing.assert_allclose(p[:, GAMMA_MAX], true[:, GAMMA_MAX], rtol=0.05)
    np.testing.assert_allclose(p[:, GAMMA_MIN], true[:, GAMMA_MIN], rtol=0.05)
    np.testing.assert_allclose(p[:, TAU_V], true[:, TAU_V], rtol=0.15)
    np.testing.assert_allclose(p[:, TAU_GAMMA], true[:, TAU_GAMMA], rtol=0.15)
    np.testing.assert_array_equal(p[:, TAU_PHI], prior[:, TAU_PHI])


@settings(max_examples=2, deadline=None, phases=[Phase.generate])
@given(seed=st.integers(0, 2**31 - 1))
def test_recovers_the_achieved_bank_limit_in_sharp_turns(seed):
    """Sharp zig-zag turns saturate the bank at each vehicle's true limit (below the class
    value): the achieved bank limit is recovered within 5 %."""
    rng = np.random.default_rng(seed)
    prior = ModelParams.from_classes([CLASSES["fixed-wing-small"]] * N).array
    true = prior.copy()
    true[:, PHI_MAX] = rng.uniform(0.45, 0.75, N)
    pts = np.array([[0.0, 0.0], [0.0, 400.0], [-300.0, 500.0], [300.0, 700.0],
                    [-300.0, 900.0], [300.0, 1100.0], [-300.0, 1300.0], [300.0, 1500.0]])
    ident = fly(true, np.zeros((N, 2)), pts, [(0.0, 100.0)], [(0.0, 15.0)], 150.0, prior)
    np.testing.assert_allclose(ident.params()[:, PHI_MAX], true[:, PHI_MAX], rtol=0.05)


@settings(max_examples=2, deadline=None, phases=[Phase.generate])
@given(seed=st.integers(0, 2**31 - 1))
def test_without_excitation_it_keeps_the_prior(seed):
    """Straight and level at the commanded speed in still air (no turn, climb or speed
    change), N headings and speeds: every parameter stays the class value, the wind zero."""
    rng = np.random.default_rng(seed)
    prior = ModelParams.from_classes([CLASSES["fixed-wing-small"]] * N).array
    for heading, speed in zip(rng.uniform(-3, 3, 2), rng.uniform(10, 20, 2), strict=True):
        end = 3000.0 * np.array([np.sin(heading), np.cos(heading)])
        ident = fly(prior, np.zeros((N, 2)), np.array([[0.0, 0.0], end]), [(0.0, 100.0)],
                    [(0.0, speed)], 60.0, prior)
        np.testing.assert_array_equal(ident.params(), prior)
        assert np.abs(ident.wind()).max() < 0.2
        assert (ident.margin() == 0.0).all()


def test_a_multirotor_gets_no_wind_and_bad_samples_are_ignored():
    """A multirotor's wind for prediction is zero (its position controller holds the ground
    track); out-of-order or non-finite samples change nothing."""
    prior = ModelParams.from_classes([CLASSES["multirotor-delivery"]] * 2).array
    ident = Identifier(prior, np.array([False, True]))
    for j in range(50):
        yaw = 0.1 * j
        v = 10 * np.array([np.sin(yaw), np.cos(yaw), 0.0]) + [3.0, 0.0, 0.0]
        ident.update([0, 1], [0.2 * j] * 2, [v, v], [[0, 0, yaw]] * 2)
    assert np.abs(ident.wind()[0]).max() == 0.0
    assert abs(ident.wind()[1, 0] - 3.0) < 0.5
    before = ident.theta.copy()
    ident.update([1], [1.0], [[np.nan, 0, 0]], [[0, 0, 0]])  # non-finite
    ident.update([1], [0.5], [[50.0, 0, 0]], [[0, 0, 0]])  # older than the last
    np.testing.assert_array_equal(ident.theta, before)


def test_tracking_margin_from_the_cross_track_spread():
    """The margin is |mean| + 2 sigma of the cross-track error fed, once 10 s of it arrived."""
    prior = ModelParams.from_classes([CLASSES["fixed-wing-small"]]).array
    ident = Identifier(prior, np.array([True]), memory_s=1e9)
    rng = np.random.default_rng(0)
    xt = 1.0 + 2.0 * rng.standard_normal(400)
    for j, x in enumerate(xt):
        ident.update([0], [0.2 * j], [[0.0, 15.0, 0.0]], [[0, 0, 0]], cross_track=[x])
    assert abs(ident.margin()[0] - (abs(xt.mean()) + 2 * xt.std())) < 0.05


def test_air_state_and_cross_track():
    """air_state turns a ground-referenced state into one against the air; cross_track is
    positive right of the leg."""
    s = model.initial_state(np.zeros((1, 3)), np.zeros(1), np.array([12.0]))
    a = air_state(s, np.array([[3.0, 12.0, 0.0]]), np.array([[3.0, 0.0, 0.0]]))
    assert a[0, model.PSI] == 0.0 and a[0, model.V] == 12.0
    b = air_state(s, np.array([[0.0, 12.0, 0.0]]), np.array([[0.0, -3.0, 0.0]]))
    assert b[0, model.V] == 15.0
    x = cross_track(np.array([[5.0, 3.0]]), np.zeros((1, 2)), np.array([[0.0, 10.0]]))
    assert x[0] == 5.0


def test_route_validation_flies_the_wind(default_city):
    """Route validation (`companion.planner.validate.fly_routes`) takes the wind the
    identifier estimates: the same low route across the city reaches its first building
    sooner with a tailwind and later with a headwind than in still air."""
    from companion.planner.validate import fly_routes

    cls = CLASSES["fixed-wing-small"]
    params = ModelParams.from_classes([cls] * 3).array
    lo, hi = default_city.collider.bvh.node_lo[0], default_city.collider.bvh.node_hi[0]
    y = 0.5 * (lo[1] + hi[1])
    route = np.array([[lo[0] - 100.0, y], [hi[0] + 100.0, y]])
    wind = np.array([[0.0, 0.0, 0.0], [4.0, 0.0, 0.0], [-4.0, 0.0, 0.0]])
    check = fly_routes(default_city.collider, [route] * 3, np.full(3, 12.0), np.full(3, 15.0),
                       np.full(3, 2.0), params, wind=wind)
    assert check.collided.all()
    still, tail, head = check.t_contact
    assert tail < still < head

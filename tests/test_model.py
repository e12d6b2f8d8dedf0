"""The kinematic model (eqs 1-8) and the route-following controllers (eqs 9-10)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion import guidance, model
from companion.model import GAMMA, PHI, PSI, G, ModelParams, V, X, Y, Z
from companion.vehicles import load_vehicle_classes

CLASSES = load_vehicle_classes()
SMALL = CLASSES["fixed-wing-small"]


def params(n=1, cls=SMALL):
    return ModelParams.from_classes([cls] * n).array


def fly(state, refs, p, dt, seconds):
    for _ in range(round(seconds / dt)):
        state = model.step(state, refs, p, dt)
    return state


def test_coordinated_turn_radius():
    """Steady bank phi at speed v: circle of radius v^2 / (g tan phi) within 1 %."""
    v, phi = 15.0, np.deg2rad(30.0)
    s = model.initial_state(np.zeros((1, 3)), np.zeros(1), np.array([v]))
    s[0, PHI] = phi
    refs = np.array([[0.0, phi, v]])
    p = params()
    track = []
    for _ in range(600):
        s = model.step(s, refs, p, 0.05)
        track.append(s[0, :2].copy())
    xy = np.array(track)
    centre = np.array([v**2 / (G * np.tan(phi)), 0.0])  # right turn from north: centre east
    radius = np.linalg.norm(xy - centre, axis=1)
    expected = v**2 / (G * np.tan(phi))
    assert np.abs(radius / expected - 1).max() < 0.01
    # and the heading rate is g tan(phi) / v (clockwise = increasing compass heading)
    assert model.derivatives(s, refs, p)[0, PSI] == pytest.approx(G * np.tan(phi) / v)


@pytest.mark.parametrize(("column", "ref_col", "tau_attr", "target"), [
    (GAMMA, 0, "tau_gamma", np.deg2rad(10)), (PHI, 1, "tau_phi", np.deg2rad(20)),
    (V, 2, "tau_v", 20.0),
])
def test_first_order_step_reaches_63_percent_at_tau(column, ref_col, tau_attr, target):
    s = model.initial_state(np.zeros((1, 3)), np.zeros(1), np.array([15.0]))
    refs = np.array([[0.0, 0.0, 15.0]])
    refs[0, ref_col] = target
    start = s[0, column]
    tau = getattr(SMALL, tau_attr)
    dt = tau / 50
    s = fly(s, refs, params(), dt, tau)
    fraction = (s[0, column] - start) / (target - start)
    assert fraction == pytest.approx(1 - np.exp(-1), abs=1e-6)


def test_rk4_error_at_the_chosen_step():
    """dt = 0.1 s RK4 vs a dt = 0.001 s reference over 60 s of manoeuvring: < 1 mm."""
    rng = np.random.default_rng(1)
    s0 = model.initial_state(np.zeros((4, 3)), rng.uniform(-3, 3, 4), np.full(4, 15.0))
    p = params(4)

    def run(dt):
        s = s0.copy()
        for k in range(round(60 / dt)):
            t = k * dt
            refs = np.column_stack([0.1 * np.sin(0.2 * np.floor(t) + np.arange(4)),
                                    0.5 * np.sign(np.sin(0.1 * np.floor(t) + np.arange(4))),
                                    np.full(4, 15.0 + 3 * np.sin(0.05 * np.floor(t)))])
            s = model.step(s, refs, p, dt)
        return s

    err = np.linalg.norm(run(0.1)[:, :3] - run(0.001)[:, :3], axis=1).max()
    assert err < 1e-3


def test_fleet_equals_single_runs_bit_for_bit():
    rng = np.random.default_rng(2)
    n = 100
    classes = [CLASSES[k] for k in rng.choice(sorted(CLASSES), n)]
    p = ModelParams.from_classes(classes).array
    s = model.initial_state(rng.uniform(-500, 500, (n, 3)), rng.uniform(-3, 3, n),
                            rng.uniform(10, 18, n))
    refs = model.clamp_refs(rng.normal(size=(n, 3)) * [0.2, 0.5, 3] + [0, 0, 15], p)
    fleet = fly(s.copy(), refs, p, 0.1, 30)
    for i in range(n):
        single = fly(s[i:i + 1].copy(), refs[i:i + 1], p[i:i + 1], 0.1, 30)
        assert np.array_equal(single[0], fleet[i])


@settings(max_examples=40, deadline=None)
@given(v=st.floats(9, 22), phi=st.floats(-0.78, 0.78), gamma=st.floats(-0.4, 0.3),
       vref=st.floats(-50, 100))
def test_speed_stays_positive_and_limits_hold(v, phi, gamma, vref):
    p = params()
    s = model.initial_state(np.zeros((1, 3)), np.zeros(1), np.array([v]))
    s[0, PHI], s[0, GAMMA] = phi, gamma
    refs = model.clamp_refs(np.array([[1.0, 2.0, vref]]), p)
    assert SMALL.v_min <= refs[0, 2] <= SMALL.v_max
    assert refs[0, 1] <= SMALL.phi_max and refs[0, 0] <= SMALL.gamma_max
    s = fly(s, refs, p, 0.1, 20)
    assert s[0, V] > 0 and abs(s[0, PHI]) <= SMALL.phi_max + 1e-12


# -- controllers ---------------------------------------------------------------------------------


def follow(cls, offset, alt0, seconds=90.0, dt=0.1, v=15.0):
    """Fly a straight north-bound leg from an offset start; returns time and errors."""
    p = params(1, cls)
    gains = guidance.design_gains(p, np.array([v])).array
    wp = np.array([[[0.0, 0.0, 100.0], [0.0, 5000.0, 100.0]]])
    s = model.initial_state(np.array([[offset, 0.0, alt0]]), np.zeros(1), np.array([v]))
    leg = np.zeros(1, dtype=np.int64)
    out = []
    for k in range(round(seconds / dt)):
        refs, leg, _, xt = guidance.follow_routes(
            s, model.velocity(s), wp, np.array([2]), leg, np.array([100.0]), np.array([v]),
            np.zeros(1), gains, p, np.array([5.0]))
        s = model.step(s, refs, p, dt)
        out.append((k * dt, xt[0], 100.0 - s[0, Z]))
    return np.array(out)


@pytest.mark.parametrize("name", sorted(CLASSES))
def test_cross_track_converges_with_bounded_overshoot(name):
    """From 20 m right of track: overshoot <= 10 % of the offset, within 0.5 m by 40 s."""
    cls = CLASSES[name]
    v = float(np.clip(15.0, cls.v_min, cls.v_max))
    run = follow(cls, 20.0, 100.0, v=v)
    t, n = run[:, 0], run[:, 1]
    assert n[0] == pytest.approx(20.0, abs=0.5)
    assert -n.min() <= 0.10 * 20.0
    assert np.abs(n[t >= 40]).max() < 0.5


def test_far_from_track_intercepts_instead_of_orbiting():
    run = follow(SMALL, 400.0, 100.0, seconds=120)
    n = run[:, 1]
    approach = n[: np.argmax(n < 1.0)]
    assert len(approach) > 0 and np.all(np.diff(approach) <= 1e-9)  # no orbiting
    assert n.min() > -0.01 * 400  # a 45 deg intercept of 400 m overshoots by < 1 %
    assert abs(n[-1]) < 0.5


def test_altitude_controller_settles_without_overshoot():
    run = follow(SMALL, 0.0, 80.0)  # 20 m below the reference
    t, he = run[:, 0], run[:, 2]
    assert he.min() > -0.2  # no overshoot above the reference (beyond 0.2 m)
    assert np.abs(he[t >= 30]).max() < 0.2


def test_leg_switching_turns_the_corner():
    p = params()
    gains = guidance.design_gains(p, np.array([15.0])).array
    wp = np.array([[[0, 0, 50], [0, 300, 50], [300, 300, 50], [300, 600, 50]]], float)
    s = model.initial_state(np.array([[0.0, 0.0, 50.0]]), np.zeros(1), np.array([15.0]))
    leg = np.zeros(1, dtype=np.int64)
    worst = 0.0
    for _ in range(2000):
        refs, leg, arrived, xt = guidance.follow_routes(
            s, model.velocity(s), wp, np.array([4]), leg, np.array([50.0]), np.array([15.0]),
            np.zeros(1), gains, p, np.array([5.0]))
        if arrived[0]:
            break
        s = model.step(s, refs, p, 0.1)
        worst = max(worst, abs(xt[0]))
    assert arrived[0] and leg[0] == 2
    assert np.hypot(s[0, X] - 300, s[0, Y] - 600) < 10
    assert worst < 30  # the corners are cut by about the anticipation distance, not more

"""The simulated vehicle's own autopilot navigation, imitating ArduPilot's (not the companion's
controllers): L1 lateral guidance and a TECS-like height/speed loop for the plane, a position
controller for the multirotor (ArduCopter, and a QuadPlane in VTOL flight).

Pure vectorised functions over n vehicles (numpy arrays, ENU metres, seconds, radians; headings
compass, clockwise from north). ArduPilot works in NE: where a rule is a 2-D cross product we
evaluate it in NE, ``cross_ne(a, b) = a_N b_E - a_E b_N`` (`Vector2f::operator%`).
"""

from __future__ import annotations

import numpy as np

from companion.model import G


def cross_ne(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n,) NE cross product a % b of (n, 2) ENU vectors."""
    return a[:, 1] * b[:, 0] - a[:, 0] * b[:, 1]


def _unit(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    norm = np.hypot(v[:, 0], v[:, 1])
    return v / np.maximum(norm, 1e-9)[:, None], norm


def _ground_velocity(v: np.ndarray, psi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ground velocity (n, 2) and speed (n,), at least 0.1 m/s along the heading
    (`AP_L1_Control::update_waypoint`: "use a small ground speed vector in the right
    direction")."""
    gs = np.hypot(v[:, 0], v[:, 1])
    slow = gs < 0.1
    if slow.any():
        v = v.copy()
        v[slow] = 0.1 * np.column_stack([np.sin(psi[slow]), np.cos(psi[slow])])
        gs = np.maximum(gs, 0.1)
    return v, gs


def l1_distance(gs: np.ndarray, period: np.ndarray, damping: np.ndarray) -> np.ndarray:
    """L1 look-ahead [m]: 1/pi * NAVL1_DAMPING * NAVL1_PERIOD * ground speed
    (`AP_L1_Control::update_waypoint`, `_L1_dist`)."""
    return 0.3183099 * damping * period * gs


def l1_waypoint(p: np.ndarray, v: np.ndarray, psi: np.ndarray, a: np.ndarray, b: np.ndarray,
                period: np.ndarray, damping: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lateral acceleration demand [m/s^2, + = turn right] along the leg a -> b.

    p (n, 2) positions, v (n, 2) ground velocities, psi (n,) headings, a/b (n, 2) previous and
    next waypoint [m]; period [s] / damping [-] NAVL1_PERIOD / NAVL1_DAMPING. Returns the
    demand and the cross-track error [m] (`_crosstrack_error`, + = left of the leg in
    ArduPilot's NE sign). Rules of `AP_L1_Control::update_waypoint`: beyond L1 from A and
    behind it, fly to A; more than 3 s past B, fly back to B; otherwise Nu = Nu1 + Nu2 with
    sin Nu1 = crosstrack / L1 (within +-0.7071) and Nu2 the angle of the ground velocity to
    the leg; Nu within +-90 deg; demand = 4 zeta^2 V^2 sin(Nu) / L1.
    """
    v, gs = _ground_velocity(v, psi)
    l1 = l1_distance(gs, period, damping)
    ab = b - a
    short = np.hypot(ab[:, 0], ab[:, 1]) < 1e-6
    if short.any():
        ab = ab.copy()
        ab[short] = b[short] - p[short]
    ab_u, ab_len = _unit(ab)
    a_air = p - a
    xtrack = cross_ne(a_air, ab_u)
    wp_a = np.hypot(a_air[:, 0], a_air[:, 1])
    along = (a_air * ab_u).sum(axis=1)
    # on the leg
    nu2 = np.arctan2(cross_ne(v, ab_u), (v * ab_u).sum(axis=1))
    nu1 = np.arcsin(np.clip(xtrack / np.maximum(l1, 0.1), -0.7071, 0.7071))
    nu = nu1 + nu2
    to_a = (wp_a > l1) & (along / np.maximum(wp_a, 1.0) < -0.7071)
    past_b = ~to_a & (along > ab_len + 3.0 * gs)
    for mask, point in ((to_a, a), (past_b, b)):
        if mask.any():
            u, _ = _unit(point[mask] - p[mask])
            vm = v[mask]
            nu[mask] = np.arctan2(cross_ne(vm, u), (vm * u).sum(axis=1))
    nu = np.clip(nu, -0.5 * np.pi, 0.5 * np.pi)
    return 4.0 * damping**2 * gs**2 / l1 * np.sin(nu), xtrack


def l1_loiter(p: np.ndarray, v: np.ndarray, psi: np.ndarray, centre: np.ndarray,
              radius: np.ndarray, direction: np.ndarray, period: np.ndarray,
              damping: np.ndarray) -> np.ndarray:
    """Lateral acceleration demand [m/s^2, + = right] to capture and hold a loiter circle.

    centre (n, 2) [m], radius (n,) [m], direction (n,) +1 clockwise / -1 counter-clockwise.
    `AP_L1_Control::update_loiter`: a capture demand (L1 towards the centre) and a circle demand
    (PD on the radial error with omega = 2 pi / NAVL1_PERIOD, Kx = omega^2,
    Kv = 2 zeta omega, plus the centripetal V_t^2 / max(R/2, R + e)); outside the circle the
    capture demand is used while it turns less in the loiter direction.
    """
    v, gs = _ground_velocity(v, psi)
    l1 = l1_distance(gs, period, damping)
    omega = 2.0 * np.pi / period
    kx, kv = omega**2, 2.0 * damping * omega
    a_air = p - centre
    dist = np.hypot(a_air[:, 0], a_air[:, 1])
    unit = np.where((dist > 0.1)[:, None], a_air / np.maximum(dist, 1e-9)[:, None],
                    v / gs[:, None])
    xvel_cap = cross_ne(unit, v)
    lvel_cap = -(v * unit).sum(axis=1)
    nu = np.clip(np.arctan2(xvel_cap, lvel_cap), -0.5 * np.pi, 0.5 * np.pi)
    cap = 4.0 * damping**2 * gs**2 / l1 * np.sin(nu)
    err = dist - radius
    pd = err * kx - lvel_cap * kv
    tangent = xvel_cap * direction
    pd = np.where((lvel_cap < 0) & (tangent < 0), np.maximum(pd, 0.0), pd)
    ctr = tangent**2 / np.maximum(0.5 * radius, radius + err)
    circ = direction * (pd + ctr)
    use_cap = (err > 0) & (direction * cap < direction * circ)
    return np.where(use_cap, cap, circ)


def bank_demand(lat_acc: np.ndarray, pitch: np.ndarray, roll_limit: np.ndarray) -> np.ndarray:
    """Bank angle [rad] for a lateral acceleration: cos(pitch) atan(a / g)
    (`AP_L1_Control::nav_roll_cd`), within +-ROLL_LIMIT_DEG (`Plane::calc_nav_roll`)."""
    return np.clip(np.cos(pitch) * np.arctan(lat_acc / G), -roll_limit, roll_limit)


def turn_distance(wp_radius: np.ndarray, l1: np.ndarray, turn_deg: np.ndarray) -> np.ndarray:
    """Distance before a waypoint at which it counts as reached [m]:
    min(WP_RADIUS, L1) scaled by the turn angle / 90 deg below 90 deg
    (`AP_L1_Control::turn_distance(wp_radius, turn_angle)`, used by `Plane::verify_nav_wp`)."""
    return np.minimum(wp_radius, l1) * np.minimum(np.abs(turn_deg), 90.0) / 90.0


def tecs(h: np.ndarray, h_dem: np.ndarray, alt_ref: np.ndarray, airspeed: np.ndarray,
         speed_ref: np.ndarray, climb_max: np.ndarray, sink_max: np.ndarray,
         time_const: np.ndarray, pitch_min: np.ndarray, pitch_max: np.ndarray,
         v_min: np.ndarray, v_max: np.ndarray, dt: float
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Height and speed loop of a plane (TECS-like), for the point-mass dynamics.

    The height demand moves towards ``alt_ref`` at no more than TECS_CLMB_MAX up and
    TECS_SINK_MAX down [m/s] (`AP_TECS::_update_height_demand`); the climb-rate demand is its
    rate plus the height error over TECS_TIME_CONST (`AP_TECS::_update_energies`, the height
    error feeds back with 1/timeConstant), within [-SINK_MAX, CLMB_MAX]; the flight-path angle
    reference is asin(climb / airspeed) within PTCH_LIM_MIN/MAX_DEG; the speed reference is
    ``speed_ref`` within AIRSPEED_MIN/MAX (`AP_TECS::_update_speed_demand`).

    h, h_dem, alt_ref (n,) [m]; airspeed, speed_ref (n,) [m/s]. Returns gamma_ref [rad],
    v_ref [m/s] and the new height demand [m].
    """
    step = np.clip(alt_ref - h_dem, -sink_max * dt, climb_max * dt)
    h_dem = h_dem + step
    climb = np.clip(step / dt + (h_dem - h) / time_const, -sink_max, climb_max)
    gamma = np.arcsin(np.clip(climb / np.maximum(airspeed, 1.0), -1.0, 1.0))
    return np.clip(gamma, pitch_min, pitch_max), np.clip(speed_ref, v_min, v_max), h_dem


#: Jerk limits of the position controller's shaping [m/s^3] (`AC_PosControl.h`
#: POSCONTROL_JERK_XY 5, POSCONTROL_JERK_Z 5: PSC_JERK_XY / PSC_JERK_Z defaults).
JERK_XY = 5.0
JERK_Z = 5.0


def sqrt_controller(error: np.ndarray, p: np.ndarray, accel: np.ndarray) -> np.ndarray:
    """Rate demand for an error (n,) (`AC_AttitudeControl::sqrt_controller`): linear p e near
    zero, sqrt(2 a (|e| - a / 2p^2)) beyond a / p^2, so the demand can be stopped within the
    acceleration limit."""
    lin = accel / np.maximum(p * p, 1e-9)
    e = np.abs(error)
    out = np.where(e <= lin, p * e, np.sqrt(np.maximum(2.0 * accel * (e - 0.5 * lin), 0.0)))
    return np.sign(error) * out


def _clip_norm(v: np.ndarray, limit: np.ndarray) -> np.ndarray:
    u, n = _unit(v)
    return u * np.minimum(n, limit)[:, None]


def position_controller(p: np.ndarray, v: np.ndarray, target: np.ndarray, has_pos: np.ndarray,
                        v_ff: np.ndarray, has_vel: np.ndarray, v_des: np.ndarray,
                        integ: np.ndarray, lim: dict[str, np.ndarray], dt: float
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Multirotor position/velocity controller (`AC_PosControl::input_pos_vel_accel_xy` /
    `update_xy_controller`, `update_z_controller`), horizontal and vertical, n vehicles.

    p, v (n, 3) position [m] and ground velocity [m/s]; target (n, 3) position target [m] used
    where ``has_pos``; v_ff (n, 3) velocity target or feed-forward [m/s] used where
    ``has_vel`` (position only: stop at the target; velocity only: follow it; both: follow the
    velocity and correct onto the position, as GUIDED pos+vel). v_des (n, 3) the shaped
    velocity demand of the previous step, integ (n, 3) the velocity-loop integrators [m/s^2]
    (updated copies returned). ``lim`` holds (n,) arrays: speed_xy, speed_up, speed_dn [m/s]
    (WPNAV_SPEED / _UP / _DN or Q_WP_*), accel_xy, accel_z [m/s^2] (WPNAV_ACCEL / _ACCEL_Z),
    angle_max [rad] (ANGLE_MAX), pos_xy_p, vel_xy_p, vel_xy_i, pos_z_p, vel_z_p (PSC_*).

    The position error gives a velocity demand through :func:`sqrt_controller` with the
    acceleration limit, within the speed limits, plus the velocity target; that demand is
    shaped to change by at most accel_xy / accel_z (`shape_vel_accel`: the vehicle accelerates
    within WPNAV_ACCEL); the velocity loop adds P and I on the velocity error to the shaped
    acceleration, and the horizontal total is limited to g tan(ANGLE_MAX)
    (`AC_PosControl::limit_accel_xy`). Returns the acceleration demand (n, 3) [m/s^2], the
    shaped velocity demand and the integrators.
    """
    e_xy = np.where(has_pos[:, None], target[:, :2] - p[:, :2], 0.0)
    e_u, e_n = _unit(e_xy)
    vd_mag = np.minimum(sqrt_controller(e_n, lim["pos_xy_p"], lim["accel_xy"]), lim["speed_xy"])
    want = np.empty_like(p)
    want[:, :2] = e_u * vd_mag[:, None] + np.where(has_vel[:, None], v_ff[:, :2], 0.0)
    ez = np.where(has_pos, target[:, 2] - p[:, 2], 0.0)
    want[:, 2] = np.clip(sqrt_controller(ez, lim["pos_z_p"], lim["accel_z"]), -lim["speed_dn"],
                         lim["speed_up"]) + np.where(has_vel, v_ff[:, 2], 0.0)
    # shaping (`shape_vel_accel`): the acceleration towards the wanted velocity is a sqrt
    # controller of the velocity error with gain jerk / accel, within the acceleration limit
    shaped = v_des.copy()
    d_u, d_n = _unit(want[:, :2] - v_des[:, :2])
    acc = np.minimum(sqrt_controller(d_n, JERK_XY / lim["accel_xy"], JERK_XY), lim["accel_xy"])
    shaped[:, :2] += d_u * np.minimum(acc * dt, d_n)[:, None]
    dz = want[:, 2] - v_des[:, 2]
    acc_z = np.clip(sqrt_controller(dz, JERK_Z / lim["accel_z"], JERK_Z), -lim["accel_z"],
                    lim["accel_z"])
    shaped[:, 2] += np.sign(dz) * np.minimum(np.abs(acc_z) * dt, np.abs(dz))
    a_ff = (shaped - v_des) / dt
    err = shaped - v
    tilt = G * np.tan(lim["angle_max"])
    integ = integ.copy()
    near = np.linalg.norm(err, axis=1) < 1.0  # integrate near the demand only (no wind-up)
    integ[near] += lim["vel_xy_i"][near, None] * err[near] * dt
    integ[:, :2] = _clip_norm(integ[:, :2], 0.5 * tilt)
    integ[:, 2] = np.clip(integ[:, 2], -2.0, 2.0)
    a = a_ff + err * np.column_stack([lim["vel_xy_p"], lim["vel_xy_p"], lim["vel_z_p"]]) + integ
    a[:, :2] = _clip_norm(a[:, :2], tilt)
    a[:, 2] = np.clip(a[:, 2], -G, G)
    return a, shaped, integ


def yaw_rate(psi: np.ndarray, target: np.ndarray, slew: np.ndarray) -> np.ndarray:
    """Yaw rate [rad/s] turning ``psi`` towards ``target`` (n,) by the short way, at most
    ``slew`` (ATC_SLEW_YAW, `AC_AttitudeControl` yaw slew limit) [rad/s]."""
    err = (target - psi + np.pi) % (2.0 * np.pi) - np.pi
    return np.clip(4.0 * err, -slew, slew)

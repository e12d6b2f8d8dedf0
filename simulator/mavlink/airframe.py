"""The simulated vehicles' autopilot navigation and truth, struct-of-arrays over N vehicles.

Each vehicle's autopilot (:mod:`simulator.mavlink.autopilot`) only rewrites its row of the
route arrays (waypoints, loop flag, altitude and speed references) or its multirotor target;
one vectorised step turns them into references with ArduPilot-like navigation
(:mod:`simulator.navigation`: L1 + TECS wing-borne, the position controller on rotors), moves
every airborne vehicle with the fleet truth (:class:`simulator.truth.FleetTruth`: the same step
the in-process fleet flies) through the SITL environment (:mod:`simulator.environment`: wind,
turbulence, GPS, mismatch), checks it against the terrain and reports who reached the end of
its route. The navigation and SIM_ parameters it reads from each vehicle's table are
:mod:`simulator.mavlink.nav_params`'. The companion's model and controllers are not used here.

Known difference: a route's last point counts as reached within :attr:`Airframe.accept` (5 m)
or past its finish line, where ArduPlane's `verify_nav_wp` uses WP_RADIUS capped by L1; and a
GUIDED target is flown as a leg to it, where ArduPlane circles it from the start
(`ModeGuided::update` → `update_loiter`). Both matter for a companion that re-sends targets
closer than L1 or WP_LOITER_RAD: on ArduPlane that circles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion import model
from companion.mavlink.frames import Frame
from companion.terrain.collision import TerrainCollider
from simulator import navigation as nav
from simulator.environment import Environment, Gps, Turbulence, draw_mismatch, wind_enu
from simulator.mavlink.nav_params import default_arrays, read_tables
from simulator.truth import FleetTruth

MAX_WAYPOINTS = 64
LOITER_POINTS = 16  # kept for callers; loiters are flown as circles (L1 loiter), not polygons
PARAM_REFRESH_S = 1.0  # a PARAM_SET of a navigation or SIM_ parameter acts within this [s]

@dataclass
class StepEvents:
    """What one physics step produced: vehicles at the end of their route, terrain contacts
    (index, position), and the currently overlapping pairs (ground truth)."""

    route_done: np.ndarray
    terrain_hits: list[tuple[int, np.ndarray]]
    overlaps: set[tuple[int, int]]


class Airframe:
    """N vehicles' navigation targets and their truth.

    Attributes (all (N, ...) numpy arrays)
    ----------
    state : (N, 7) true state (ENU [m], compass heading, gamma, phi [rad], speed [m/s]); the
        truth's own array
    params : (N, 8) model parameters as the vehicle's table states them (the truth applies
        each vehicle's mismatch on top)
    flying : (N,) bool, airborne (landed vehicles are not integrated)
    waypoints : (N, W, 3) route [m]; n_waypoints (N,); leg (N,); loop (N,) bool
    loiter_on : (N,) bool, circling loiter_centre (N, 2) [m] at loiter_radius (N,) [m] in
        loiter_dir (N,) (+1 clockwise)
    alt_ref, speed_ref : (N,) references [m], [m/s]
    radius : (N,) exclusion radius [m]
    velocity : (N, 3) true ground velocity [m/s]
    hover : (N,) bool, in multirotor flight (a copter always, a QuadPlane in VTOL flight)
    hover_xy : (N, 2) the horizontal position target [m]; target (N, 3) position target,
        target_vel (N, 3) velocity target [m/s], has_pos / has_vel (N,) bool which of them is
        set; vz_limits (N, 2) climb and descent rates, hover_speed (N,) horizontal speed [m/s]
    """

    def __init__(self, homes: np.ndarray, headings: np.ndarray, params: np.ndarray,
                 radius: np.ndarray, collider: TerrainCollider | None,
                 environment: Environment | None = None, dt: float = 0.05,
                 first_index: int = 0) -> None:
        n = len(homes)
        env = environment or Environment()
        self.environment = env
        # a fleet split over worker processes: vehicle k of the slice starting at first_index
        # draws from its own stream (same seed, same layout: the same vehicles)
        rng = np.random.default_rng(env.seed if first_index == 0 else [env.seed, first_index])
        tau, limits, rotor = draw_mismatch(n, env.mismatch, rng)
        self.params = params.copy()
        self.truth = FleetTruth(model.initial_state(homes, headings, params[:, model.V_MIN]),
                                self.params, np.asarray(radius, float), collider, tau, limits,
                                rotor)
        self.state = self.truth.state
        self.velocity = self.truth.velocity
        self.velocity[:] = 0.0
        self.hover = self.truth.rotor
        self.homes = homes.astype(float).copy()
        self._init_route(homes, params)
        self.radius = self.truth.radius
        self.accept = np.full(n, 5.0)
        self.collider = collider
        self._init_rotor_targets(homes)
        self.tables: list[dict] | None = None
        self.frames = [Frame.QUADPLANE] * n
        self.t = 0.0
        self.next_refresh = 0.0
        self.turbulence = Turbulence(n, rng)
        self.gps = Gps(homes.astype(float), rng, dt)
        #: (N, 3) reported positions [m] and velocities [m/s] (the GPS-based estimate) as of
        #: the last step; updated in place (telemetry converts the whole array once a step)
        self.reported_pos = homes.astype(float).copy()
        self.reported_vel = np.zeros((n, 3))
        self.wing_nav, self.rotor_nav, self.sim = default_arrays(n, env)
        self._default_rotor_limits()

    def _init_route(self, homes: np.ndarray, params: np.ndarray) -> None:
        """Every vehicle on the ground at home, its wing-borne route there."""
        n = len(homes)
        self.flying = np.zeros(n, dtype=bool)
        self.waypoints = np.repeat(homes[:, None, :], MAX_WAYPOINTS, axis=1)
        self.n_waypoints = np.full(n, 2, dtype=np.int64)
        self.leg = np.zeros(n, dtype=np.int64)
        self.loop = np.zeros(n, dtype=bool)
        self.finished = np.zeros(n, dtype=bool)  # route end reported (once per route)
        self.loiter_on = np.zeros(n, dtype=bool)
        self.loiter_centre = homes[:, :2].copy()
        self.loiter_radius = np.full(n, 60.0)
        self.loiter_dir = np.ones(n)
        self.alt_ref = homes[:, 2].copy()
        self.h_dem = homes[:, 2].copy()  # TECS height demand [m]
        self.speed_ref = params[:, model.V_MIN].copy()

    def _init_rotor_targets(self, homes: np.ndarray) -> None:
        """Every vehicle's multirotor target: hold home (none flies on its rotors yet)."""
        n = len(homes)
        self.hover_xy = homes[:, :2].copy()
        self.target = homes.astype(float).copy()
        self.target_vel = np.zeros((n, 3))
        self.has_pos = np.ones(n, dtype=bool)
        self.has_vel = np.zeros(n, dtype=bool)
        self.target_yaw = np.full(n, np.nan)
        self.sequenced = np.zeros(n, dtype=bool)  # hover_at: horizontal first, then vertical
        self.hold_z = homes[:, 2].copy()
        self.integ = np.zeros((n, 3))
        self.v_des = np.zeros((n, 3))  # shaped velocity demand of the position controller
        self.vz_limits = np.ones((n, 2))
        self.hover_speed = np.ones(n)
        self.multirotor = np.zeros(n, dtype=bool)  # a copter: never wing-borne
        self.rotor_route = np.zeros(n, dtype=bool)  # a copter following the route arrays

    # -- parameters ------------------------------------------------------------------------

    def bind_params(self, tables: list[dict], frames: list[Frame]) -> None:
        """Read navigation and SIM_ parameters from each vehicle's table from now on (the
        environment's SIM_ values are written into the tables first, as SITL's defaults)."""
        self.tables = tables
        self.frames = list(frames)
        self.multirotor[:] = [f is Frame.COPTER for f in frames]
        for table in tables:
            for k, v in self.environment.sim_params().items():
                if k in table:
                    table[k].value = v
        self._refresh()
        self._default_rotor_limits()

    def _default_rotor_limits(self) -> None:
        """Every vehicle's multirotor speed limits back to its table's (WPNAV_SPEED* /
        Q_WP_SPEED*)."""
        self.vz_limits[:] = np.column_stack([self.rotor_nav["speed_up"],
                                             self.rotor_nav["speed_dn"]])
        self.hover_speed[:] = self.rotor_nav["speed_xy"]

    def _refresh(self) -> None:
        if self.tables is None:
            self.truth.refresh_params()
            return
        read_tables(self.tables, self.frames, self.wing_nav, self.rotor_nav, self.sim)
        self.truth.refresh_params()  # the autopilot rewrites rows of params on PARAM_SET

    # -- fixed-wing targets ---------------------------------------------------------------

    def set_route(self, i: int, points: np.ndarray, altitude: float, speed: float,
                  loop: bool = False) -> None:
        """Vehicle i follows ``points`` (K, 2 or 3) from its first leg (loop: repeat forever);
        from VTOL flight it transitions towards the first point that is not where it is."""
        k = min(len(points), MAX_WAYPOINTS)
        if self.hover[i] and not self.multirotor[i]:
            away = np.asarray(points)[:k, :2] - self.state[i, :2]
            far = np.flatnonzero(np.hypot(away[:, 0], away[:, 1]) > 1.0)
            self.transition(i, float(np.arctan2(*away[far[0]])) if len(far) else
                            float(self.state[i, model.PSI]))
        self.waypoints[i, :k, :2] = points[:k, :2]
        self.waypoints[i, k:, :2] = points[k - 1, :2]
        self.waypoints[i, :, 2] = altitude
        self.n_waypoints[i] = k
        self.leg[i] = 0
        self.loop[i] = loop
        self.finished[i] = False
        self.loiter_on[i] = False
        self.alt_ref[i] = altitude
        self.speed_ref[i] = speed
        if self.multirotor[i]:  # a copter flies the route on its rotors, point to point
            self.track(i, self.waypoints[i, min(1, k - 1)], None)
            self.rotor_route[i] = True
            self.hover_speed[i] = speed  # as DO_CHANGE_SPEED sets WPNAV's speed

    def loiter(self, i: int, centre: np.ndarray, radius: float, altitude: float,
               speed: float) -> None:
        """Vehicle i circles ``centre`` at |radius| (clockwise for radius >= 0, as ArduPlane's
        loiter direction follows the radius sign) with L1 loiter (`AP_L1_Control::
        update_loiter`)."""
        c = np.asarray(centre, float)
        self.set_route(i, np.stack([self.state[i, :2], c[:2]]), altitude, speed)
        self.loiter_on[i] = True
        self.loiter_centre[i] = c[:2]
        self.loiter_radius[i] = max(abs(float(radius)), 1.0)
        self.loiter_dir[i] = -1.0 if radius < 0 else 1.0
        if self.multirotor[i]:
            self.track(i, np.r_[c[:2], altitude], None)

    def launch(self, i: int, heading: float | None = None) -> None:
        """Vehicle i leaves the ground: a plane at its minimum speed, wings level; a copter on
        its rotors, holding where it is."""
        self.flying[i] = True
        s = self.state[i]
        if heading is not None:
            s[model.PSI] = heading
        self.h_dem[i] = s[model.Z]
        if self.multirotor[i]:
            self.vz_limits[i] = self.rotor_nav["speed_up"][i], self.rotor_nav["speed_dn"][i]
            self.hover_speed[i] = self.rotor_nav["speed_xy"][i]
            self.track(i, s[:3].copy(), None)
            return
        s[model.V] = self.params[i, model.V_MIN]
        s[model.GAMMA] = 0.0
        s[model.PHI] = 0.0
        self.velocity[i] = 0.0  # still on the ground: a VTOL take-off may follow at once

    def transition(self, i: int, heading: float) -> None:
        """Vehicle i leaves VTOL flight: wing-borne at its minimum speed along ``heading``
        [rad, compass], level, from where it hovers (an instant forward transition). A copter
        stays on its rotors."""
        if not self.hover[i] or self.multirotor[i]:
            return
        self.hover[i] = False
        s = self.state[i]
        s[model.V] = self.params[i, model.V_MIN]
        s[model.PSI] = heading
        s[model.GAMMA] = s[model.PHI] = 0.0
        self.h_dem[i] = s[model.Z]
        self.velocity[i] = model.velocity(self.state[i:i + 1])[0]

    # -- multirotor targets ---------------------------------------------------------------

    def _rotor(self, i: int) -> None:
        if not self.hover[i]:
            self.hover[i] = True
            self.truth.rotor_accel[i] = 0.0
            self.integ[i] = 0.0
            self.v_des[i] = self.velocity[i]  # no jump in the demand when the rotors take over
            self.loiter_on[i] = False

    def track(self, i: int, position_enu: np.ndarray | None, velocity_enu: np.ndarray | None,
              yaw: float | None = None) -> None:
        """Vehicle i flies as a multirotor to a target (`AC_PosControl` via ArduCopter's
        `ModeGuided` set_destination / set_velocity / set_destination_posvel): position only
        (stop there), velocity only (follow it), or both (follow the velocity, correcting onto
        the moving position: feed-forward). Neither: hold where it is. ``yaw`` [rad, compass]
        or None (face the direction of travel). Speed limits are :attr:`hover_speed` and
        :attr:`vz_limits` (WPNAV_SPEED* / Q_WP_SPEED* at launch, or as :meth:`hover_at` or a
        DO_CHANGE_SPEED set them); accelerations and gains the vehicle's WPNAV_* / PSC_*
        (copter) or Q_WP_* / Q_P_* (QuadPlane) parameters."""
        self._rotor(i)
        if position_enu is None and velocity_enu is None:
            position_enu = self.state[i, :3].copy()
        self.has_pos[i] = position_enu is not None
        self.has_vel[i] = velocity_enu is not None
        if position_enu is not None:
            self.target[i] = np.asarray(position_enu, float)[:3]
            self.hover_xy[i] = self.target[i, :2]
            self.alt_ref[i] = self.target[i, 2]
        self.target_vel[i] = 0.0 if velocity_enu is None else np.asarray(velocity_enu, float)
        self.target_yaw[i] = np.nan if yaw is None else yaw
        self.sequenced[i] = False
        self.rotor_route[i] = False

    def hover_at(self, i: int, xy: np.ndarray, altitude: float, climb: float, descent: float,
                 speed: float, climb_anywhere: bool = False) -> None:
        """Vehicle i flies as a multirotor: to ``xy`` (ENU [m]) at up to ``speed`` [m/s], then
        vertically to ``altitude`` at up to ``climb`` / ``descent`` [m/s] — the position-only
        case of :meth:`track`, the vertical move waiting until it is within 1 m of the point
        (QuadPlane VTOL takeoff and QLAND go straight up and down, ``QuadPlane::
        vtol_position_controller``); with ``climb_anywhere`` it climbs and descends while it
        moves (a copter's independent Z controller)."""
        self.track(i, np.r_[np.asarray(xy, float)[:2], altitude], None)
        self.sequenced[i] = not climb_anywhere
        self.hold_z[i] = self.state[i, model.Z]
        self.vz_limits[i] = climb, descent
        self.hover_speed[i] = speed

    def land(self, i: int, ground: float) -> None:
        """Vehicle i is on the ground (no longer integrated)."""
        self.flying[i] = False
        self.state[i, model.Z] = ground
        self.state[i, model.GAMMA] = 0.0
        self.state[i, model.PHI] = 0.0
        self.velocity[i] = 0.0
        self.hover[i] = False
        self.gps.reset(i, self.state[i, :3])
        self._report()

    # -- what the vehicle reports -----------------------------------------------------------

    def reported(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Vehicle i's state (7,) with the position it reports (the GPS-based estimate, see
        :class:`simulator.environment.Gps`) and its reported velocity (3,) [m/s]."""
        s = self.state[i].copy()
        s[:3] = self.reported_pos[i]
        return s, self.reported_vel[i].copy()

    def _report(self) -> None:
        g = self.gps
        age = self.t - g.fix_valid_time
        np.multiply(g.fix_vel, age[:, None], out=self.reported_pos)
        self.reported_pos += g.fix_pos
        self.reported_vel[:] = g.fix_vel

    def gps_fix(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Vehicle i's last raw GPS fix: position (3,) [m], velocity (3,) [m/s]."""
        return self.gps.fix_pos[i].copy(), self.gps.fix_vel[i].copy()

    # -- the step --------------------------------------------------------------------------

    def step(self, dt: float) -> StepEvents:
        """Advance every airborne vehicle by ``dt`` [s]."""
        if self.t >= self.next_refresh - 1e-9:
            self._refresh()
            self.next_refresh = self.t + PARAM_REFRESH_S
        self.t += dt
        fly = np.flatnonzero(self.flying)
        self.velocity[~self.flying] = 0.0
        if not len(fly):
            self.gps.record(self.t, self.state[:, :3], self.velocity, self.sim, self._m_lon())
            self._report()
            return StepEvents(np.zeros(0, dtype=np.int64), [], set())
        wind = self._wind(fly)
        rotor = self.hover[fly]
        w, r = fly[~rotor], fly[rotor]
        refs = self._wing_refs(w, dt) if len(w) else None
        cmd = self._rotor_cmd(r, dt) if len(r) else None
        moved = self.truth.step(fly, dt, refs, cmd, wind)
        hits = [(int(fly[j]), self.state[fly[j], :3].copy()) for j in np.flatnonzero(moved.hit)]
        finished = self._advance_routes(w) if len(w) else np.zeros(0, dtype=np.int64)
        if len(r):
            finished = np.concatenate([finished, self._advance_rotor_routes(r)])
        self.gps.record(self.t, self.state[:, :3], self.velocity, self.sim, self._m_lon())
        self._report()
        return StepEvents(finished, hits, moved.overlaps)

    def _m_lon(self) -> float:
        return 111319.5  # one degree of longitude at the equator [m] (glitch offsets only)

    def _wind(self, fly: np.ndarray) -> np.ndarray:
        """(k, 3) air velocity at the flying vehicles (SITL's steady wind + turbulence)."""
        s = {k: v[fly] for k, v in self.sim.items() if k.startswith("SIM_WIND")}
        height = self.state[fly, model.Z] - self.homes[fly, 2]
        wind = wind_enu(s["SIM_WIND_SPD"], s["SIM_WIND_DIR"], s["SIM_WIND_DIR_Z"],
                        s["SIM_WIND_T"], s["SIM_WIND_T_ALT"], s["SIM_WIND_T_COEF"], height)
        if self.sim["SIM_WIND_TURB"].any():
            airborne = self.flying.copy()
            wind += self.turbulence.step(self.sim["SIM_WIND_TURB"], airborne)[fly]
        return wind

    def _wing_refs(self, w: np.ndarray, dt: float) -> np.ndarray:
        """(k, 3) references of wing-borne vehicles w: L1 bank, TECS gamma and speed."""
        s = self.state[w]
        p, v, psi = s[:, :2], self.velocity[w, :2], s[:, model.PSI]
        period, damping = self.wing_nav["NAVL1_PERIOD"][w], self.wing_nav["NAVL1_DAMPING"][w]
        leg = self.leg[w]
        rows = np.arange(len(w))
        a = self.waypoints[w, leg, :2]
        b = self.waypoints[w, leg + 1, :2]
        lat, _ = nav.l1_waypoint(p, v, psi, a, b, period, damping)
        lo = self.loiter_on[w]
        if lo.any():
            j = rows[lo]
            lat[j] = nav.l1_loiter(p[j], v[j], psi[j], self.loiter_centre[w[j]],
                                   self.loiter_radius[w[j]], self.loiter_dir[w[j]],
                                   period[j], damping[j])
        prm = self.params[w]
        phi = nav.bank_demand(lat, s[:, model.GAMMA], prm[:, model.PHI_MAX])
        gamma, speed, self.h_dem[w] = nav.tecs(
            s[:, model.Z], self.h_dem[w], self.alt_ref[w], s[:, model.V], self.speed_ref[w],
            self.wing_nav["TECS_CLMB_MAX"][w], self.wing_nav["TECS_SINK_MAX"][w],
            self.wing_nav["TECS_TIME_CONST"][w], prm[:, model.GAMMA_MIN],
            prm[:, model.GAMMA_MAX], prm[:, model.V_MIN], prm[:, model.V_MAX], dt)
        return np.column_stack([gamma, phi, speed])

    def _rotor_cmd(self, r: np.ndarray, dt: float) -> np.ndarray:
        """(k, 4) acceleration demand [m/s^2] and yaw rate [rad/s] of multirotor vehicles r."""
        s = self.state[r]
        target = self.target[r].copy()
        off = np.hypot(*(target[:, :2] - s[:, :2]).T)
        wait = self.sequenced[r] & (off > 1.0)
        target[wait, 2] = self.hold_z[r][wait]
        lim = {k: v[r] for k, v in self.rotor_nav.items()}
        lim["speed_xy"] = self.hover_speed[r]
        fast = np.hypot(self.velocity[r, 0], self.velocity[r, 1]) > lim["speed_xy"] + 0.5
        lim["accel_xy"] = np.where(fast, np.maximum(lim["accel_xy"], lim["trans_decel"]),
                                   lim["accel_xy"])
        lim["speed_up"], lim["speed_dn"] = self.vz_limits[r, 0], self.vz_limits[r, 1]
        a, self.v_des[r], self.integ[r] = nav.position_controller(
            s[:, :3], self.velocity[r], target, self.has_pos[r], self.target_vel[r],
            self.has_vel[r], self.v_des[r], self.integ[r], lim, dt)
        # yaw (WP_YAW_BEHAVIOR's default: face the direction of travel), else hold
        yaw = self.target_yaw[r].copy()
        psi = s[:, model.PSI]
        vff = self.target_vel[r]
        free = np.isnan(yaw)
        moving = free & self.has_vel[r] & (np.hypot(vff[:, 0], vff[:, 1]) > 0.5)
        yaw[moving] = np.arctan2(vff[moving, 0], vff[moving, 1])
        going = free & ~moving & self.has_pos[r] & (off > 2.0)
        d = target[going, :2] - s[going, :2]
        yaw[going] = np.arctan2(d[:, 0], d[:, 1])
        hold = np.isnan(yaw)
        yaw[hold] = psi[hold]
        return np.column_stack([a, nav.yaw_rate(psi, yaw, lim["slew_yaw"])])

    def _advance_routes(self, w: np.ndarray) -> np.ndarray:
        """Waypoint passed within the turn distance or past the finish line
        (`Plane::verify_nav_wp`: WP_RADIUS via `AP_L1_Control::turn_distance`, and
        `Location::past_interval_finish_line`); returns the vehicles that finished."""
        w = w[~self.loiter_on[w] & ~self.finished[w]]
        if not len(w):
            return np.zeros(0, dtype=np.int64)
        leg = self.leg[w]
        p = self.state[w, :2]
        a, b = self.waypoints[w, leg, :2], self.waypoints[w, leg + 1, :2]
        last = leg >= self.n_waypoints[w] - 2
        c = self.waypoints[w, np.minimum(leg + 2, MAX_WAYPOINTS - 1), :2]
        ab, bc = b - a, c - b
        turn = np.degrees(np.abs(np.arctan2(ab[:, 0] * bc[:, 1] - ab[:, 1] * bc[:, 0],
                                            (ab * bc).sum(axis=1))))
        turn = np.where(last, 90.0, turn)
        gs = np.hypot(self.velocity[w, 0], self.velocity[w, 1])
        l1 = nav.l1_distance(gs, self.wing_nav["NAVL1_PERIOD"][w],
                             self.wing_nav["NAVL1_DAMPING"][w])
        accept = nav.turn_distance(self.wing_nav["WP_RADIUS"][w], l1, turn)
        # the route's end counts within :attr:`accept` (the autopilot's arrival radius: a
        # GUIDED target is flown at, and circled once reached; see the module docstring)
        accept = np.where(last, self.accept[w], accept)
        dist = np.hypot(*(b - p).T)
        past = ((p - b) * ab).sum(axis=1) > 0.0
        reached = (dist <= accept) | (past & (np.hypot(*ab.T) > 0))
        nxt = w[reached & ~last]
        self.leg[nxt] += 1
        self.alt_ref[nxt] = self.waypoints[nxt, self.leg[nxt] + 1, 2]
        end = w[reached & last]
        looped = end[self.loop[end]]
        self.leg[looped] = 0
        done = end[~self.loop[end]]
        self.finished[done] = True
        return done

    def _advance_rotor_routes(self, r: np.ndarray) -> np.ndarray:
        """A multirotor on a route reaches a waypoint within WPNAV_RADIUS / Q_WP_RADIUS
        (`AC_WPNav::update_wpnav`, reached_wp_destination) and goes on to the next; returns the
        vehicles that finished."""
        r = r[self.rotor_route[r] & ~self.finished[r]]
        if not len(r):
            return np.zeros(0, dtype=np.int64)
        reached = np.linalg.norm(self.state[r, :3] - self.target[r], axis=1) <= \
            self.rotor_nav["radius"][r]
        r = r[reached]
        last = self.leg[r] >= self.n_waypoints[r] - 2
        nxt = r[~last]
        self.leg[nxt] += 1
        self.target[nxt] = self.waypoints[nxt, self.leg[nxt] + 1]
        self.hover_xy[nxt] = self.target[nxt, :2]
        self.alt_ref[nxt] = self.target[nxt, 2]
        end = r[last]
        looped = end[self.loop[end]]
        self.leg[looped] = 0
        self.target[looped] = self.waypoints[looped, 1]
        done = end[~self.loop[end]]
        self.finished[done] = True
        return done

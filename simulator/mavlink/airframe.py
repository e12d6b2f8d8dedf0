"""Truth physics of every simulated vehicle, struct-of-arrays: the shared kinematic model flown
by the companion's route-following controllers (standing in for ArduPlane's L1/TECS loops).

Each vehicle's autopilot (:mod:`simulator.mavlink.autopilot`) only rewrites its row of the
route arrays (waypoints, loop flag, altitude and speed references); one vectorised step moves
all airborne vehicles, checks them against the terrain, and reports who reached the end of
their route.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion import guidance, model
from companion.avoidance.conflicts import overlap_pairs
from companion.terrain.collision import TerrainCollider

MAX_WAYPOINTS = 64
LOITER_POINTS = 16


@dataclass
class StepEvents:
    """What one physics step produced: vehicles at the end of their route, terrain contacts
    (index, position), and the currently overlapping pairs (ground truth)."""

    route_done: np.ndarray
    terrain_hits: list[tuple[int, np.ndarray]]
    overlaps: set[tuple[int, int]]


class Airframe:
    """N vehicles' truth state and route-following references.

    Attributes (all (N, ...) numpy arrays)
    ----------
    state : (N, 7) model state (ENU [m], compass heading, gamma, phi [rad], speed [m/s])
    params : (N, 8) model parameters (truth)
    flying : (N,) bool, airborne (landed vehicles are not integrated)
    waypoints : (N, W, 3) route [m]; n_waypoints (N,); leg (N,); loop (N,) bool (loiter circles)
    alt_ref, speed_ref : (N,) references [m], [m/s]
    radius : (N,) exclusion radius [m]
    hover : (N,) bool, in VTOL (rotor) flight: holds ``hover_xy`` and climbs or descends to
        ``alt_ref`` vertically, outside the fixed-wing point-mass equations
    hover_xy : (N, 2) the point held in VTOL flight [m]; vz_limits (N, 2) climb and descent
        rates [m/s]; hover_speed (N,) horizontal repositioning speed [m/s]
    """

    def __init__(self, homes: np.ndarray, headings: np.ndarray, params: np.ndarray,
                 radius: np.ndarray, collider: TerrainCollider | None) -> None:
        n = len(homes)
        self.state = model.initial_state(homes, headings, params[:, model.V_MIN])
        self.params = params.copy()
        self.flying = np.zeros(n, dtype=bool)
        self.waypoints = np.repeat(homes[:, None, :], MAX_WAYPOINTS, axis=1)
        self.n_waypoints = np.full(n, 2, dtype=np.int64)
        self.leg = np.zeros(n, dtype=np.int64)
        self.loop = np.zeros(n, dtype=bool)
        self.alt_ref = homes[:, 2].copy()
        self.speed_ref = params[:, model.V_MIN].copy()
        self.radius = radius.astype(float)
        self.accept = np.full(n, 5.0)
        self.collider = collider
        self.gains = guidance.design_gains(params, params[:, model.V_MIN] * 1.3).array
        self.velocity = np.zeros((n, 3))
        self.hover = np.zeros(n, dtype=bool)
        self.hover_xy = homes[:, :2].copy()
        self.vz_limits = np.ones((n, 2))
        self.hover_speed = np.ones(n)
        self.ff_velocity = np.zeros((n, 3))  # velocity target / feed-forward [m/s ENU]
        self.velocity_only = np.zeros(n, dtype=bool)  # a velocity target without a position
        # climbs and descends while it moves (a copter's independent Z controller), else only
        # once over its point (a QuadPlane's VTOL landing: ``QuadPlane::vtol_position_controller``)
        self.climb_anywhere = np.zeros(n, dtype=bool)

    def set_route(self, i: int, points: np.ndarray, altitude: float, speed: float,
                  loop: bool = False) -> None:
        """Vehicle i follows ``points`` (K, 2 or 3) from its first leg (loop: repeat forever);
        from VTOL flight it transitions towards the first point that is not where it is."""
        k = min(len(points), MAX_WAYPOINTS)
        if self.hover[i]:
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
        self.alt_ref[i] = altitude
        self.speed_ref[i] = speed

    def loiter(self, i: int, centre: np.ndarray, radius: float, altitude: float,
               speed: float) -> None:
        """Vehicle i circles ``centre`` (clockwise, like ArduPlane's default) at ``radius``."""
        ang = np.linspace(0.0, 2 * np.pi, LOITER_POINTS + 1)
        # start on the circle point nearest the vehicle, continue clockwise
        here = self.state[i, :2] - centre[:2]
        a0 = np.arctan2(here[0], here[1])
        pts = np.column_stack([centre[0] + radius * np.sin(a0 + ang),
                               centre[1] + radius * np.cos(a0 + ang)])
        self.set_route(i, pts, altitude, speed, loop=True)

    def launch(self, i: int, heading: float | None = None) -> None:
        """Vehicle i leaves the ground at its minimum speed, wings level."""
        self.flying[i] = True
        s = self.state[i]
        s[model.V] = self.params[i, model.V_MIN]
        s[model.GAMMA] = 0.0
        s[model.PHI] = 0.0
        if heading is not None:
            s[model.PSI] = heading

    def hover_at(self, i: int, xy: np.ndarray, altitude: float, climb: float, descent: float,
                 speed: float, climb_anywhere: bool = False) -> None:
        """Vehicle i flies as a multirotor: to ``xy`` (ENU [m]) at up to ``speed`` [m/s], then
        vertically to ``altitude`` at up to ``climb`` / ``descent`` [m/s]."""
        self.hover[i] = True
        self.climb_anywhere[i] = climb_anywhere
        self.hover_xy[i] = np.asarray(xy, float)[:2]
        self.alt_ref[i] = altitude
        self.vz_limits[i] = climb, descent
        self.hover_speed[i] = speed

    def track(self, i: int, position: np.ndarray | None, velocity: np.ndarray | None) -> None:
        """Multirotor target of vehicle i: a position (held), a velocity (flown from where it
        is), or both (the velocity feed-forward along the position target), ENU [m], [m/s]."""
        self.ff_velocity[i] = 0.0 if velocity is None else np.asarray(velocity, float)
        self.velocity_only[i] = position is None and velocity is not None

    def transition(self, i: int, heading: float) -> None:
        """Vehicle i leaves VTOL flight: wing-borne at its minimum speed along ``heading``
        [rad, compass], level, from where it hovers (an instant forward transition)."""
        if not self.hover[i]:
            return
        self.hover[i] = False
        s = self.state[i]
        s[model.V] = self.params[i, model.V_MIN]
        s[model.PSI] = heading
        s[model.GAMMA] = s[model.PHI] = 0.0

    def land(self, i: int, ground: float) -> None:
        """Vehicle i is on the ground (no longer integrated)."""
        self.flying[i] = False
        self.state[i, model.Z] = ground
        self.state[i, model.GAMMA] = 0.0
        self.state[i, model.PHI] = 0.0
        self.velocity[i] = 0.0
        self.hover[i] = False

    def step(self, dt: float) -> StepEvents:
        """Advance every airborne vehicle by ``dt`` [s]."""
        fly = np.flatnonzero(self.flying)
        if not len(fly):
            self.velocity[:] = 0.0
            return StepEvents(np.zeros(0, dtype=np.int64), [], set())
        s = self.state[fly]
        wing = ~self.hover[fly]
        new = s.copy()
        done = np.zeros(len(fly), dtype=bool)
        leg = self.leg[fly]
        velocity = np.zeros((len(fly), 3))
        if wing.any():
            w = fly[wing]
            sw = s[wing]
            refs, leg_w, done_w, _ = guidance.follow_routes(
                sw, model.velocity(sw), self.waypoints[w], self.n_waypoints[w], self.leg[w],
                self.alt_ref[w], self.speed_ref[w], np.zeros(len(w)), self.gains[w],
                self.params[w], self.accept[w])
            new[wing] = model.step(sw, refs, self.params[w], dt)
            velocity[wing] = model.velocity(new[wing])
            leg[wing], done[wing] = leg_w, done_w
        if not wing.all():
            h = fly[~wing]
            vo = h[self.velocity_only[h]]
            self.hover_xy[vo] = self.state[vo, :2]  # a velocity target carries its point along
            self.alt_ref[vo] = self.state[vo, 2]
            new[~wing, :3], velocity[~wing] = hover_step(
                s[~wing, :3], self.velocity[h], self.hover_xy[h], self.alt_ref[h],
                self.vz_limits[h], self.hover_speed[h], dt, self.ff_velocity[h],
                self.climb_anywhere[h])
        hits = []
        if self.collider is not None:
            hit = self.collider.sweep_hits(np.ascontiguousarray(s[:, :3]),
                                           np.ascontiguousarray(new[:, :3]),
                                           self.radius[fly], check=False)
            hits = [(int(fly[j]), new[j, :3].copy()) for j in np.flatnonzero(hit)]
        self.state[fly] = new
        self.velocity[fly] = velocity
        loops = done & self.loop[fly]
        leg[loops] = 0  # loiter circles go round again
        self.leg[fly] = leg
        finished = fly[done & ~self.loop[fly]]
        pairs = overlap_pairs(new[:, :3], self.radius[fly])
        overlaps = {(int(fly[a]), int(fly[b])) for a, b in pairs}
        return StepEvents(finished, hits, overlaps)


#: Time constant of a hovering vehicle's velocity response [s], and the position and altitude
#: error giving the full horizontal / vertical rate (a proportional hold below that) [m].
HOVER_TAU_S = 0.5
HOVER_POS_GAIN_M = 5.0
HOVER_ALT_GAIN_M = 2.0


def hover_step(p: np.ndarray, v: np.ndarray, xy: np.ndarray, alt: np.ndarray,
               vz_limits: np.ndarray, speed: np.ndarray, dt: float,
               feed_forward: np.ndarray | None = None, climb_anywhere: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """Multirotor flight of n vehicles for ``dt`` [s]: horizontal position hold on ``xy``,
    then vertical moves to ``alt``; velocity follows its command with a first-order lag.

    p (n, 3) positions [m]; v (n, 3) velocities [m/s]; xy (n, 2) held points [m]; alt (n,)
    target altitudes [m]; vz_limits (n, 2) climb and descent rates [m/s]; speed (n,)
    horizontal speed limit [m/s]. Returns the new positions and velocities. The vertical move
    waits until the vehicle is within 1 m of its point (climb/land straight up and down).
    """
    err = xy - p[:, :2]
    dist = np.linalg.norm(err, axis=1)
    scale = np.minimum(1.0, dist / HOVER_POS_GAIN_M) * speed / np.maximum(dist, 1e-9)
    cmd = np.zeros_like(v)
    cmd[:, :2] = err * scale[:, None]
    there = dist < 1.0
    if climb_anywhere is not None:
        there = there | climb_anywhere
    dz = alt - p[:, 2]
    rate = np.where(dz > 0, vz_limits[:, 0], vz_limits[:, 1])
    cmd[:, 2] = np.where(there, np.clip(dz / HOVER_ALT_GAIN_M, -1.0, 1.0) * rate, 0.0)
    if feed_forward is not None:
        moving = np.abs(feed_forward).max(axis=1) > 0
        cmd[moving] = feed_forward[moving] + np.where(
            there[moving, None], cmd[moving], 0.5 * cmd[moving])
    a = 1.0 - np.exp(-dt / HOVER_TAU_S)
    v_new = v + a * (cmd - v)
    return p + 0.5 * (v + v_new) * dt, v_new

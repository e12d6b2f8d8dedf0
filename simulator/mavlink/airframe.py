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

    def set_route(self, i: int, points: np.ndarray, altitude: float, speed: float,
                  loop: bool = False) -> None:
        """Vehicle i follows ``points`` (K, 2 or 3) from its first leg (loop: repeat forever)."""
        k = min(len(points), MAX_WAYPOINTS)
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

    def land(self, i: int, ground: float) -> None:
        """Vehicle i is on the ground (no longer integrated)."""
        self.flying[i] = False
        self.state[i, model.Z] = ground
        self.state[i, model.GAMMA] = 0.0
        self.state[i, model.PHI] = 0.0
        self.velocity[i] = 0.0

    def step(self, dt: float) -> StepEvents:
        """Advance every airborne vehicle by ``dt`` [s]."""
        fly = np.flatnonzero(self.flying)
        if not len(fly):
            self.velocity[:] = 0.0
            return StepEvents(np.zeros(0, dtype=np.int64), [], set())
        s = self.state[fly]
        vel = model.velocity(s)
        refs, leg, done, _ = guidance.follow_routes(
            s, vel, self.waypoints[fly], self.n_waypoints[fly], self.leg[fly],
            self.alt_ref[fly], self.speed_ref[fly], np.zeros(len(fly)), self.gains[fly],
            self.params[fly], self.accept[fly])
        new = model.step(s, refs, self.params[fly], dt)
        hits = []
        if self.collider is not None:
            hit = self.collider.sweep_hits(np.ascontiguousarray(s[:, :3]),
                                           np.ascontiguousarray(new[:, :3]),
                                           self.radius[fly], check=False)
            hits = [(int(fly[j]), new[j, :3].copy()) for j in np.flatnonzero(hit)]
        self.state[fly] = new
        self.velocity[fly] = model.velocity(new)
        loops = done & self.loop[fly]
        leg[loops] = 0  # loiter circles go round again
        self.leg[fly] = leg
        finished = fly[done & ~self.loop[fly]]
        pairs = overlap_pairs(new[:, :3], self.radius[fly])
        overlaps = {(int(fly[a]), int(fly[b])) for a, b in pairs}
        return StepEvents(finished, hits, overlaps)

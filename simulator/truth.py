"""The simulated world's vehicles: :class:`FleetTruth`, the one integrator of vehicle motion in
the simulator (the in-process fleet :mod:`simulator.fleet` and the MAVLink airframe
:mod:`simulator.mavlink.airframe` both step it), and the in-process fleet's disturbances (wind,
gusts, mismatch, sensor noise) the autonomy's model does not know.

Kept outside :mod:`companion.model` on purpose, so the autonomy is tested against a world that
is not its own model. All randomness comes from seeded generators.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from companion import checks, model
from companion.avoidance.conflicts import overlap_pairs
from companion.model import G
from companion.terrain.collision import TerrainCollider


@dataclass(frozen=True)
class TruthConfig:
    """Disturbances of the simulated world.

    Attributes
    ----------
    wind_enu_mps : tuple of 3 float
        Steady wind (velocity of the air mass) in ENU [m/s].
    gust_std_mps : float
        Standard deviation of the gust velocity per axis [m/s] (first-order Gauss-Markov).
    gust_tau_s : float
        Correlation time of the gusts [s].
    position_noise_m : float
        Standard deviation of the position the autonomy observes, per axis [m].
    tau_mismatch : float
        Relative standard deviation of each vehicle's true time constants vs its class values.
    """

    wind_enu_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_mps: float = 0.0
    gust_tau_s: float = 5.0
    position_noise_m: float = 0.0
    tau_mismatch: float = 0.0

    def __post_init__(self) -> None:
        checks.check(len(self.wind_enu_mps) == 3, "truth.wind_enu_mps", "expected 3 numbers")
        for value in self.wind_enu_mps:
            checks.number("truth.wind_enu_mps", value)
        for name in ("gust_std_mps", "position_noise_m"):
            checks.non_negative(f"truth.{name}", getattr(self, name))
        checks.positive("truth.gust_tau_s", self.gust_tau_s)
        # below 0.5: the true time constants stay positive
        checks.in_range("truth.tau_mismatch", self.tau_mismatch, 0, 0.5, open_hi=True)


@dataclass
class Disturbances:
    """Per-vehicle disturbance state for a fleet of N (mutable: advanced by the sim loop)."""

    config: TruthConfig
    rng: np.random.Generator
    tau_factor: np.ndarray  # (N, 3) true/nominal time-constant ratio [-]
    gust: np.ndarray = field(default=None)  # (N, 3) gust velocity [m/s]

    @classmethod
    def create(cls, config: TruthConfig, n: int, rng: np.random.Generator) -> Disturbances:
        """Draw each vehicle's parameter mismatch and initial gust."""
        factor = np.clip(1.0 + config.tau_mismatch * rng.standard_normal((n, 3)), 0.5, 1.5)
        gust = config.gust_std_mps * rng.standard_normal((n, 3))
        return cls(config, rng, factor, gust)

    def wind(self, dt: float) -> np.ndarray:
        """Advance the gusts by ``dt`` [s]; (N, 3) total wind velocity over the step [m/s]."""
        c = self.config
        if c.gust_std_mps > 0:
            a = np.exp(-dt / c.gust_tau_s)  # exact discretisation of the Gauss-Markov process
            self.gust = a * self.gust + c.gust_std_mps * np.sqrt(1 - a * a) * \
                self.rng.standard_normal(self.gust.shape)
        return np.asarray(c.wind_enu_mps) + self.gust

    def observe_velocity(self, velocity: np.ndarray) -> np.ndarray:
        """Ground velocity as the autonomy's sensors report it, (N, 3) [m/s].

        Noise is the position noise over a 1 s GNSS velocity averaging window (our choice).
        """
        if self.config.position_noise_m == 0:
            return velocity
        return velocity + self.config.position_noise_m * self.rng.standard_normal(
            velocity.shape)

    def observe(self, positions: np.ndarray) -> np.ndarray:
        """Positions as the autonomy's sensors report them, (N, 3) [m]."""
        if self.config.position_noise_m == 0:
            return positions
        return positions + self.config.position_noise_m * self.rng.standard_normal(
            positions.shape)


#: Radius of the clear ball a vehicle's terrain contacts are skipped in [m]: a nearest-
#: triangle query costs about three swept spheres, so at 1 m per step one that finds 15 m
#: clear pays for itself several times over.
CLEAR_BALL_M = 30.0

#: Multirotor truth: tilt (acceleration) time constant [s] and linear drag against the air
#: [1/s] (our choices: a small quadrotor reaches its commanded tilt in about 0.2 s; at 10 m/s
#: through still air the drag needs 1.5 m/s^2, some 9 deg of tilt).
ROTOR_TAU_S = 0.2
ROTOR_DRAG = 0.15


@dataclass
class TruthStep:
    """What one truth step did to the vehicles ``idx`` (as passed: an index array or a slice):
    where they were (k, 3) [m],
    which touched the terrain (k,) bool, and the overlapping pairs among them (global
    indices, ground-truth losses of separation)."""

    idx: np.ndarray
    before: np.ndarray
    hit: np.ndarray
    overlaps: set[tuple[int, int]]


#: Sink rate [m/s] beyond which reaching the ground (``FleetTruth.ground``) is a contact
#: rather than a vehicle resting on it (a landing touches down through its autopilot first).
GROUND_SINK_MPS = 1.0


class FleetTruth:
    """True state of N vehicles, struct-of-arrays, and the one step that moves them.

    Attributes
    ----------
    state : (N, 7) model state (ENU [m], compass heading, gamma, phi [rad], speed [m/s]);
        for a vehicle in multirotor flight: yaw in PSI, roll/pitch from its tilt in PHI/GAMMA,
        horizontal ground speed in V
    velocity : (N, 3) ground velocity after the last step, ENU [m/s]
    nominal : (N, 8) the parameters the vehicle is told (shared, not copied: a PARAM_SET that
        rewrites a row acts at the next step)
    scale : (N, 8) true/nominal ratio of each parameter (1 = no mismatch)
    rotor : (N,) bool, in multirotor flight; rotor_accel (N, 3) its achieved acceleration
        [m/s^2]; rotor_tau (N,) its true tilt time constant [s]
    radius : (N,) exclusion radius [m]; collider: the terrain (None: no terrain)
    """

    def __init__(self, state: np.ndarray, nominal: np.ndarray, radius: np.ndarray,
                 collider: TerrainCollider | None, tau_factor: np.ndarray | None = None,
                 limit_factor: np.ndarray | None = None,
                 rotor_factor: np.ndarray | None = None) -> None:
        n = len(state)
        self.state = state
        self.nominal = nominal
        self.scale = np.ones((n, 8))
        if tau_factor is not None:
            self.scale[:, :3] = np.asarray(tau_factor, float).reshape(n, -1)
        if limit_factor is not None:
            for col in (model.PHI_MAX, model.GAMMA_MIN, model.GAMMA_MAX):
                self.scale[:, col] = limit_factor
        # references need clamping again only where the true limits are below the told ones
        self.limits_differ = bool((self.scale[:, model.V_MIN:] != 1).any())
        self.true = self.nominal * self.scale  # (N, 8) true parameters, see refresh_params
        self.velocity = model.velocity(state) if n else np.zeros((0, 3))
        self.rotor = np.zeros(n, dtype=bool)
        self.rotor_accel = np.zeros((n, 3))
        self.rotor_tau = ROTOR_TAU_S * (np.ones(n) if rotor_factor is None else rotor_factor)
        self.radius = np.asarray(radius, float)
        self.collider = collider
        # the ground nothing flies below: the terrain's lowest point, or the z = 0 datum it
        # stands on (and with no terrain at all); a centre below it is in the ground
        self.ground = 0.0 if collider is None else min(0.0, float(collider.bvh.tris[..., 2].min()))
        # clear balls (see _terrain_contacts): centre (N, 3) [m] and how far from it the
        # centre may go without touching the terrain [m] (0: none yet)
        self.anchor = np.zeros((n, 3))
        self.reach = np.zeros(n)

    def true_params(self, idx) -> np.ndarray:
        """(k, 8) true parameters of vehicles ``idx`` (an index array or a slice)."""
        return self.true[idx]

    def refresh_params(self) -> None:
        """Re-derive the true parameters after :attr:`nominal` was rewritten (PARAM_SET)."""
        np.multiply(self.nominal, self.scale, out=self.true)

    def step(self, idx, dt: float, wing_refs: np.ndarray | None, rotor_cmd: np.ndarray | None,
             wind: np.ndarray) -> TruthStep:
        """Move vehicles ``idx`` (k,) by ``dt`` [s] through air moving at ``wind`` (k, 3) [m/s].

        wing_refs (k_w, 3): references (gamma [rad], phi [rad], v [m/s]) of the fixed-wing
        rows of idx in order, integrated by :func:`companion.model.step` with the true
        parameters (clamped to the true limits), then drifted with the air mass.
        rotor_cmd (k_r, 4): acceleration demand ENU [m/s^2] and yaw rate [rad/s] of the
        multirotor rows: the achieved acceleration follows the demand with the true tilt lag,
        linear drag acts on the velocity relative to the air.
        """
        s = self.state[idx]
        before = s[:, :3].copy()
        rotor = self.rotor[idx]
        if not rotor.any():
            tp = self.true_params(idx)
            refs = model.clamp_refs(wing_refs, tp) if self.limits_differ else wing_refs
            new = model.step(s, refs, tp, dt)
            new[:, :3] += wind * dt  # the air mass drifts the vehicle
            vel = model.velocity(new) + wind
        else:
            new = s.copy()
            vel = np.empty((len(s), 3))
            ids = np.arange(self.state.shape[0])[idx]
            w = ~rotor
            if w.any():
                tp = self.true_params(ids[w])
                refs = model.clamp_refs(wing_refs, tp) if self.limits_differ else wing_refs
                nw = model.step(s[w], refs, tp, dt)
                nw[:, :3] += wind[w] * dt
                new[w] = nw
                vel[w] = model.velocity(nw) + wind[w]
            r = ids[rotor]
            new[rotor], vel[rotor] = self._rotor_step(r, s[rotor], rotor_cmd, wind[rotor], dt)
        hit = self._terrain_contacts(idx, before, new[:, :3])
        # nothing goes into the ground: a vehicle driven into it at more than GROUND_SINK_MPS
        # has hit it; one that only brushes it (a take-off roll's first steps) stays on it
        below = new[:, 2] < self.ground
        if below.any():
            hit |= below & ((before[:, 2] - new[:, 2]) > GROUND_SINK_MPS * dt)
            new[below, 2] = self.ground
        self.state[idx] = new
        self.velocity[idx] = vel
        pairs = overlap_pairs(new[:, :3], self.radius[idx])
        if not len(pairs):
            return TruthStep(idx, before, hit, set())
        ids = np.arange(self.state.shape[0])[idx]
        return TruthStep(idx, before, hit, {(int(ids[a]), int(ids[b])) for a, b in pairs})

    def _terrain_contacts(self, idx, before: np.ndarray, after: np.ndarray) -> np.ndarray:
        """(k,) bool: the sphere of vehicles ``idx`` swept from ``before`` to ``after`` (k, 3)
        [m] touches the terrain; exact, and only the moves that leave the vehicle's clear
        ball are swept (:meth:`TerrainCollider.sweep_hits_balled`)."""
        if self.collider is None:
            return np.zeros(len(before), dtype=bool)
        anchor, reach = self.anchor[idx], self.reach[idx]  # gathered: written back below
        hit = self.collider.sweep_hits_balled(
            np.ascontiguousarray(before), np.ascontiguousarray(after),
            np.ascontiguousarray(self.radius[idx]), anchor, reach, CLEAR_BALL_M)
        self.anchor[idx], self.reach[idx] = anchor, reach
        return hit

    def _rotor_step(self, r, s, cmd, wind, dt):
        """Multirotor point mass: tilt lag, drag, semi-implicit integration."""
        a = self.rotor_accel[r]
        a += (1.0 - np.exp(-dt / self.rotor_tau[r]))[:, None] * (cmd[:, :3] - a)
        self.rotor_accel[r] = a
        v = self.velocity[r]
        v_new = (v + (a + ROTOR_DRAG * wind) * dt) / (1.0 + ROTOR_DRAG * dt)
        out = s.copy()
        out[:, :3] = s[:, :3] + 0.5 * (v + v_new) * dt
        psi = s[:, model.PSI] + cmd[:, 3] * dt
        out[:, model.PSI] = (psi + np.pi) % (2.0 * np.pi) - np.pi
        # attitude from the thrust direction (the achieved acceleration is the thrust's
        # horizontal part; drag acts besides): forward pitches the nose down, right rolls right
        thrust = a
        fwd = thrust[:, 0] * np.sin(psi) + thrust[:, 1] * np.cos(psi)
        right = thrust[:, 0] * np.cos(psi) - thrust[:, 1] * np.sin(psi)
        out[:, model.GAMMA] = -np.arctan2(fwd, G)
        out[:, model.PHI] = np.arctan2(right, G)
        out[:, model.V] = np.maximum(np.hypot(v_new[:, 0], v_new[:, 1]), 1e-3)
        return out, v_new

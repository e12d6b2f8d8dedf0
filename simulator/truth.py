"""Truth-only effects the autonomy's model does not know: wind, gusts, mismatch, sensor noise.

Kept outside :mod:`companion.model` on purpose, so the autonomy is tested against a world that
is not its own model. All randomness comes from one seeded generator.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from companion.errors import UserError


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
        if len(self.wind_enu_mps) != 3 or not np.isfinite(self.wind_enu_mps).all():
            raise UserError("truth.wind_enu_mps: expected 3 finite numbers")
        for name in ("gust_std_mps", "position_noise_m", "tau_mismatch"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise UserError(f"truth.{name}: must be a finite value >= 0, got {value}")
        if not self.gust_tau_s > 0:
            raise UserError(f"truth.gust_tau_s: must be > 0, got {self.gust_tau_s}")
        if self.tau_mismatch >= 0.5:
            raise UserError("truth.tau_mismatch: must be < 0.5 (time constants stay positive)")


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

"""Campaign configuration: what is sampled, from which ranges, and how it is flown.

Every sampling range is here, documented; the configuration's hash identifies a campaign in
its database so runs of different configurations are never mixed by accident.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field

from companion import checks
from companion.avoidance.config import MANOEUVRE_KINDS
from companion.mission import MAX_ALTITUDE_M

PAPER_BANDS = ((50.0, 60.0), (100.0, 110.0), (150.0, 160.0))
MODES = ("paper", "improved")


@dataclass(frozen=True)
class CampaignConfig:
    """A Monte Carlo campaign.

    Attributes
    ----------
    bands : tuple of (lo, hi)
        Mission-altitude bands [m]; each UAV's altitude is uniform in its simulation's band.
    sims : int
        Simulations per band (and per mode).
    uavs : int
        UAVs per simulation (the paper: 100).
    seed : int
        Campaign seed; simulation i of band b gets its own seed derived from (seed, b, i), so
        results do not depend on how many workers run them.
    modes : tuple of "paper" / "improved"
        paper = the paper's planner (shortest Voronoi path) with fixed-priority decoupled
        resolution; improved = turn-aware planner with priority reordering. Both modes fly the
        same sampled missions.
    vehicle_class : str
        Class of every UAV (``companion/data/vehicles.yaml``).
    speed_mps : (lo, hi)
        Cruise airspeed, uniform [m/s].
    radius_m : (lo, hi)
        Exclusion radius ("physical size"), uniform [m].
    departure_s : (lo, hi)
        Departure time, uniform [s]: all UAVs in the air together so the fleet is congested.
    min_separation_m : float
        Minimum straight distance between a UAV's start and goal [m] (default 0, as the
        paper: only routes shorter than cruise speed x t_hor are discarded).
    alternatives : int
        Candidate routes an attempt may try before it fails (the paper: "every possible
        alternative"; each is searched only when needed, so a large limit costs nothing
        until it is used; how often a failure reached it is reported).
    manoeuvres : tuple of str
        Avoidance manoeuvres allowed (the paper: vertical only).
    horizon_s : float
        Prediction horizon t_hor [s]; routes shorter than cruise speed x t_hor are discarded
        (and counted as attempts, as the paper does).
    altitude_step_m, radius_step_m : float
        Planner map quanta (maps are shared by all UAVs in a bin; conservative rounding).
    max_draws : int
        Missions a UAV slot may draw before the simulation gives up on that slot.
    phi_max_deg : float or None
        Bank limit of every UAV [deg], overriding its class's (None: the class's). The paper
        gives no vehicle parameters; with ``speed_mps`` it sets the turn radius
        R = v^2 / (g tan phi_max) that decides how often a route through the streets collides
        (``skylane montecarlo --sensitivity``).
    """

    bands: tuple[tuple[float, float], ...] = PAPER_BANDS
    sims: int = 20
    uavs: int = 100
    seed: int = 0
    modes: tuple[str, ...] = ("improved",)
    vehicle_class: str = "multirotor-delivery"
    speed_mps: tuple[float, float] = (8.0, 12.0)
    radius_m: tuple[float, float] = (1.0, 3.0)
    departure_s: tuple[float, float] = (0.0, 60.0)
    min_separation_m: float = 0.0
    alternatives: int = 20
    manoeuvres: tuple[str, ...] = ("vertical",)
    horizon_s: float = 20.0
    altitude_step_m: float = 2.5
    radius_step_m: float = 1.0
    max_draws: int = 50
    phi_max_deg: float | None = None
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        checks.check(bool(self.bands), "band", "at least one altitude band is needed")
        for lo, hi in self.bands:
            checks.check(math.isfinite(lo) and math.isfinite(hi) and 0 <= lo < hi, "band",
                         f"{lo:g}-{hi:g} is empty or negative (need 0 <= LO < HI)")
            checks.check(hi <= MAX_ALTITUDE_M, "band",
                         f"{lo:g}-{hi:g} reaches above {MAX_ALTITUDE_M:g} m")
        checks.seed("seed", self.seed)
        for name in ("sims", "uavs", "max_draws", "alternatives"):
            checks.integer(name, getattr(self, name), 1)
        checks.check(self.sims <= 100_000, "sims", f"at most 100000 simulations per band and "
                                                   f"mode (the paper ran 1000), got {self.sims}")
        checks.check(self.uavs <= 1000, "uavs",
                     f"{self.uavs} UAVs do not fit one simulation (max 1000)")
        checks.some_of("mode", self.modes, MODES)
        for name, positive in (("speed_mps", True), ("radius_m", True), ("departure_s", False)):
            lo, hi = getattr(self, name)
            ok = math.isfinite(lo) and math.isfinite(hi) and lo <= hi and \
                (lo > 0 or (lo == 0 and not positive))
            checks.check(ok, f"campaign.{name}", f"need 0 {'<' if positive else '<='} lo <= hi, "
                                                 f"got {lo:g} {hi:g}")
        checks.in_range("min_separation", self.min_separation_m, 0, 1e5, "m")
        if self.phi_max_deg is not None:
            checks.in_range("phi_max", self.phi_max_deg, 5.0, 80.0, "deg")
        checks.some_of("manoeuvres", self.manoeuvres, MANOEUVRE_KINDS)

    @property
    def variant(self) -> str:
        """Label of a vehicle-parameter variant ("" when the class's own bank limit is
        flown): it prefixes the simulation ids, so variants share a database."""
        if self.phi_max_deg is None:
            return ""
        lo, hi = self.speed_mps
        return f"phi{self.phi_max_deg:g}-v{lo:g}" + ("" if hi == lo else f"-{hi:g}")

    def key(self) -> str:
        """Hash of everything that shapes results (not ``sims``: a campaign may be extended;
        not ``modes``: modes are rows of their own)."""
        d = asdict(self)
        d.pop("sims")
        d.pop("modes")
        if d["phi_max_deg"] is None:  # the keys of campaigns stored before the field existed
            d.pop("phi_max_deg")
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]

    def as_json(self) -> str:
        """The configuration as JSON (stored in the database)."""
        return json.dumps(asdict(self), sort_keys=True)


@dataclass(frozen=True)
class SimTask:
    """One simulation to run: band index, simulation index, mode, and the campaign."""

    band: int
    index: int
    mode: str
    config: CampaignConfig
    terrain: str | None
    snapshot: bool = False

    @property
    def sim_id(self) -> str:
        """Stable identifier (unique within a campaign)."""
        lo, hi = self.config.bands[self.band]
        variant = self.config.variant
        return ("" if not variant else variant + "/") + \
            f"{lo:g}-{hi:g}/{self.mode}/{self.index:05d}"

    def seed_sequence(self):
        """numpy SeedSequence of this simulation (independent of workers and of the mode)."""
        import numpy as np

        lo, hi = self.config.bands[self.band]
        return np.random.SeedSequence([self.config.seed, int(lo * 10), int(hi * 10),
                                       self.index])

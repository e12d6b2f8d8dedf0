"""ArduPilot SITL's disturbances, with SITL's parameter names: wind and turbulence (SIM_WIND_*),
the GPS receiver (SIM_GPS1_*) and each vehicle's parameter mismatch from a seed.

Pure functions and small struct-of-arrays models over N vehicles (ENU, metres, seconds). The
simulator's I/O shell reads the per-vehicle values from each vehicle's parameter table (so a
PARAM_SET of SIM_WIND_SPD acts as on SITL); :class:`Environment` is the fleet-level config
the command line builds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion import checks
from companion.errors import FieldError

#: SITL parameters and their defaults (`libraries/SITL/SITL.cpp` var_info / var_info2,
#: `libraries/SITL/SIM_GPS.cpp` GPSParms). Vector parameters appear as _X/_Y/_Z, as on the wire.
SIM_DEFAULTS = {
    "SIM_WIND_SPD": 0.0,  # steady wind [m/s]
    "SIM_WIND_DIR": 180.0,  # direction the wind comes FROM [deg, true]
    "SIM_WIND_TURB": 0.0,  # turbulence [m/s]
    "SIM_WIND_DIR_Z": 0.0,  # vertical angle [deg], 90 = pure updraft
    "SIM_WIND_T": 0.0,  # height profile: 0 square root below T_ALT, 1 none, 2 linear
    "SIM_WIND_T_ALT": 60.0,  # height of full wind [m]
    "SIM_WIND_T_COEF": 0.01,  # linear profile: change per metre above T_ALT [1/s]
    "SIM_GPS1_LAG_MS": 100.0,  # latency [ms]
    "SIM_GPS1_HZ": 5.0,  # update rate [Hz]
    "SIM_GPS1_NOISE": 0.0,  # amplitude of the slow altitude sine [m]
    "SIM_GPS1_GLTCH_X": 0.0,  # glitch: latitude offset [deg]
    "SIM_GPS1_GLTCH_Y": 0.0,  # longitude offset [deg]
    "SIM_GPS1_GLTCH_Z": 0.0,  # altitude offset [m]
    "SIM_GPS1_VERR_X": 0.0,  # velocity error amplitude north [m/s]
    "SIM_GPS1_VERR_Y": 0.0,  # east
    "SIM_GPS1_VERR_Z": 0.0,  # down
}
#: Bounds accepted by PARAM_SET (ours: SITL's tables give none).
SIM_BOUNDS = {
    "SIM_WIND_SPD": (0.0, 50.0), "SIM_WIND_DIR": (-360.0, 360.0), "SIM_WIND_TURB": (0.0, 20.0),
    "SIM_WIND_DIR_Z": (-90.0, 90.0), "SIM_WIND_T": (0.0, 2.0), "SIM_WIND_T_ALT": (1.0, 1000.0),
    "SIM_WIND_T_COEF": (-1.0, 1.0), "SIM_GPS1_LAG_MS": (0.0, 1000.0), "SIM_GPS1_HZ": (1.0, 20.0),
    "SIM_GPS1_NOISE": (0.0, 100.0), "SIM_GPS1_GLTCH_X": (-1.0, 1.0),
    "SIM_GPS1_GLTCH_Y": (-1.0, 1.0), "SIM_GPS1_GLTCH_Z": (-1000.0, 1000.0),
    "SIM_GPS1_VERR_X": (0.0, 20.0), "SIM_GPS1_VERR_Y": (0.0, 20.0), "SIM_GPS1_VERR_Z": (0.0, 20.0),
}
M_PER_DEG_LAT = 111319.5  # one degree of latitude [m] (the glitch is given in degrees)


@dataclass(frozen=True)
class Environment:
    """Fleet-level disturbances of the MAVLink simulator (SITL's names, SITL's units).

    ``wind_*`` / ``gps_*`` are the SIM_WIND_* / SIM_GPS1_* parameters every vehicle starts
    with; ``mismatch`` is the relative standard deviation of each vehicle's true time constants
    (and, at a quarter of it, its true roll/pitch limits, only ever smaller) against the class
    values its parameter table reports; ``seed`` draws the mismatch and the noise.
    """

    wind_spd: float = 0.0
    wind_dir: float = 180.0
    wind_turb: float = 0.0
    wind_dir_z: float = 0.0
    wind_t: int = 0
    wind_t_alt: float = 60.0
    wind_t_coef: float = 0.01
    gps_lag_ms: float = 100.0
    gps_hz: float = 5.0
    gps_noise: float = 0.0
    gps_glitch: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gps_verr: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mismatch: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name, value in self.sim_params().items():  # the SIM_* name: printed as it is
            checks.in_range(name, value, *SIM_BOUNDS[name])
        checks.in_range("mismatch", self.mismatch, 0, 0.5, open_hi=True)
        checks.seed("seed", self.seed)

    def sim_params(self) -> dict[str, float]:
        """The SIM_* parameter values of this environment."""
        gx, gy, gz = self.gps_glitch
        vx, vy, vz = self.gps_verr
        return {"SIM_WIND_SPD": float(self.wind_spd), "SIM_WIND_DIR": float(self.wind_dir),
                "SIM_WIND_TURB": float(self.wind_turb), "SIM_WIND_DIR_Z": float(self.wind_dir_z),
                "SIM_WIND_T": float(self.wind_t), "SIM_WIND_T_ALT": float(self.wind_t_alt),
                "SIM_WIND_T_COEF": float(self.wind_t_coef),
                "SIM_GPS1_LAG_MS": float(self.gps_lag_ms), "SIM_GPS1_HZ": float(self.gps_hz),
                "SIM_GPS1_NOISE": float(self.gps_noise), "SIM_GPS1_GLTCH_X": float(gx),
                "SIM_GPS1_GLTCH_Y": float(gy), "SIM_GPS1_GLTCH_Z": float(gz),
                "SIM_GPS1_VERR_X": float(vx), "SIM_GPS1_VERR_Y": float(vy),
                "SIM_GPS1_VERR_Z": float(vz)}


#: ``skylane sitl``'s default world: a moderate steady wind from the south-west with light
#: turbulence, and 10 % parameter mismatch (switch off with ``--no-disturbances``).
SITL_DEFAULT = Environment(wind_spd=3.0, wind_dir=225.0, wind_turb=0.5, mismatch=0.1)


def draw_mismatch(n: int, relative: float, rng: np.random.Generator
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each vehicle's true/nominal ratios, drawn in a fixed order from ``rng``.

    Returns tau (N, 3) for tau_gamma, tau_phi, tau_v; limits (N,) for roll and pitch limits
    (<= 1: the airframe achieves at most what its table says); rotor (N,) for the multirotor's
    tilt time constant. All are 1 when ``relative`` is 0 (the draws are made all the same, so
    a vehicle's noise does not depend on whether mismatch is on).
    """
    z = rng.standard_normal((n, 5))
    tau = np.clip(1.0 + relative * z[:, :3], 0.5, 1.5)
    limits = np.clip(1.0 - 0.25 * relative * np.abs(z[:, 3]), 0.8, 1.0)
    rotor = np.clip(1.0 + relative * z[:, 4], 0.5, 1.5)
    return tau, limits, rotor


def wind_enu(speed: np.ndarray, direction_deg: np.ndarray, dir_z_deg: np.ndarray,
             profile: np.ndarray, full_alt: np.ndarray, coef: np.ndarray,
             height: np.ndarray) -> np.ndarray:
    """Steady wind (velocity of the air mass) in ENU [m/s], (N, 3), at ``height`` above home [m].

    Height profile as `SITL_State_common.cpp` (`sim_update`, SIM_WIND_T): 0 = speed times
    sqrt(height / T_ALT) below T_ALT, 1 = none, 2 = speed + (height - T_ALT) * T_COEF; never
    negative. Direction as `SIM_Aircraft.cpp` `Aircraft::update_wind`: the NED vector
    speed (cos dir cos dz, sin dir cos dz, sin dz) is negated ("the AHRS wants wind with the
    opposite sense"), so SIM_WIND_DIR is where the wind comes FROM and dz = 90 blows upward.
    """
    s = np.asarray(speed, float).copy()
    low = (profile == 0) & (height < full_alt)
    s[low] *= np.sqrt(np.maximum(height[low] / full_alt[low], 0.0))
    lin = profile == 2
    s[lin] += (height[lin] - full_alt[lin]) * coef[lin]
    s = np.maximum(s, 0.0)
    d, dz = np.radians(direction_deg), np.radians(dir_z_deg)
    out = np.empty((len(s), 3))
    out[:, 0] = -s * np.sin(d) * np.cos(dz)  # east
    out[:, 1] = -s * np.cos(d) * np.cos(dz)  # north
    out[:, 2] = s * np.sin(dz)  # up (NED down = -speed sin dz)
    return out


class Turbulence:
    """SITL turbulence (`SIM_Aircraft.cpp` `Aircraft::update_wind`): horizontal and vertical
    speeds low-passed with coefficient 0.98 per physics step from Gaussian draws x 10 x
    SIM_WIND_TURB, at an azimuth re-drawn every step; airborne vehicles only (on the ground it
    is reset). State (N,) arrays [m/s]."""

    IIR = 0.98

    def __init__(self, n: int, rng: np.random.Generator) -> None:
        self.rng = rng
        self.horizontal = np.zeros(n)
        self.vertical = np.zeros(n)

    def step(self, turb: np.ndarray, airborne: np.ndarray) -> np.ndarray:
        """Advance one physics step; (N, 3) turbulent air velocity, ENU [m/s]."""
        n = len(turb)
        out = np.zeros((n, 3))
        on = airborne & (turb > 0)
        self.horizontal[~on] = 0.0
        self.vertical[~on] = 0.0
        if not on.any():
            return out
        k = int(on.sum())
        g = self.rng.standard_normal((k, 2))
        amp = 10.0 * turb[on] * (1.0 - self.IIR)
        self.horizontal[on] = self.IIR * self.horizontal[on] + amp * g[:, 0]
        self.vertical[on] = self.IIR * self.vertical[on] + amp * g[:, 1]
        az = self.rng.uniform(0.0, 2.0 * np.pi, k)
        # NED (cos az h, sin az h, v), negated like the steady wind
        out[on, 0] = -np.sin(az) * self.horizontal[on]
        out[on, 1] = -np.cos(az) * self.horizontal[on]
        out[on, 2] = self.vertical[on]
        return out


class Gps:
    """The GPS receiver of N vehicles (`libraries/SITL/SIM_GPS.cpp` `GPS::update`): a fix every
    1/SIM_GPS1_HZ of the truth SIM_GPS1_LAG_MS ago (interpolated history), altitude plus
    SIM_GPS1_NOISE x sin(0.0005 t_ms) (SITL's noise is that slow sine, not white noise) plus the
    SIM_GPS1_GLTCH offsets, velocity plus SIM_GPS1_VERR x uniform(-1, 1) per axis.

    What the vehicle reports as its position (GLOBAL_POSITION_INT, LOCAL_POSITION_NED) is
    :meth:`estimate`: the last fix carried forward over its age with its velocity — the EKF's
    output predictor does that with the IMU; our stand-in uses the fix velocity. GPS_RAW_INT
    reports the fix itself (:attr:`fix_pos`, :attr:`fix_vel`).
    """

    HISTORY_S = 1.1  # longest lag kept [s] (SIM_GPS1_LAG_MS is bounded to 1000 ms)

    def __init__(self, positions: np.ndarray, rng: np.random.Generator, dt: float) -> None:
        n = len(positions)
        self.rng = rng
        self.dt = dt
        h = math.ceil(self.HISTORY_S / dt) + 2
        self.hist_pos = np.repeat(positions[None], h, axis=0)  # (H, N, 3) ring buffer [m]
        self.hist_vel = np.zeros((h, n, 3))
        self.head = 0  # slot of the newest sample
        self.t = 0.0  # time of the newest sample [s]
        self.fix_pos = positions.astype(float).copy()  # (N, 3) [m]
        self.fix_vel = np.zeros((n, 3))  # (N, 3) [m/s]
        self.fix_time = np.zeros(n)  # when each fix was produced [s]
        self.fix_valid_time = np.zeros(n)  # the truth time each fix describes [s]
        self.next_fix = np.zeros(n)

    def record(self, t: float, positions: np.ndarray, velocities: np.ndarray,
               params: dict[str, np.ndarray], m_per_deg_lon: float) -> None:
        """Store the truth at time ``t`` and produce the fixes that are due."""
        self.head = (self.head + 1) % len(self.hist_pos)
        self.hist_pos[self.head] = positions
        self.hist_vel[self.head] = velocities
        self.t = t
        due = np.flatnonzero(t >= self.next_fix - 1e-9)
        if not len(due):
            return
        lag = params["SIM_GPS1_LAG_MS"][due] / 1000.0
        back = np.minimum(lag / self.dt, len(self.hist_pos) - 2)
        k0 = np.floor(back).astype(np.int64)
        frac = (back - k0)[:, None]
        s0 = (self.head - k0) % len(self.hist_pos)
        s1 = (s0 - 1) % len(self.hist_pos)
        pos = (1 - frac) * self.hist_pos[s0, due] + frac * self.hist_pos[s1, due]
        vel = (1 - frac) * self.hist_vel[s0, due] + frac * self.hist_vel[s1, due]
        t_ms = t * 1000.0
        pos[:, 2] += params["SIM_GPS1_NOISE"][due] * math.sin(t_ms * 0.0005) + \
            params["SIM_GPS1_GLTCH_Z"][due]
        pos[:, 1] += params["SIM_GPS1_GLTCH_X"][due] * M_PER_DEG_LAT
        pos[:, 0] += params["SIM_GPS1_GLTCH_Y"][due] * m_per_deg_lon
        verr = np.column_stack([params["SIM_GPS1_VERR_Y"][due], params["SIM_GPS1_VERR_X"][due],
                                -params["SIM_GPS1_VERR_Z"][due]])  # NED amplitudes -> ENU
        if verr.any():
            vel += verr * self.rng.uniform(-1.0, 1.0, vel.shape)
        self.fix_pos[due] = pos
        self.fix_vel[due] = vel
        self.fix_time[due] = t
        self.fix_valid_time[due] = t - np.minimum(lag, back * self.dt)
        self.next_fix[due] = t + 1.0 / params["SIM_GPS1_HZ"][due]

    def reset(self, i: int, position: np.ndarray) -> None:
        """Vehicle i is at ``position`` and still (landed, or put there): history and fix."""
        self.hist_pos[:, i] = position
        self.hist_vel[:, i] = 0.0
        self.fix_pos[i] = position
        self.fix_vel[i] = 0.0
        self.fix_valid_time[i] = self.t

    def estimate(self, i: int, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Vehicle i's reported position (3,) [m] and velocity (3,) [m/s] at time ``t``."""
        age = t - self.fix_valid_time[i]
        return self.fix_pos[i] + self.fix_vel[i] * age, self.fix_vel[i].copy()


def add_environment_flags(parser, default: Environment, where: str) -> None:
    """The command line's disturbance flags (``skylane simulator`` and ``skylane sitl``);
    ``where`` names the defaults in the help text."""
    g = parser.add_argument_group(
        f"disturbances, as ArduPilot SITL's SIM_* parameters (defaults {where}: wind "
        f"{default.wind_spd:g} m/s from {default.wind_dir:g} deg, turbulence "
        f"{default.wind_turb:g} m/s, mismatch {default.mismatch:g}; PARAM_SET changes them "
        f"per vehicle in flight)")
    g.add_argument("--wind", default=None, metavar="SPD,DIR",
                   help="steady wind: SIM_WIND_SPD [m/s], SIM_WIND_DIR (it blows FROM) [deg]")
    g.add_argument("--turbulence", type=float, default=None, metavar="M/S",
                   help="SIM_WIND_TURB [m/s]")
    g.add_argument("--gps-noise", type=float, default=None, metavar="M",
                   help="SIM_GPS1_NOISE: amplitude of SITL's slow altitude error sine [m]")
    g.add_argument("--gps-lag", type=float, default=None, metavar="MS",
                   help="SIM_GPS1_LAG_MS (default 100, as SITL)")
    g.add_argument("--mismatch", type=float, default=None, metavar="REL",
                   help="relative spread of each vehicle's true time constants vs its table")
    g.add_argument("--no-disturbances", action="store_true",
                   help="no wind, turbulence, GPS noise or mismatch (GPS rate/lag stay SITL's)")
    g.add_argument("--seed", type=int, default=None, help="draws the mismatch and the noise")


def environment_from_args(args, default: Environment) -> Environment:
    """The environment the flags ask for (UserError naming the flag on bad values)."""
    base = Environment(gps_lag_ms=default.gps_lag_ms, gps_hz=default.gps_hz,
                       seed=default.seed) if args.no_disturbances else default
    kw = {}
    if args.wind is not None:
        parts = str(args.wind).split(",")
        try:
            spd, direction = (float(x) for x in parts)
        except ValueError:
            raise FieldError("wind", f"expected SPD,DIR (m/s, degrees), got {args.wind!r}"
                            ) from None
        kw.update(wind_spd=spd, wind_dir=direction)
    for flag, name in (("turbulence", "wind_turb"), ("gps_noise", "gps_noise"),
                       ("gps_lag", "gps_lag_ms"), ("mismatch", "mismatch"), ("seed", "seed")):
        value = getattr(args, flag)
        if value is not None:
            kw[name] = value
    fields = {f: getattr(base, f) for f in base.__dataclass_fields__}
    fields.update(kw)
    return Environment(**fields)


def environment_argv(env: Environment) -> list[str]:
    """Flags that give ``skylane simulator`` this environment (the other fields at SITL's
    defaults)."""
    return ["--no-disturbances", "--wind", f"{env.wind_spd:g},{env.wind_dir:g}",
            "--turbulence", f"{env.wind_turb:g}", "--gps-noise", f"{env.gps_noise:g}",
            "--gps-lag", f"{env.gps_lag_ms:g}", "--mismatch", f"{env.mismatch:g}",
            "--seed", str(env.seed)]

"""``skylane bench prediction``: the companion's prediction error at t_hor against the
simulator's ground truth, per frame, with the class model and with the identified one.

Vehicles of each frame (plane, QuadPlane in cruise, copter) fly in-process with the MAVLink
simulator's own navigation and truth (:class:`simulator.mavlink.airframe.Airframe`: L1/TECS or
the position controller, SITL's wind, turbulence, GPS lag/rate and parameter mismatch, as
``skylane sitl`` defaults) along zig-zag routes with climbs and descents. The companion side
sees only telemetry derived from the truth as the simulator sends it (GLOBAL_POSITION_INT: the
GPS-based estimate at 5 Hz; ATTITUDE; VFR_HUD airspeed), feeds its estimator
(:class:`companion.estimation.FleetEstimator`) and identifier
(:class:`companion.identification.Identifier`), and every ``every_s`` predicts each vehicle to
t_hor (:func:`companion.avoidance.prediction.predict`, the autonomy's own prediction) twice:
with the class model in still air, and with the identified parameters and wind. The error is
the distance to the true position at t + t_hor. Deterministic for a seed (no wall clock).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion import guidance, model
from companion.avoidance.config import AvoidanceConfig
from companion.avoidance.prediction import Intent, predict
from companion.control import ARRIVE_M, lookahead_targets
from companion.errors import FieldError, UserError
from companion.estimation import FleetEstimator
from companion.identification import Identifier, air_state, cross_track
from companion.mavlink.drivers import (
    CARROT_RADIUS_M,
    DEFAULTS,
    LOOKAHEAD_S,
    plane_capture_reach,
    plane_lead_s,
)
from companion.mavlink.frames import Frame
from companion.model import ModelParams
from companion.routes import Routes
from companion.setpoints import along_path_to_capture, route_carrot
from companion.vehicles import load_vehicle_classes
from simulator.environment import SITL_DEFAULT, Environment, wind_enu
from simulator.mavlink.airframe import Airframe
from simulator.mavlink.params import default_params

#: The vehicle class flown for each frame, and its cruise speed [m/s].
FRAMES = {"plane": ("fixed-wing-small", 15.0), "quadplane": ("quadplane-small", 15.0),
          "copter": ("multirotor-delivery", 10.0)}
PHYSICS_DT_S = 0.05  # the MAVLink simulator's physics step [s]
TELEMETRY_S = 0.2  # GLOBAL_POSITION_INT / ATTITUDE / VFR_HUD at 5 Hz
ALTITUDE_M = 120.0
#: Altitude changes (start [s], end [s], offset [m]) every vehicle is commanded, as the
#: autonomy's vertical manoeuvres are: the companion predicts them as intent segments.
CLIMBS = ((30.0, 80.0, 60.0), (110.0, 160.0, -50.0), (190.0, 240.0, 60.0))


def _routes(rng: np.random.Generator, n: int, legs: int, speed: float) -> np.ndarray:
    """(n, legs + 1, 2) zig-zag routes [m]: legs of 20-35 s at ``speed``, turning 50-120 deg
    alternately left and right."""
    out = np.zeros((n, legs + 1, 2))
    for i in range(n):
        heading = rng.uniform(-np.pi, np.pi)
        p = rng.uniform(-200.0, 200.0, 2)
        out[i, 0] = p
        for k in range(legs):
            length = speed * rng.uniform(20.0, 35.0)
            p = p + length * np.array([np.sin(heading), np.cos(heading)])
            out[i, k + 1] = p
            heading += (1 if k % 2 else -1) * np.radians(rng.uniform(50.0, 120.0))
    return out


def _stats(err: list[float]) -> dict:
    e = np.asarray(err, float)
    if not len(e):
        return {"mean_m": None, "p95_m": None, "max_m": None}
    return {"mean_m": round(float(e.mean()), 2), "p95_m": round(float(np.percentile(e, 95)), 2),
            "max_m": round(float(e.max()), 2)}


def prediction_benchmark(frames: tuple[str, ...] = ("plane", "quadplane", "copter"),
                         vehicles: int = 4, seconds: float = 240.0, every_s: float = 5.0,
                         seed: int = 0, environment: Environment = SITL_DEFAULT,
                         config: AvoidanceConfig | None = None) -> dict:
    """Fly ``vehicles`` of each frame for ``seconds`` and measure the prediction error at t_hor
    every ``every_s`` [s] (after the first 10 s), without and with identification.

    Returns {"t_hor_s", "seconds", "seed", "environment", "frames": {frame: {"class",
    "samples", "class_model": {mean_m, p95_m, max_m}, "identified": {...}, "wind_error_mps",
    "identified_params"}}}.
    """
    for f in frames:
        if f not in FRAMES:
            raise FieldError("frames", f"unknown frame {f!r} (plane, quadplane, copter)")
    if not (np.isfinite(seconds) and seconds > 0 and np.isfinite(every_s) and every_s > 0):
        raise UserError("--seconds and --every: must be positive numbers of seconds")
    cfg = config or AvoidanceConfig()
    rng = np.random.default_rng(seed)
    legs = max(2, int(seconds / 20.0))
    route = np.concatenate([_routes(rng, vehicles, legs, FRAMES[f][1]) for f in frames])
    env = Environment(**{**{k: getattr(environment, k) for k in
                            environment.__dataclass_fields__}, "seed": seed})
    bench = _Bench.create([f for f in frames for _ in range(vehicles)], route, env)
    truth, preds, gone_at = _fly(bench, seconds, every_s, cfg)
    horizon = cfg.steps * cfg.dt_s
    true_wind = bench.true_wind()
    return {"t_hor_s": horizon, "seconds": seconds, "every_s": every_s, "seed": seed,
            "environment": {"wind_spd": env.wind_spd, "wind_dir": env.wind_dir,
                            "wind_turb": env.wind_turb, "mismatch": env.mismatch},
            "frames": {f: _frame_figures(bench, f, truth, preds, gone_at, horizon, true_wind)
                       for f in frames}}


#: NAVL1_PERIOD, NAVL1_DAMPING of the benchmark's planes (ArduPlane's defaults).
PLANE_L1 = (DEFAULTS["NAVL1_PERIOD"], DEFAULTS["NAVL1_DAMPING"])


@dataclass
class _Bench:
    """The benchmark's fleet: the simulator's truth and navigation (``air``) and the
    companion's side of it (estimator, identifier, routes, gains, the climbs' intent)."""

    kinds: list[str]  # each vehicle's frame
    route: np.ndarray  # (n, legs + 1, 2) [m]
    wp3: np.ndarray  # (n, legs + 1, 3) the same at ALTITUDE_M
    n_wp: np.ndarray
    speed: np.ndarray  # (n,) cruise [m/s]
    prior: np.ndarray  # (n, P) the class model's parameters
    gains: np.ndarray
    accept: np.ndarray
    lead: np.ndarray  # (n,) each vehicle's guided lead [s] (the drivers' lead_s)
    intent: Intent  # CLIMBS, as intent segments
    routes: Routes
    air: Airframe
    est: FleetEstimator
    ident: Identifier

    @classmethod
    def create(cls, kinds: list[str], route: np.ndarray, env: Environment) -> _Bench:
        """Every vehicle launched at ALTITUDE_M on its route's first point, headed along it
        (a plane already at its cruise speed)."""
        classes = load_vehicle_classes()
        n, width = len(kinds), route.shape[1]
        vehicle_classes = [classes[FRAMES[f][0]] for f in kinds]
        speed = np.array([FRAMES[f][1] for f in kinds])
        prior = ModelParams.from_classes(vehicle_classes).array
        air = _launched(kinds, vehicle_classes, route, speed, prior, env)
        wp3 = np.zeros((n, width, 3))
        wp3[:, :, :2] = route
        wp3[:, :, 2] = ALTITUDE_M
        intent = Intent.none(n, len(CLIMBS))
        for j, (t0, t1, dh) in enumerate(CLIMBS):
            intent.t0[:, j], intent.t1[:, j], intent.dh[:, j] = t0, t1, dh
        return cls(
            kinds=kinds, route=route, wp3=wp3, n_wp=np.full(n, width, dtype=np.int64),
            speed=speed, prior=prior, gains=guidance.design_gains(prior, speed).array,
            accept=np.full(n, 5.0),
            lead=np.where(air.multirotor, LOOKAHEAD_S, plane_lead_s(*PLANE_L1)),
            intent=intent,
            routes=Routes(tuple(f"v{i}" for i in range(n)), wp3, np.full(n, width, np.int64),
                          np.full(n, ALTITUDE_M), speed, np.full(n, 2.0), np.zeros(n), prior),
            air=air, est=FleetEstimator(n),
            ident=Identifier(prior, np.array([f != "copter" for f in kinds])))

    def telemetry(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The telemetry at ``t`` (the reported, GPS-based position and velocity; attitude)
        fed to the estimator: (reported velocity, estimated state, estimated velocity)."""
        air, est, n = self.air, self.est, len(self.kinds)
        pos, vel = air.reported_pos.copy(), air.reported_vel.copy()
        for i in range(n):
            est.update(i, t, pos[i], vel[i])
            s = air.state[i]
            est.set_attitude(i, s[model.PHI], s[model.GAMMA], s[model.PSI])
        state = np.array([est.state(i, t)[0] for i in range(n)])
        evel = np.array([est.tracks[i].kf.x[3:] for i in range(n)])
        return vel, state, evel

    def fly_guided(self, state: np.ndarray, evel: np.ndarray, leg: np.ndarray,
                   flying: np.ndarray, alt: np.ndarray, t: float) -> None:
        """Guided flight as the companion flies it (CompanionRuntime._apply): the point the
        model puts one lead ahead on the path (companion.control.lookahead_targets, in the
        identified wind), a plane's pushed on along the path to its capture reach; the
        route's carrot once the model arrives within the lead (DO_REPOSITION for a plane, a
        position target with DO_CHANGE_SPEED for a copter; companion.mavlink.drivers)."""
        air, speed, n = self.air, self.speed, len(self.kinds)
        wind = self.ident.wind()
        ahead, ahead_dir = lookahead_targets(
            air_state(state, evel, wind, np.where(air.multirotor, 0.0,
                                                  self.prior[:, model.V_MIN])),
            leg, speed, self.routes, self.gains, self.prior, np.full(n, ARRIVE_M), self.intent,
            t, flying, self.lead, wind, tangents=True)
        for m, i in enumerate(flying):
            if np.isfinite(ahead[m, 0]):
                xy = ahead[m, :2]
                if not air.multirotor[i]:
                    reach = plane_capture_reach(*PLANE_L1, max(float(np.hypot(*evel[i, :2])),
                                                               float(speed[i])))
                    xy = along_path_to_capture(xy, ahead_dir[m], state[i, :2], reach)
            else:
                xy = route_carrot(self.route[i], len(self.route[i]), int(leg[i]), state[i, :2],
                                  0.0, float(self.lead[i] * speed[i]))
            target = np.r_[xy, alt[i]]
            if air.multirotor[i]:
                air.track(i, target, None)
                air.hover_speed[i] = speed[i]
            else:  # GUIDED circles the carrot at its radius (plane_flight.PlaneFlight.fly_to)
                air.loiter(i, target, CARROT_RADIUS_M, float(alt[i]), float(speed[i]))

    def identify(self, t: float, state: np.ndarray, vel: np.ndarray, leg: np.ndarray,
                 alt: np.ndarray) -> None:
        """One identifier update from the telemetry and the commanded altitude and speed."""
        n, air = len(self.kinds), self.air
        rows = np.arange(n)
        xt = cross_track(state, self.wp3[rows, leg], self.wp3[rows, leg + 1])
        self.ident.update(rows, np.full(n, t), vel,
                          air.state[:, [model.PHI, model.GAMMA, model.PSI]],
                          airspeed=air.state[:, model.V], alt_error=alt - state[:, model.Z],
                          v_ref=self.speed, cross_track=xt)

    def predictions(self, state: np.ndarray, evel: np.ndarray, leg: np.ndarray, t: float,
                    cfg: AvoidanceConfig) -> tuple[np.ndarray, np.ndarray]:
        """(n, 3) positions at t + t_hor predicted with the class model in still air, and
        with the identified parameters and wind."""
        p_cls = _predict(state, np.zeros((len(state), 3)), self.wp3, self.n_wp, leg,
                         self.speed, self.gains, self.prior, self.accept, self.intent, t, cfg)
        wind = self.ident.wind()
        p_id = _predict(air_state(state, evel, wind), wind, self.wp3, self.n_wp, leg,
                        self.speed, self.gains, self.ident.params(), self.accept, self.intent,
                        t, cfg)
        return p_cls, p_id

    def true_wind(self) -> np.ndarray:
        """(n, 3) the steady wind at the vehicles' heights now (turbulence aside)."""
        sim, air = self.air.sim, self.air
        return wind_enu(sim["SIM_WIND_SPD"], sim["SIM_WIND_DIR"], sim["SIM_WIND_DIR_Z"],
                        sim["SIM_WIND_T"], sim["SIM_WIND_T_ALT"], sim["SIM_WIND_T_COEF"],
                        air.state[:, model.Z] - air.homes[:, 2])


def _launched(kinds: list[str], vehicle_classes: list, route: np.ndarray, speed: np.ndarray,
              prior: np.ndarray, env: Environment) -> Airframe:
    """The simulator's airframes with their firmware's default parameters, launched at
    ALTITUDE_M on their routes' first points, headed along them."""
    n = len(kinds)
    frame_of = [Frame(f) for f in kinds]
    homes = np.zeros((n, 3))
    homes[:, :2] = route[:, 0]
    heading = guidance.initial_heading(np.concatenate([route, np.zeros((n, route.shape[1], 1))],
                                                      2))
    air = Airframe(homes, heading, prior, np.full(n, 2.0), None, env, PHYSICS_DT_S)
    air.bind_params([default_params(i + 1, c, float(speed[i]), f)
                     for i, (c, f) in enumerate(zip(vehicle_classes, frame_of, strict=True))],
                    frame_of)
    for i in range(n):
        air.state[i, model.Z] = ALTITUDE_M
        air.launch(i, float(heading[i]))
        if not air.multirotor[i]:
            air.state[i, model.V] = speed[i]
            air.velocity[i] = model.velocity(air.state[i:i + 1])[0]
    return air


def _fly(bench: _Bench, seconds: float, every_s: float, cfg: AvoidanceConfig):
    """Fly ``seconds`` telemetry sample by sample, predicting every ``every_s`` (after 10 s,
    while t + t_hor is within the flight).

    Returns (truth: (samples, n, 3) true positions at each telemetry sample; predictions:
    [(the sample at t + t_hor, class-model (n, 3), identified (n, 3), t)]; gone_at: (n,) the
    time each vehicle finished its route [s], inf if it did not).
    """
    n = len(bench.kinds)
    horizon = cfg.steps * cfg.dt_s
    every = max(1, round(every_s / TELEMETRY_S))
    sub = round(TELEMETRY_S / PHYSICS_DT_S)
    leg = np.zeros(n, dtype=np.int64)
    done = np.zeros(n, dtype=bool)
    gone_at = np.full(n, np.inf)
    truth: list[np.ndarray] = []
    preds: list[tuple[int, np.ndarray, np.ndarray, float]] = []
    for k in range(round(seconds / TELEMETRY_S) + 1):
        t = k * TELEMETRY_S
        alt = ALTITUDE_M + bench.intent.offsets(t)[0]
        if k:
            for _ in range(sub):
                bench.air.step(PHYSICS_DT_S)
        truth.append(bench.air.state[:, :3].copy())
        vel, state, evel = bench.telemetry(t)
        _, leg, done_now, _ = guidance.follow_routes(
            state, evel, bench.wp3, bench.n_wp, leg, alt, bench.speed, np.zeros(n), bench.gains,
            bench.prior, bench.accept)
        gone_at[done_now & ~done] = t
        done |= done_now
        bench.fly_guided(state, evel, leg, np.flatnonzero(~done), alt, t)
        bench.identify(t, state, vel, leg, alt)
        if t < 10.0 or k % every or t + horizon > seconds:
            continue
        p_cls, p_id = bench.predictions(state, evel, leg, t, cfg)
        preds.append((k + round(horizon / TELEMETRY_S), p_cls, p_id, t))
    return np.array(truth), preds, gone_at


def _frame_figures(bench: _Bench, frame: str, truth: np.ndarray, preds: list,
                   gone_at: np.ndarray, horizon: float, true_wind: np.ndarray) -> dict:
    """One frame's entry of the result: its error statistics and identified parameters."""
    sel = np.flatnonzero(np.array(bench.kinds) == frame)
    e_cls, e_id = [], []
    for kk, p_cls, p_id, t in preds:
        if kk >= len(truth):
            continue
        for i in sel:
            if t + horizon >= gone_at[i] or not np.isfinite(p_cls[i]).all() or \
                    not np.isfinite(p_id[i]).all():
                continue  # at the end of its route before t_hor: nothing to compare
            e_cls.append(float(np.linalg.norm(p_cls[i] - truth[kk, i])))
            e_id.append(float(np.linalg.norm(p_id[i] - truth[kk, i])))
    w = bench.ident.wind()[sel, :2]
    p = bench.ident.params()[sel]
    return {
        "class": FRAMES[frame][0], "vehicles": len(sel), "samples": len(e_cls),
        "class_model": _stats(e_cls), "identified": _stats(e_id),
        "wind_error_mps": round(float(np.abs(w - true_wind[sel, :2]).max()), 2)
        if frame != "copter" else None,
        "identified_params": {
            "gamma_max_deg": np.round(np.degrees(p[:, model.GAMMA_MAX]), 1).tolist(),
            "gamma_min_deg": np.round(np.degrees(p[:, model.GAMMA_MIN]), 1).tolist(),
            "tau_gamma_s": np.round(p[:, model.TAU_GAMMA], 2).tolist(),
            "tau_v_s": np.round(p[:, model.TAU_V], 2).tolist(),
            "phi_max_deg": np.round(np.degrees(p[:, model.PHI_MAX]), 1).tolist(),
            "v_max_mps": np.round(p[:, model.V_MAX], 1).tolist(),
            "margin_m": np.round(bench.ident.margin()[sel], 1).tolist()},
    }


def _predict(state, wind, wp, n_wp, leg, speed, gains, params, accept, intent, t, cfg):
    """(N, 3) predicted positions at t + t_hor (the autonomy's prediction call)."""
    c = np.ascontiguousarray
    traj, _, _ = predict(c(state), c(wp), c(n_wp), c(leg), np.full(len(state), ALTITUDE_M),
                         c(speed), c(gains), c(params), c(accept), c(intent.t0),
                         c(intent.t1), c(intent.dh), c(intent.dlat), c(intent.dv), float(t),
                         cfg.dt_s, cfg.steps, c(wind), cfg.substeps)
    return traj[:, -1]

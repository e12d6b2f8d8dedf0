"""Online identification of each vehicle's closed-loop response from its telemetry.

The companion predicts every vehicle with the kinematic model of its class
(:mod:`companion.model`); the vehicle really flies its autopilot's own loops (ArduPlane's
L1/TECS, ArduCopter's position controller) through wind, with parameters that differ from its
table. :class:`Identifier` keeps, per vehicle (struct-of-arrays over N), exponentially
forgetting estimates of what the telemetry shows:

* the wind (air-mass velocity, ENU [m/s]) of a wing-borne vehicle, by recursive least squares
  on ``ground velocity = airspeed_h (sin yaw, cos yaw) + wind`` — heading from ATTITUDE yaw,
  ground velocity from GLOBAL_POSITION_INT, and the horizontal airspeed as a third unknown or,
  when VFR_HUD airspeed is given, measured. Without airspeed only turns make the along-heading
  wind observable; a straight leg keeps the prior there. That is the autopilot's own idea
  (`libraries/AP_AHRS/AP_AHRS_DCM.cpp` `AP_AHRS_DCM::estimate_wind`: from changes of the
  fuselage direction against changes of the GPS velocity, or ground velocity minus airspeed
  along the fuselage with an airspeed sensor), here as one Kalman filter with random-walk
  airspeed and wind. A multirotor's position controller holds its ground track and speed
  against the wind (`AC_PosControl`: it shows as tilt, not drift), so its wind for prediction
  stays zero;
* the achieved climb and sink angles (GAMMA_MAX / GAMMA_MIN): the steady flight-path angle
  against the air while far below / above the commanded altitude (a saturated climb);
* the flight-path time constant TAU_GAMMA from the onset of saturated climbs and descents:
  there the reference is the (identified) limit, so gamma' = (gamma_max - gamma) / tau_gamma
  is a regression with a known input; the achieved bank limit PHI_MAX is the steady bank of
  saturated turns (a steady |phi'| ~ 0 beyond BANK_PLATEAU of the class limit). TAU_PHI is not
  identified: the bank reference of a turn is the autopilot's own (L1) and rarely saturated,
  so the roll lag has no known input; it stays the class value;
* the speed time constant TAU_V: V_air' = (v_ref - V_air) / tau_v against the commanded speed,
  and the achieved speed V_MAX where the speed holds steady below the commanded one (a
  multirotor chasing a guided target it brakes for flies slower than asked);
* the route-tracking error: exponentially weighted mean and spread of the cross-track error the
  caller measures, giving an extra conflict margin |mean| + 2 sigma [m].

A value replaces the class value only after enough excited samples (seconds of data, per
quantity); it is clipped to a band around the class value. Every estimate is a weighted sum
with forgetting time ``memory_s``, so the update per sample is O(1) and vectorised over the
rows given. Pure numpy, no compiled kernel (nothing to prepare before flight).
"""

from __future__ import annotations

import numpy as np

from companion.model import (
    GAMMA_MAX,
    GAMMA_MIN,
    PHI_MAX,
    TAU_GAMMA,
    TAU_V,
    V_MAX,
    V_MIN,
    G,
)

#: Forgetting time of every estimate [s] (a vehicle's response changes slowly; wind too).
MEMORY_S = 60.0
#: Samples further apart than this are not differenced [s] (a gap, not a derivative).
MAX_GAP_S = 1.0
MIN_GAP_S = 0.02
#: Altitude error beyond which a class-model climb is saturated at its limit [m].
SATURATED_CLIMB_M = 30.0
#: A steady bank beyond this fraction of the class limit counts as a saturated turn.
BANK_PLATEAU = 0.4
#: Steadiness of a plateau: |gamma'| and |phi'| of the low-passed angles below this [rad/s],
#: |V'| below STEADY_ACCEL [m/s^2]; the low-pass time constant [s] (turbulence shakes the
#: raw angles by more than a plateau's rate).
STEADY_RATE = 0.03
STEADY_ACCEL = 0.1
SMOOTH_S = np.array([0.5, 0.5, 1.0])  # gamma, |phi|, airspeed
#: Seconds of excited samples before a quantity replaces its class value.
MIN_EXCITED_S = {"wind": 3.0, "gamma": 2.0, "tau_gamma": 0.6, "phi": 1.0,
                 "tau_v": 3.0, "v_max": 5.0,
                 "track": 10.0}
#: Identified values stay within these factors of the class value (sane bounds).
TAU_BOUNDS = (0.3, 2.0)
LIMIT_BOUNDS = (0.25, 1.25)
MAX_MARGIN_M = 15.0
SETTLED_ALT_M = 10.0  # cross-track samples count within this of the commanded altitude [m]
#: Wind filter: prior spread [m/s]; random-walk intensities of the airspeed and the wind
#: [(m/s)^2/s] (a speed change takes seconds, the wind drifts over minutes); measurement noise
#: of the GNSS ground velocity (with turbulence) and of the airspeed [m/s] (our choices).
WIND_PRIOR_MPS = 5.0
AIRSPEED_WALK = 4.0
WIND_WALK = 0.01
VELOCITY_SIGMA = 0.5
VELOCITY_LAG_S = 0.6  # effective age of a GNSS velocity against its attitude sample [s]
AIRSPEED_SIGMA = 0.5


class Identifier:
    """Running estimates of N vehicles' closed-loop response.

    Parameters
    ----------
    prior : (N, 8) float64
        Class model parameters (:class:`companion.model.ModelParams` array); what every
        vehicle keeps until identified.
    wing : (N,) bool
        Wing-borne vehicles (plane, QuadPlane in cruise): wind drifts them. A multirotor
        holds its ground track: no wind for prediction.
    memory_s : float
        Forgetting time [s].
    """

    def __init__(self, prior: np.ndarray, wing: np.ndarray, memory_s: float = MEMORY_S) -> None:
        n = len(prior)
        self.prior = np.asarray(prior, float).copy()
        self.wing = np.asarray(wing, bool).copy()
        self.memory_s = float(memory_s)
        self.t = np.full(n, np.nan)  # last sample time [s]
        self.v_air = np.zeros((n, 3))  # last air velocity estimate, ENU [m/s]
        self.gamma = np.zeros(n)  # last flight-path angle against the air [rad]
        self.phi = np.zeros(n)  # last bank [rad]
        self.speed = np.zeros(n)  # last airspeed [m/s]
        self.smooth = np.full((n, 3), np.nan)  # low-passed gamma, |phi| [rad], airspeed
        self.h_err = np.full(n, np.nan)  # last commanded minus actual altitude [m]
        self.vref = np.full(n, np.nan)  # last commanded airspeed [m/s]
        # wind RLS: theta = (horizontal airspeed [m/s], wind east, wind north [m/s])
        self.theta = np.zeros((n, 3))
        self.cov = np.repeat((WIND_PRIOR_MPS**2 * np.eye(3))[None], n, axis=0)
        self.started = np.zeros(n, dtype=bool)
        # weighted sums (decayed by exp(-dt / memory)): value, weight, seconds of data
        keys = ("gamma_max", "gamma_min", "phi_max", "v_max")
        self.sum = {k: np.zeros(n) for k in keys}
        self.weight = {k: np.zeros(n) for k in keys}
        # regressions y = a x through the origin: sums of x y and x^2
        regs = ("tau_gamma", "tau_v")
        self.sxy = {k: np.zeros(n) for k in regs}
        self.sxx = {k: np.zeros(n) for k in regs}
        self.excited = {k: np.zeros(n) for k in (*keys, *regs, "wind", "track")}
        self.track_m1 = np.zeros(n)  # EW mean of the cross-track error [m]
        self.track_m2 = np.zeros(n)  # EW mean of its square [m^2]
        self.track_w = np.zeros(n)

    # -- feeding -------------------------------------------------------------------------------

    def update(self, rows, t, velocity, attitude, airspeed=None, alt_error=None, v_ref=None,
               cross_track=None) -> None:
        """Fuse one telemetry sample of each vehicle in ``rows`` (k,).

        Parameters
        ----------
        rows : (k,) int
        t : (k,) float
            Sample times, vehicle clock [s] (a sample not after the last one is ignored).
        velocity : (k, 3) float
            Ground velocity, ENU [m/s] (GLOBAL_POSITION_INT vx, vy, vz).
        attitude : (k, 3) float
            Roll, pitch, yaw [rad] (ATTITUDE; yaw the compass heading).
        airspeed : (k,) float or None
            Airspeed [m/s] (VFR_HUD), NaN where unknown.
        alt_error : (k,) float or None
            Commanded minus current altitude [m] (the companion's altitude reference).
        v_ref : (k,) float or None
            Commanded airspeed [m/s].
        cross_track : (k,) float or None
            Cross-track error from the route the vehicle was told to fly [m], NaN off-route.
        """
        rows = np.atleast_1d(np.asarray(rows, np.int64))
        k = len(rows)
        t = np.broadcast_to(np.asarray(t, float), (k,))
        vel = np.asarray(velocity, float).reshape(k, 3)
        att = np.asarray(attitude, float).reshape(k, 3)
        ok = np.isfinite(t) & np.isfinite(vel).all(axis=1) & np.isfinite(att).all(axis=1)
        last = self.t[rows]
        dt = np.where(np.isfinite(last), t - last, np.inf)
        ok &= ~(dt <= 0)  # out of order or repeated: ignored
        if not ok.any():
            return
        rows, t, vel, att, dt = rows[ok], t[ok], vel[ok], att[ok], dt[ok]

        def pick(x):
            return None if x is None else np.broadcast_to(np.asarray(x, float), ok.shape)[ok]

        air = pick(airspeed)
        h_err, vref, xt = pick(alt_error), pick(v_ref), pick(cross_track)
        # forgetting over the elapsed time (a first sample: no history to forget)
        lam = np.exp(-np.where(np.isfinite(dt), dt, 0.0) / self.memory_s)
        self._decay(rows, lam)
        self._wind(rows, vel, att[:, 2], att[:, 0], air, dt)
        v_air = vel - self.wind()[rows]
        speed = np.maximum(np.linalg.norm(v_air, axis=1), 0.1)
        if air is not None:  # a measured airspeed beats ground speed minus estimated wind
            speed = np.where(np.isfinite(air) & (air > 0.1), air, speed)
        # no vertical wind: the climb against the air is the measured climb
        gamma = np.arcsin(np.clip(vel[:, 2] / speed, -1.0, 1.0))
        phi = att[:, 0]
        diff = np.isfinite(dt) & (dt >= MIN_GAP_S) & (dt <= MAX_GAP_S)
        if diff.any():
            # the references in force over the interval are the previous sample's
            r = rows[diff]
            self._response(r, dt[diff], gamma[diff], phi[diff], speed[diff],
                           None if h_err is None else self.h_err[r],
                           None if vref is None else self.vref[r])
        if xt is not None:
            self._tracking(rows, xt, h_err, dt)
        self.t[rows], self.v_air[rows], self.gamma[rows], self.phi[rows] = t, v_air, gamma, phi
        self.speed[rows] = speed
        self.h_err[rows] = np.nan if h_err is None else h_err
        self.vref[rows] = np.nan if vref is None else vref

    def _tracking(self, rows, xt, h_err, dt) -> None:
        """Accumulate the cross-track errors ``xt`` [m] of ``rows`` (intervals ``dt`` [s]):
        the spread of settled route flight only, not the convergence of a climb-out or of a
        new leg (those are transients the prediction models, not tracking noise)."""
        on = np.isfinite(xt)
        if h_err is not None:
            on &= np.abs(h_err) < SETTLED_ALT_M
        r, x = rows[on], xt[on]
        self.track_m1[r] += x
        self.track_m2[r] += x * x
        self.track_w[r] += 1.0
        self.excited["track"][r] += np.where(np.isfinite(dt[on]), np.minimum(dt[on], 1.0), 0.0)

    def _decay(self, rows, lam) -> None:
        for d in (self.sum, self.weight, self.sxy, self.sxx, self.excited):
            for a in d.values():
                a[rows] *= lam
        for a in (self.track_m1, self.track_m2, self.track_w):
            a[rows] *= lam

    def _wind(self, rows, vel, yaw, bank, air, dt) -> None:
        """Kalman filter on theta = (horizontal airspeed, wind east, wind north): random walks
        (the airspeed fast, the wind slowly), measured by gx = a sin(yaw) + wx,
        gy = a cos(yaw) + wy and, when known, the airspeed itself; wing-borne rows only."""
        w = self.wing[rows]
        if not w.any():
            return
        r, vel, yaw, bank, dt = rows[w], vel[w], yaw[w], bank[w], dt[w]
        new = ~self.started[r]
        if new.any():  # prior: all ground speed is airspeed, no wind
            self.theta[r[new]] = np.column_stack([np.hypot(vel[new, 0], vel[new, 1]),
                                                  np.zeros((new.sum(), 2))])
            self.started[r[new]] = True
        step = np.where(np.isfinite(dt), np.minimum(dt, 10.0), 0.0)
        theta, cov = self.theta[r], self.cov[r].copy()
        cov[:, 0, 0] += AIRSPEED_WALK * step
        cov[:, 1, 1] += WIND_WALK * step
        cov[:, 2, 2] += WIND_WALK * step
        m = len(r)
        rows_h = [np.column_stack([np.sin(yaw), np.ones(m), np.zeros(m)]),
                  np.column_stack([np.cos(yaw), np.zeros(m), np.ones(m)])]
        ys = [vel[:, 0], vel[:, 1]]
        # in a turn the ground velocity (GNSS, some 0.1-0.3 s late) and the yaw (now) disagree
        # by the turn over that lag: the velocity rows count less the harder it banks
        turn = G * np.abs(np.tan(np.clip(bank, -1.4, 1.4))) * VELOCITY_LAG_S
        noise = [VELOCITY_SIGMA**2 + turn**2] * 2
        if air is not None:
            a = air[w]
            # the horizontal part of the airspeed (no vertical wind: climb against the air
            # is the measured climb)
            horiz = np.sqrt(np.maximum(a * a - vel[:, 2]**2, 0.0))
            rows_h.append(np.column_stack([np.ones(m), np.zeros(m), np.zeros(m)]))
            ys.append(horiz)
            noise.append(np.where(np.isfinite(a), AIRSPEED_SIGMA**2, np.inf))
        for h, y, rn in zip(rows_h, ys, noise, strict=True):
            ph = np.einsum("nij,nj->ni", cov, h)
            s = np.einsum("ni,ni->n", h, ph) + rn
            use = np.isfinite(s) & np.isfinite(y)
            gain = np.where(use[:, None], ph / np.where(use, s, 1.0)[:, None], 0.0)
            innov = np.where(use, y - np.einsum("ni,ni->n", h, theta), 0.0)
            theta = theta + gain * innov[:, None]
            cov = cov - np.einsum("ni,nj->nij", gain, ph)
        # bound the covariance (no growth without limit in the unobserved directions)
        var = np.diagonal(cov, axis1=1, axis2=2)
        scale = np.sqrt(np.minimum(1.0, WIND_PRIOR_MPS**2 / np.maximum(var, 1e-12)))
        cov = cov * scale[:, :, None] * scale[:, None, :]
        self.theta[r], self.cov[r] = theta, 0.5 * (cov + cov.transpose(0, 2, 1))

    def _response(self, rows, dt, gamma, phi, speed, h_err, vref) -> None:
        p = self.prior[rows]
        ident = self.params()[rows]
        g_rate = (gamma - self.gamma[rows]) / dt
        g_mid = 0.5 * (gamma + self.gamma[rows])
        # low-passed angles and speed: their rates decide what is a plateau
        old = self.smooth[rows]
        old = np.where(np.isfinite(old), old, np.column_stack([self.gamma[rows],
                                                                np.abs(self.phi[rows]),
                                                                self.speed[rows]]))
        a = 1.0 - np.exp(-dt[:, None] / SMOOTH_S)
        new = old + a * (np.column_stack([gamma, np.abs(phi), speed]) - old)
        self.smooth[rows] = new
        rate = (new - old) / dt[:, None]
        steady_g = np.abs(rate[:, 0]) < STEADY_RATE
        p_mid = new[:, 1]
        if h_err is not None:
            up = h_err > SATURATED_CLIMB_M
            down = h_err < -SATURATED_CLIMB_M
            # a multirotor slowed below its speed climbs steeper against its (ground) speed:
            # only flight near the commanded speed counts
            fast = speed > 0.7 * (vref if vref is not None else 0.0)
            for key, sel in (("gamma_max", up & (gamma > 0.0)), ("gamma_min", down & (gamma < 0))):
                steady = sel & steady_g & fast
                self.sum[key][rows[steady]] += new[steady, 0]
                self.weight[key][rows[steady]] += 1.0
                self.excited[key][rows[steady]] += dt[steady]
            # onset of a saturated climb: gamma' = (limit - gamma) / tau_gamma, once the
            # limit itself is known (a later climb than the one that showed the limit)
            lim = np.where(up, ident[:, GAMMA_MAX], ident[:, GAMMA_MIN])
            known = np.where(up, self.excited["gamma_max"][rows],
                             self.excited["gamma_min"][rows]) >= MIN_EXCITED_S["gamma"]
            x = lim - g_mid
            onset = (up | down) & known & (np.abs(x) > 0.2 * np.abs(lim))
            self._regress("tau_gamma", rows[onset], x[onset], g_rate[onset], dt[onset])
        # bank: steady saturated turns give the achieved limit; their onset the time constant
        # (wing-borne only: a multirotor's roll is the tilt its position controller needs,
        # e.g. against the wind, not the bank of a coordinated turn)
        big = self.wing[rows] & (p_mid > BANK_PLATEAU * p[:, PHI_MAX])
        steady = big & (np.abs(rate[:, 1]) < STEADY_RATE)
        self.sum["phi_max"][rows[steady]] += p_mid[steady]
        self.weight["phi_max"][rows[steady]] += 1.0
        self.excited["phi_max"][rows[steady]] += dt[steady]
        if vref is not None:
            v_prev = self.speed[rows]
            x = vref - 0.5 * (speed + v_prev)
            sel = np.isfinite(x) & (v_prev > 0.1)
            # held below the commanded speed (a carrot too close, a speed limit): the
            # achieved speed is a limit, not a slow lag
            held = sel & (x > 0.3) & (np.abs(rate[:, 2]) < STEADY_ACCEL)
            self.sum["v_max"][rows[held]] += new[held, 2]
            self.weight["v_max"][rows[held]] += 1.0
            self.excited["v_max"][rows[held]] += dt[held]
            sel &= ~held & (np.abs(x) > 1.0)  # a real speed step: the lag shows
            self._regress("tau_v", rows[sel], x[sel], (speed[sel] - v_prev[sel]) / dt[sel],
                          dt[sel])

    def _regress(self, key, rows, x, y, dt) -> None:
        """Accumulate the regression y = x / tau of a rate y on the distance x to the
        reference (a first-order lag), weighted by the samples' durations dt."""
        if not len(rows):
            return
        w = dt  # weight each sample by its duration (uneven telemetry rates)
        np.add.at(self.sxy[key], rows, w * x * y)
        np.add.at(self.sxx[key], rows, w * x * x)
        np.add.at(self.excited[key], rows, dt)

    # -- reading -------------------------------------------------------------------------------

    def wind(self) -> np.ndarray:
        """(N, 3) wind for prediction, ENU [m/s] (z = 0); zero for a multirotor, or before the
        estimate is confident (its 1-sigma below 1.5 m/s per axis)."""
        out = np.zeros((len(self.prior), 3))
        sigma = np.sqrt(np.maximum(np.diagonal(self.cov, axis1=1, axis2=2)[:, 1:], 0.0))
        good = self.wing & self.started & (sigma < 1.5).all(axis=1)
        out[good, :2] = self.theta[good, 1:]
        return out

    def params(self) -> np.ndarray:
        """(N, 8) identified model parameters: the class value where a quantity is not yet
        identified, else the estimate clipped to its band around the class value."""
        p = self.prior.copy()
        for key, col, need in (("gamma_max", GAMMA_MAX, "gamma"),
                               ("gamma_min", GAMMA_MIN, "gamma"),
                               ("phi_max", PHI_MAX, "phi"), ("v_max", V_MAX, "v_max")):
            ok = (self.excited[key] >= MIN_EXCITED_S[need]) & (self.weight[key] > 0)
            est = self.sum[key][ok] / self.weight[key][ok]
            lo, hi = LIMIT_BOUNDS[0] * self.prior[ok, col], LIMIT_BOUNDS[1] * self.prior[ok, col]
            p[ok, col] = np.clip(est, np.minimum(lo, hi), np.maximum(lo, hi))
        # the speed limit: only ever lowered, and kept above the minimum speed
        p[:, V_MAX] = np.maximum(np.minimum(p[:, V_MAX], self.prior[:, V_MAX]),
                                 1.05 * self.prior[:, V_MIN])
        for key, col in (("tau_gamma", TAU_GAMMA), ("tau_v", TAU_V)):
            ok = (self.excited[key] >= MIN_EXCITED_S[key]) & (self.sxy[key] > 0)
            tau = self.sxx[key][ok] / self.sxy[key][ok]
            p[ok, col] = np.clip(tau, TAU_BOUNDS[0] * self.prior[ok, col],
                                 TAU_BOUNDS[1] * self.prior[ok, col])
        return p

    def margin(self) -> np.ndarray:
        """(N,) extra conflict margin from the tracking error, |mean| + 2 sigma [m] (0 until
        enough on-route samples)."""
        out = np.zeros(len(self.prior))
        ok = (self.excited["track"] >= MIN_EXCITED_S["track"]) & (self.track_w > 0)
        m1 = self.track_m1[ok] / self.track_w[ok]
        var = np.maximum(self.track_m2[ok] / self.track_w[ok] - m1 * m1, 0.0)
        out[ok] = np.minimum(np.abs(m1) + 2.0 * np.sqrt(var), MAX_MARGIN_M)
        return out


def air_state(state: np.ndarray, velocity: np.ndarray, wind: np.ndarray,
              min_speed: np.ndarray | None = None) -> np.ndarray:
    """(N, 7) model states against the air: heading, flight-path angle and speed of the air
    velocity ``velocity - wind`` ((N, 3) ground velocity and (N, 3) wind, ENU [m/s]); position
    and bank from ``state`` (N, 7). With zero wind the state is returned unchanged in value
    (heading from the ground velocity where it moves).

    ``min_speed`` (N,) [m/s] or None: the least airspeed each vehicle flies at (a wing's
    AIRSPEED_MIN; 0 for a multirotor). A QuadPlane handed its route from the hover leaves
    on the wing at that speed, so predicting it from standstill puts its guided target too
    near: a carrot nearer than L1 plus its loiter radius is joined as a circle, swung wide
    to the left of the route (rush-hour-20: into a wall 2.5 s after the transition)."""
    out = state.copy()
    va = velocity - wind
    horiz = np.hypot(va[:, 0], va[:, 1])
    speed = np.linalg.norm(va, axis=1)
    moving = horiz > 0.5
    out[moving, 3] = np.arctan2(va[moving, 0], va[moving, 1])
    out[moving, 4] = np.arctan2(va[moving, 2], horiz[moving])
    out[moving, 6] = np.maximum(speed[moving], 0.5)
    if min_speed is not None:
        out[:, 6] = np.maximum(out[:, 6], min_speed)
    return out


def cross_track(position: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) signed distance [m] of ``position`` (N, >=2) to the right of the leg a -> b
    ((N, >=2) each, ENU), as :func:`companion.guidance.follow_routes` measures it."""
    d = b[:, :2] - a[:, :2]
    length = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
    ux, uy = d[:, 0] / length, d[:, 1] / length
    rel = position[:, :2] - a[:, :2]
    return rel[:, 0] * uy - rel[:, 1] * ux

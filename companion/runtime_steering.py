"""The guided setpoints: the fleet's estimates handed to a control step, and its output turned
into commands (legs advanced, arrivals declared, the look-ahead target moved out to the
driver's capture reach, speed changes), re-sent every RESEND_S; while the compute is late, route
following on the last validated intents (:func:`companion.control.follow_step`). The carrot
geometry is :mod:`companion.setpoints`' (pure).

A mixin of :class:`companion.runtime.CompanionRuntime`.
"""

from __future__ import annotations

import math
import time

import numpy as np

from companion import model
from companion.autonomy import IntentSnapshot
from companion.control import ControlInput, follow_step, lookahead_distance
from companion.craft import Phase
from companion.identification import air_state
from companion.mavlink.drivers import set_mode
from companion.setpoints import along_path_to_capture, beyond_capture, route_carrot

CONTROL_PERIOD_S = 0.25  # vehicle time between autonomy steps
RESEND_S = 1.0  # guided targets are re-sent this often (vehicle time)
#: UAV-UAV conflict margins add this many sigmas of each vehicle's position estimate: the
#: autonomy separates estimates, the sky separates true positions. With 1 m of margin, two
#: copters of rush-hour-20 over a lossy link passed 5.9 m apart where 7 m was predicted.
NAV_SIGMAS = 2.0


class SteeringMixin:
    """Control inputs, guided targets and speeds of the runtime."""

    def _control_input(self) -> ControlInput:
        """The fleet now, for the next control step (copies: the worker owns them); hands
        climbing vehicles over to their route and keeps route-flying ones in GUIDED."""
        n = len(self.crafts)
        state = np.zeros((n, 7))
        state[:, model.V] = 1.0
        airborne = np.zeros(n, dtype=bool)
        for i, c in enumerate(self.crafts):
            est = self.estimator.state(i, self.t)
            if est is None:
                continue
            state[i], stale = est
            if c.phase is Phase.CLIMBING and self._departure_driver(i).climbed(c, c.handoff):
                self._apply_params(i)
                c.phase = Phase.ENROUTE
                c.setpoint_wall = time.monotonic()  # the route's setpoint stream starts now
            guided = self._driver(i).guided
            if c.phase is Phase.ENROUTE and c.mode != guided and self.t - c.mode_asked > 1.0:
                set_mode(c, guided)  # setpoints only count in GUIDED
                c.speed_sent = 0.0
                c.mode_asked = self.t
            airborne[i] = c.phase is Phase.ENROUTE and not stale
        lead = np.array([self._driver(i).lead_s(c) for i, c in enumerate(self.crafts)])
        velocity = np.array([tr.kf.x[3:] if tr is not None else np.zeros(3)
                             for tr in self.estimator.tracks])
        wind = self.ident.wind()
        wing = np.array([self._driver(i).frame.wing for i in range(n)])
        state = np.where(airborne[:, None],
                         air_state(state, velocity, wind,
                                   np.where(wing, self.params[:, model.V_MIN], 0.0)), state)
        return ControlInput(self.t, state, self.legs.copy(), airborne, self.params.copy(),
                            self._traffic(), lead, self.ident.params(), wind,
                            self.ident.margin() +
                            NAV_SIGMAS * self.estimator.position_sigma(self.t))

    def _apply(self, out, validated: bool = True) -> None:
        """A finished control step: new legs, arrivals, guided targets and speeds; a
        ``validated`` one (from the compute) also brings new intents and counters."""
        if validated:
            self._intents = IntentSnapshot(self.routes, out.intent, out.intents_end)
            self._stats = out.stats
            if out.cycle is not None:
                self._last_cycle = out.cycle
        if out.cycled:
            self.cycle_ms.append(1000.0 * out.compute_s)
            if self._last_cycle_t is not None:  # overload shows as longer periods
                self.max_cycle_period = max(self.max_cycle_period, out.t - self._last_cycle_t)
            self._last_cycle_t = out.t
        refs = out.refs
        for k, i in enumerate(out.rows):
            c = self.crafts[i]
            if c.phase is not Phase.ENROUTE:  # lost or taken over meanwhile
                continue
            # legs only advance: a late step may answer for legs the loop has since passed
            self.legs[i] = max(int(self.legs[i]), int(out.new_leg[k]))
            if out.done[k] or self._braking_point(i, out.state[i]):
                c.phase = Phase.ARRIVED
                self.events.append({"t": self.t, "sysid": c.sysid, "event": "arrived"})
                self._leave_airspace(i, out.state[i])
                continue
            direction = None
            if np.isfinite(out.ahead[k, 0]):
                target = np.r_[out.ahead[k, :2], refs.altitude[i]]
                if out.ahead_dir is not None:
                    direction = out.ahead_dir[k]
            else:  # predicted to arrive within the look-ahead: chase the route's end
                target = self._carrot(i, out.state[i], refs)
            target = self._capturable(i, target, float(refs.speed[i]), direction)
            if c.target is None or np.linalg.norm(target - c.target) > 0.5 or \
                    self.t - c.sent_at >= RESEND_S:
                self._goto(i, target)
                c.target, c.sent_at = target, self.t
            if abs(refs.speed[i] - c.speed_sent) > 0.05 and c.mode == self._driver(i).guided:
                self._driver(i).speed(c, float(refs.speed[i]))
                c.speed_sent = float(refs.speed[i])

    def _capturable(self, i: int, target: np.ndarray, speed: float,
                    direction: np.ndarray | None = None) -> np.ndarray:
        """Vehicle i's guided target moved out to the driver's capture reach at its ground
        speed (or ``speed`` [m/s], its reference, if more: a QuadPlane leaving the hover is
        about to fly at it): on along the predicted path's ``direction`` there (2,) when
        given (:func:`companion.setpoints.along_path_to_capture`), else along its bearing
        from where the vehicle is now."""
        est, tr = self.estimator.state(i, self.t), self.estimator.tracks[i]
        if est is None or tr is None:
            return target
        here = est[0][:2]
        ground_speed = max(float(np.hypot(*tr.kf.x[3:5])), speed)
        reach = self._driver(i).capture_reach(self.crafts[i], ground_speed)
        if reach <= 0.0:
            return target
        if direction is not None:
            return np.r_[along_path_to_capture(target[:2], direction, here, reach), target[2]]
        return np.r_[beyond_capture(target[:2], here, reach), target[2]]

    def _carrot(self, i: int, state: np.ndarray, refs) -> np.ndarray:
        """(3,) guided target one look-ahead along vehicle i's route past its estimate, at the
        reference altitude (cheap: no prediction)."""
        r, leg = self.routes, int(self.legs[i])
        # a wing's carrot walks on along the route past its (trailing) leg counter; a
        # copter's stays on its leg, which it follows closely
        wing = self._driver(i).frame.wing
        xy = route_carrot(r.waypoints[i], int(r.n_waypoints[i]) if wing else leg + 2, leg,
                          state[:2],
                          float(refs.lateral_offset[i]),
                          max(float(lookahead_distance(np.array([refs.speed[i]]))[0]),
                              self._driver(i).lead_s(self.crafts[i]) * float(refs.speed[i])),
                          past_the_end=wing)
        return np.r_[xy, refs.altitude[i]]

    def _goto(self, i: int, enu: np.ndarray) -> None:
        c = self.crafts[i]
        lat, lon, alt = self.geo.enu_to_geodetic(*enu)
        self._driver(i).goto(c, lat, lon, alt)
        now = time.monotonic()
        c.carrot_wall = now
        if c.phase is Phase.ENROUTE:
            if not math.isnan(c.setpoint_wall):
                c.max_setpoint_gap = max(c.max_setpoint_gap, now - c.setpoint_wall)
            c.setpoint_wall = now

    def _stream_setpoints(self) -> None:
        """Re-send each route-flying vehicle's guided target every RESEND_S. While a control
        step is late, the loop runs route following and the look-ahead targets itself every
        control period on the last validated intents (:func:`companion.control.follow_step`:
        cheap, no avoidance cycle), so every vehicle keeps flying the path last checked."""
        if self.worker.late and self.t >= self.next_fallback:
            self.next_fallback = self.t + CONTROL_PERIOD_S
            out = follow_step(self.routes, self.gains, self.autonomy.accept, self._intents,
                              self._control_input())
            self._apply(out, validated=False)
            self.fallback_steps += 1
        for i, c in enumerate(self.crafts):
            if c.phase is Phase.ENROUTE and c.target is not None and \
                    self.t - c.sent_at >= RESEND_S:
                self._goto(i, c.target)
                c.sent_at = self.t

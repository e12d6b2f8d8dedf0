"""Departures as the link loop flies them: when a vehicle may take off (its frame and heading
as planned, no vehicle climbing near its start, its climb's column clear), how (vertically
over its start, or a plane's TAKEOFF), and each take-off step re-sent until the vehicle shows
its effect (:mod:`companion.mavlink.drivers`). The geometry is :mod:`companion.departure`'s
and :mod:`companion.arrival`'s (pure).

A mixin of :class:`companion.runtime.CompanionRuntime`.
"""

from __future__ import annotations

import math
import time

import numpy as np

from companion import arrival
from companion.avoidance.traffic import predict_traffic
from companion.craft import Phase
from companion.departure import HEADING_TOLERANCE_DEG, climbing_near, heading_error
from companion.mavlink.drivers import Driver, driver_for
from companion.mavlink.frames import Frame
from companion.planner.departures import HANDOFF_HEIGHT_M

PARAM_WAIT_S = 10.0  # wall time to wait for the parameters before taking off anyway


class DepartureMixin:
    """Take-off decisions and steps of the runtime."""

    def _start(self, i: int) -> None:
        c = self.crafts[i]
        if c.frame is None and time.monotonic() - c.params_asked < PARAM_WAIT_S:
            if time.monotonic() - c.params_again > 1.0:  # a lossy link: ask again
                c.params_again = time.monotonic()
                self._read_params(c)
            return  # decide how to take off once the vehicle said what it is
        alt = float(self.routes.altitude[i])
        start = self.routes.waypoints[i, 0]
        vertical = arrival.vertical_departure(self.collider, start[:2], alt, 0.0,
                                              float(self.routes.radius[i]), self._vtol(i))
        facing = not vertical and math.isfinite(self.launch_heading[i])
        if facing and math.isnan(c.yaw) and time.monotonic() - c.params_asked < PARAM_WAIT_S:
            return  # a plane takes off along its heading: wait for its ATTITUDE
        why = self._launch_refusal(i, facing)
        if why:
            c.phase = Phase.REFUSED
            self.not_launched[self.routes.ids[i]] = why
            self.events.append({"t": self.t, "sysid": c.sysid, "event": f"not launched: {why}"})
            return
        if climbing_near(self.routes.waypoints[:, 0, :2],
                         [o.phase is Phase.CLIMBING for o in self.crafts], i):
            if not c.spacing_hold:
                c.spacing_hold = True
                self.events.append({"t": self.t, "sysid": c.sysid,
                                    "event": "departure held: a vehicle near its start is "
                                             "still climbing"})
            return
        if vertical and not self._climb_clear(i, start[:2], alt):
            if not c.ground_hold:  # a ground hold: take off once the column is free
                c.ground_hold = True
                self.events.append({"t": self.t, "sysid": c.sysid,
                                    "event": "departure held: traffic over its column"})
            return
        # vertically: straight up over the start, clear of the buildings the route's first
        # leg passes below the mission altitude; else a short climb, then the route
        c.vertical = vertical
        c.handoff = alt if vertical else min(HANDOFF_HEIGHT_M, alt)
        c.started_at = self.t
        c.phase = Phase.CLIMBING
        self._depart(i)
        self.events.append({"t": self.t, "sysid": c.sysid, "event": "takeoff"})

    def _launch_refusal(self, i: int, facing: bool) -> str:
        """Why vehicle i must stay on the ground ("" if it may take off): it reports another
        frame than it was planned for, or it is a plane facing away from its planned climb
        (TAKEOFF climbs straight ahead: ``ModeTakeoff::update``)."""
        c = self.crafts[i]
        planned = self.planned_frame[i]
        if c.frame is not None and planned is not None and c.frame is not planned:
            return (f"planned as a {planned.value}, it reports a {c.frame.value} "
                    f"(HEARTBEAT type {c.hb_type}, Q_ENABLE {c.params.get('Q_ENABLE', '-')})")
        want, yaw = self.launch_heading[i], c.yaw
        if not facing:
            return ""
        if math.isnan(yaw):
            return "its heading is unknown (no ATTITUDE) and a plane takes off along it"
        if heading_error(yaw, want) > math.radians(HEADING_TOLERANCE_DEG):
            return (f"faces {math.degrees(yaw):.0f} deg, its planned climb-out is "
                    f"{math.degrees(want):.0f} deg (turn it to within "
                    f"{HEADING_TOLERANCE_DEG:g} deg)")
        return ""

    def _departure_driver(self, i: int) -> Driver:
        """A QuadPlane whose start column is not clear takes off as a plane (TAKEOFF)."""
        c = self.crafts[i]
        if c.frame is Frame.QUADPLANE and not c.vertical:
            return driver_for(Frame.PLANE)
        return self._driver(i)

    def _depart(self, i: int) -> None:
        """The next step of vehicle i's take-off (mode, arming, the take-off itself), re-sent
        until the vehicle shows its effect."""
        self._departure_driver(i).depart(self.crafts[i], self.crafts[i].handoff, self.t)

    def _climb_clear(self, i: int, xy: np.ndarray, top: float) -> bool:
        """A vertical climb over ``xy`` to ``top`` keeps clear of the airborne vehicles (as the
        autonomy last predicted them), of the traffic it does not control (predicted now) and
        of the holding circles and landing columns."""
        exclusion = float(self.routes.radius[i])
        if not arrival.column_free(xy, top, 0.0, exclusion, self._taken()):
            return False
        rate = self._driver(i).climb_rate(self.crafts[i])
        cfg = self.autonomy.config
        traffic = self._traffic()
        if len(traffic) and not arrival.climb_clear(
                xy, 0.0, top, rate, exclusion, predict_traffic(traffic, cfg.dt_s, cfg.steps),
                traffic.radius, cfg.dt_s):
            return False
        rec = self._last_cycle
        if rec is None or not len(rec.vehicles):
            return True
        if not arrival.column_free(xy, top, 0.0, exclusion,
                                   self._arriving(i, top / rate, waiting=True)):
            return False
        return arrival.climb_clear(xy, 0.0, top, rate, exclusion, rec.predicted,
                                   self.routes.radius[rec.vehicles], rec.dt,
                                   delay=self.t - rec.t)

"""Leaving the airspace at the goal: where a VTOL on the wing starts braking, the way out
chosen (a landing column, a holding circle or a loiter: :func:`companion.arrival.way_out`),
sending it until it is taken, and the landing once the VTOL hovers over its column.

A mixin of :class:`companion.runtime.CompanionRuntime`.
"""

from __future__ import annotations

import math
import time

import numpy as np

from companion import arrival, model
from companion.arrival import Exit
from companion.mavlink.drivers import set_mode

MAX_EXIT_TRIES = 30  # the way out at the goal is re-sent at most this often
#: A VTOL lands once its estimate is this close to its landing column's axis [m] and this
#: slow [m/s]: its landing mode then holds a point at most 0.2 m further on (a copter's
#: LAND stops in v²/(2 WPNAV_ACCEL)), within the column's arrival.VTOL_MARGIN_M. (At 1 m
#: and 0.5 m/s copters hovered over their goals for tens of seconds, in the traffic's band,
#: waiting for an estimate that close.)
OVER_COLUMN_M = 1.5
HOVER_MPS = 1.0
#: A VTOL on the wing starts for its landing column this many stopping distances, plus
#: BRAKE_MARGIN_M [m], before its goal.
BRAKE_FACTOR = 1.5
BRAKE_MARGIN_M = 5.0
#: A VTOL not over its landing column this long after its approach was first sent [s,
#: vehicle] is left hovering where it is (an event says so): its landing mode would come
#: down wherever that is.
APPROACH_TIMEOUT_S = 120.0


class ArrivalMixin:
    """Braking points, ways out at the goal and landings of the runtime."""

    def _braking_point(self, i: int, state: np.ndarray) -> bool:
        """Vehicle i (a VTOL on the wing, en route, model ``state`` (7,)) is where it must
        start braking to stop over its goal: its route left is within BRAKE_FACTOR stopping
        distances plus BRAKE_MARGIN_M, and the straight line to the goal at its altitude keeps
        its exclusion radius plus arrival.MARGIN_M clear of the terrain. Its way out then
        starts here: declared at the goal, a QuadPlane stopped 8-16 m past it (campaign-100:
        into the building beside one goal)."""
        r, driver = self.routes, self._driver(i)
        if driver.land_mode is None or not driver.frame.wing:
            return False
        left = float(arrival.remaining_route_m(r.waypoints[i:i + 1], r.n_waypoints[i:i + 1],
                                               self.legs[i:i + 1], state[None, :2])[0])
        if left > self._brake_reach(i):
            return False
        goal = np.r_[r.waypoints[i, int(r.n_waypoints[i]) - 1, :2], state[2]]
        return self.collider is None or not bool(self.collider.sweep_hits(
            state[None, :3], goal[None], np.array([float(r.radius[i]) + arrival.MARGIN_M]))[0])

    def _brake_reach(self, i: int) -> float:
        """How far from its landing column [m] vehicle i starts braking for it: BRAKE_FACTOR
        stopping distances from its cruise speed, plus BRAKE_MARGIN_M."""
        stop = self._driver(i).stop_distance(self.crafts[i], float(self.routes.cruise_speed[i]))
        return BRAKE_FACTOR * stop + BRAKE_MARGIN_M

    def _leave_airspace(self, i: int, state: np.ndarray) -> None:
        """At the goal: land vertically if the vehicle can and the column is clear, else hold
        on a clear circle (the autonomy no longer protects an arrived vehicle)."""
        c, r = self.crafts[i], self.routes
        driver = self._driver(i)
        here = state[:3].copy()
        if driver.land_mode is not None:  # it lands on its goal: flies back to it if past
            here[:2] = r.waypoints[i, int(r.n_waypoints[i]) - 1, :2]
        exclusion = float(r.radius[i])
        wing = driver.frame.wing
        # a wing's circle is sized for its fastest ground speed, downwind: at the cruise
        # airspeed alone it cannot hold a tight circle in wind and swings out of it
        speed = float(r.cruise_speed[i]) + (float(np.hypot(*self.ident.wind()[i, :2]))
                                            if wing else 0.0)
        # clear of the circles and columns taken, and of the goals still to be reached (their
        # vehicles come in to land or hold there: rush-hour-20 planes, goals 36 m apart, one
        # came in through the other's circle)
        taken = self._taken() + self._arriving(i, math.inf) + self._parked()
        found = arrival.way_out(
            self.collider, here, here[2] - c.rel_alt, exclusion, self._vtol(i), taken,
            speed, float(self.params[i, model.PHI_MAX]), float(state[model.PSI]), wing,
            level=self.hold_level)
        if found is None:  # none where it is: the one the plan checked at the goal itself
            last = int(r.n_waypoints[i]) - 1
            goal, before = r.waypoints[i, last], r.waypoints[i, last - 1]
            found = arrival.way_out(
                self.collider, goal, here[2] - c.rel_alt, exclusion, self._vtol(i), taken,
                speed, float(self.params[i, model.PHI_MAX]),
                math.atan2(goal[0] - before[0], goal[1] - before[1]), wing,
                level=self.hold_level)
        c.exit = arrival.WayOut.of(found)
        if c.exit.hold is not None:
            # a landing column or circle clear of the buildings and of the vehicles holding or
            # landing nearby; it is then taken (one chosen later keeps clear of it)
            self.holds[i] = (c.exit.hold, exclusion)
        self._resend_exit(i)
        if c.exit.kind is Exit.LAND:
            self.events.append({"t": self.t, "sysid": c.sysid, "event": "landing"})
        elif c.exit.kind is Exit.LOITER:
            self.events.append({"t": self.t, "sysid": c.sysid,
                                "event": "no clear holding circle: loitering"})
        else:
            self.events.append({"t": self.t, "sysid": c.sysid, "event": "holding",
                                "centre": np.round(c.exit.hold.centre, 1).tolist(),
                                "radius": round(c.exit.hold.radius, 1)})

    def _resend_exit(self, i: int) -> None:
        """Send vehicle i's way out at the goal (again: both ways are idempotent)."""
        c, driver = self.crafts[i], self._driver(i)
        if c.exit.kind is Exit.HOLD:
            hold = c.exit.hold
            lat, lon, alt = self.geo.enu_to_geodetic(*hold.centre)
            driver.hold(c, lat, lon, float(alt), hold.radius)
        elif c.exit.kind is Exit.LAND and not c.over_column:
            if math.isnan(c.approach_t):
                c.approach_t = self.t
            lat, lon, alt = self.geo.enu_to_geodetic(*c.exit.hold.centre)
            driver.approach(c, lat, lon, float(alt), self.t, self._brake_reach(i))
        else:
            set_mode(c, driver.land_mode if c.exit.kind is Exit.LAND else driver.loiter)
        c.exit_sent = self.t
        c.exit_wall = time.monotonic()
        c.exit_tries += 1

    def _over_column(self, i: int) -> bool:
        """Vehicle i hovers over its landing column: its fresh estimate within OVER_COLUMN_M
        of the axis, at most HOVER_MPS."""
        est = self.estimator.state(i, self.t)
        if est is None or est[1]:
            return False
        state = est[0]
        off = np.hypot(*(state[:2] - self.crafts[i].exit.hold.centre[:2]))
        return bool(off <= OVER_COLUMN_M and state[model.V] <= HOVER_MPS)

    def _exit_settled(self, i: int) -> bool:
        """Vehicle i's way out at the goal was taken (the holding circle acknowledged, the
        landing or loiter mode seen), or given up after MAX_EXIT_TRIES."""
        c = self.crafts[i]
        if c.exit is None:
            return True
        if c.exit_tries >= MAX_EXIT_TRIES:
            return True
        driver = self._driver(i)
        if c.exit.kind is Exit.LAND:
            # the approach is sent until acknowledged, and only then: each DO_REPOSITION
            # restarts a QuadPlane's guided flight, and re-sent every second it never
            # settled into its hover (campaign-100: two circled off into buildings)
            return c.mode == driver.land_mode if c.over_column else c.exit_acked
        return c.exit_acked if c.exit.kind is Exit.HOLD else c.mode == driver.loiter

    def _approaching(self, i: int) -> bool:
        """Vehicle i flies to (or hovers short of) its landing column: not out of the
        airspace yet."""
        c = self.crafts[i]
        if c.exit is None or c.exit.kind is not Exit.LAND or c.over_column or \
                c.exit_tries >= MAX_EXIT_TRIES:
            return False
        if self.t - c.approach_t > APPROACH_TIMEOUT_S:
            if not c.approach_given_up:
                c.approach_given_up = True
                self.events.append({"t": self.t, "sysid": c.sysid, "event": (
                    f"not over its landing column after {APPROACH_TIMEOUT_S:g} s: "
                    "left hovering")})
            return False
        return True

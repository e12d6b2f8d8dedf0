"""The airspace the other vehicles take, as a departure or an arrival must see it: the traffic
the autonomy does not steer (released vehicles, climbs, landings, ADS-B), the holding circles
and landing columns taken, the columns over vehicles still on the ground, and the goals about
to be reached.

A mixin of :class:`companion.runtime.CompanionRuntime`, used by
:mod:`companion.runtime_departures`, :mod:`companion.runtime_arrivals` and the control input
(:mod:`companion.runtime_steering`).
"""

from __future__ import annotations

import numpy as np

from companion import arrival
from companion.avoidance import traffic as traffic_model
from companion.craft import Phase

#: A vertical departure keeps clear of a goal reached this long after its climb's end [s]
#: (the hand-over to the route, and a landing's own descent, are not in the climb's time).
ARRIVAL_SLACK_S = 20.0
#: A released vehicle's exclusion radius grows by this [m]: it flies no validated intent.
RELEASED_MARGIN_M = 5.0


class AirspaceMixin:
    """Traffic, taken columns and circles, parked vehicles and arriving goals."""

    def _traffic(self) -> traffic_model.Traffic:
        """Aircraft the autonomy does not steer, from their estimates at vehicle time:
        released vehicles, the fleet's own vehicles still climbing to their route
        (:attr:`Craft.traffic`), and ADS-B aircraft. (The climbs were missing:
        rush-hour-20 as QuadPlanes lost separation between a vehicle leaving on its route
        and one climbing 36 m from it.)"""
        rows = [i for i, c in enumerate(self.crafts) if c.traffic]
        states, radius, ids = [], [], []
        for i in rows:
            est = self.estimator.state(i, self.t)
            if est is None or est[1]:  # never heard, or stale: nothing to predict from
                continue
            states.append(est[0])
            radius.append(float(self.routes.radius[i]) + RELEASED_MARGIN_M)
            ids.append(f"sysid {self.crafts[i].sysid} ({self.crafts[i].phase.value})")
        released = traffic_model.from_states(np.array(states), np.array(radius), tuple(ids)) \
            if states else traffic_model.Traffic.none()
        return traffic_model.join(released, self.adsb.traffic(self.t))

    def _taken(self) -> list[tuple[arrival.Hold, float]]:
        """The holding circles and landing columns of the vehicles still in the air (a
        vehicle landed and disarmed gives its column back: a departure next to it may go),
        and the columns of the vertical climbs under way (a vehicle arriving next to one
        holds instead of landing through it)."""
        taken = [h for j, h in self.holds.items()
                 if self.crafts[j].armed or self.crafts[j].rel_alt > 1.0]
        for j, c in enumerate(self.crafts):
            if c.phase is Phase.CLIMBING and c.vertical:
                start = self.routes.waypoints[j, 0]
                top = np.array([start[0], start[1], float(self.routes.altitude[j])])
                taken.append((arrival.Hold(top, 0.0, floor=0.0), float(self.routes.radius[j])))
        return taken

    def _parked(self) -> list[tuple[arrival.Hold, float]]:
        """Columns over the vehicles still on the ground at their starts (waiting to take
        off, or not launched): a vehicle arriving there holds instead of landing on one
        (rush-hour-20 pairs each start at the other's goal)."""
        r = self.routes
        # one that may still take off takes its climb's column; one that never will, the
        # ground it stands on
        return [(arrival.Hold(np.r_[r.waypoints[j, 0, :2], float(
            r.radius[j] if c.phase is Phase.REFUSED else r.altitude[j])], 0.0, floor=0.0),
                 float(r.radius[j]))
                for j, c in enumerate(self.crafts)
                if c.phase in (Phase.CONNECTING, Phase.READY, Phase.REFUSED)]

    def _arriving(self, i: int, within_s: float, waiting: bool = False
                  ) -> list[tuple[arrival.Hold, float]]:
        """Goal columns of the other vehicles still to reach their goals that reach them
        within ``within_s`` [s] plus ARRIVAL_SLACK_S (:func:`arrival.arriving_columns`): en
        route from their estimates, the others (waiting or climbing) from their starts. A
        vehicle on the ground counts once it is heard and while its link is up, and, for a
        vehicle ``waiting`` to take off itself, only when it goes first (departure time, then
        mission order): two vehicles each starting under the other's goal (rush-hour-20's
        pairs) otherwise waited for each other for ever over a lossy link."""
        r = self.routes
        rows, here = [], []
        for j, c in enumerate(self.crafts):
            if j == i or c.phase not in (Phase.READY, Phase.CLIMBING, Phase.ENROUTE):
                continue
            if c.phase is Phase.READY and (c.lost or (
                    waiting and (r.departure[j], j) > (r.departure[i], i))):
                continue
            est = self.estimator.state(j, self.t) if c.phase is Phase.ENROUTE else None
            rows.append(j)
            here.append(r.waypoints[j, 0, :2] if est is None else est[0][:2])
        if not rows:
            return []
        v = np.array(rows)
        legs = np.where([self.crafts[j].phase is Phase.ENROUTE for j in rows], self.legs[v], 0)
        left = arrival.remaining_route_m(r.waypoints[v], r.n_waypoints[v], legs, np.array(here))
        return arrival.arriving_columns(r.waypoints[v, r.n_waypoints[v] - 1, :2],
                                        r.altitude[v], r.radius[v], left, r.cruise_speed[v],
                                        within_s + ARRIVAL_SLACK_S)

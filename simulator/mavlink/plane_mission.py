"""AUTO missions on a simulated ArduPlane (plain and QuadPlane): which items it flies and how
(take-off climbs, one route of position items up to a landing, RTL or unlimited loiter, VTOL
landings), MISSION_ITEM_REACHED, and what it does at the end of a route.

Sources: ``ArduPlane/commands_logic.cpp`` (``start_command``, ``verify_command``),
``ArduPlane/quadplane.cpp`` (``is_vtol_takeoff``, ``is_vtol_land``), ``ArduPlane/mode_rtl.cpp``;
summarised in ``shared/reference/ardupilot.md`` §2-§4.
"""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.codec import PlaneMode as M
from simulator.mavlink import downlink
from simulator.mavlink.plane_flight import PlaneFlight

A = mav
NAV_POSITION_ITEMS = (A.MAV_CMD_NAV_WAYPOINT, A.MAV_CMD_NAV_LOITER_UNLIM,
                      A.MAV_CMD_NAV_LOITER_TIME, A.MAV_CMD_NAV_LOITER_TURNS,
                      A.MAV_CMD_NAV_LOITER_TO_ALT)
TAKEOFF_ITEMS = (A.MAV_CMD_NAV_TAKEOFF, A.MAV_CMD_NAV_VTOL_TAKEOFF)
LAND_ITEMS = (A.MAV_CMD_NAV_LAND, A.MAV_CMD_NAV_VTOL_LAND)


class PlaneMission(PlaneFlight):
    """ArduPlane's AUTO missions (the mode changes they make are the
    :class:`simulator.mavlink.plane.PlaneAutopilot`'s)."""

    # -- missions --------------------------------------------------------------------------------

    def fly_mission(self, start_seq: int) -> None:
        """AUTO from item ``start_seq``: a take-off item climbs (vertically on a QuadPlane:
        NAV_VTOL_TAKEOFF, and NAV_TAKEOFF unless Q_OPTIONS bit 0); the position items after it
        are flown as one route up to a landing, RTL or unlimited loiter."""
        items = self.mission
        seq = start_seq
        while seq < len(items) and items[seq].command not in (
                *NAV_POSITION_ITEMS, *TAKEOFF_ITEMS, *LAND_ITEMS,
                A.MAV_CMD_NAV_RETURN_TO_LAUNCH):
            seq += 1  # DO_* items: nothing to fly
        if seq >= len(items):
            self.route_items = []
            if self.flying:
                self.loiter_here()
            return
        item = items[seq]
        self.mission_current = seq
        if item.command in TAKEOFF_ITEMS:
            rel = item.alt_enu - self.home[2] if item.alt_enu is not None else \
                self.p("TKOFF_ALT")
            top = self.home[2] + rel
            self.auto_item = seq
            vertical = self.quadplane and (item.command == A.MAV_CMD_NAV_VTOL_TAKEOFF or
                                           not int(self.p("Q_OPTIONS")) & 1)
            if vertical:
                self.start_vtol_takeoff(top)
            elif item.command == A.MAV_CMD_NAV_TAKEOFF:
                if not self.flying:
                    self.air.launch(self.i)
                self.takeoff_alt, self.takeoff_stage = top, True
                self.straight_ahead(top)
            return
        if item.command == A.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self.set_mode(M.RTL, 0.0)
            return
        pts, seqs = [self.position], []
        for it in items[seq:]:
            if it.command in (*NAV_POSITION_ITEMS, *LAND_ITEMS) and it.position_enu is not None:
                p = np.array(it.position_enu, float)
                if it.command in LAND_ITEMS and self._vtol_land(it.command):
                    p[2] = pts[-1][2]  # a VTOL landing: there at height, then straight down
                pts.append(p)
                seqs.append(it.seq)
            if it.command in (*LAND_ITEMS, A.MAV_CMD_NAV_RETURN_TO_LAUNCH,
                              A.MAV_CMD_NAV_LOITER_UNLIM, *TAKEOFF_ITEMS):
                break
        if not seqs:
            self.loiter_here()
            return
        route = np.array(pts)
        self.air.set_route(self.i, route, float(route[1, 2]), self.cruise())
        self.air.waypoints[self.i, :len(route), 2] = route[:, 2]
        self.route_items = seqs
        self.last_leg = 0
        self.mission_current = seqs[0]

    def _vtol_land(self, command: int) -> bool:
        """``QuadPlane::is_vtol_land``: NAV_VTOL_LAND, and NAV_LAND on a QuadPlane unless
        Q_OPTIONS bit 2."""
        return self.quadplane and (command == A.MAV_CMD_NAV_VTOL_LAND or
                                   not int(self.p("Q_OPTIONS")) & 4)

    def _next_nav_item(self, seq: int) -> int | None:
        """The MAV_CMD of the first navigation item from ``seq`` on (None: none)."""
        for it in self.mission[seq:]:
            if it.command in (*NAV_POSITION_ITEMS, *TAKEOFF_ITEMS, *LAND_ITEMS,
                              A.MAV_CMD_NAV_RETURN_TO_LAUNCH):
                return it.command
        return None

    def current_item(self) -> int | None:
        """The MAV_CMD of the mission item being flown (None outside the mission)."""
        k = self.mission_current
        return self.mission[k].command if 0 <= k < len(self.mission) else None

    def _mission_item_done(self, now: float) -> None:
        """The AUTO take-off item finished: MISSION_ITEM_REACHED and on to the next item."""
        seq, self.auto_item = self.auto_item, None
        self.outbox.append(downlink.mission_item_reached(seq))
        self.fly_mission(seq + 1)

    def route_done(self, now: float) -> list:
        """The vehicle reached the end of its route (not a loiter circle)."""
        if self.landing:
            return []
        if self.mode == M.AUTO and self.route_items:
            last = self.route_items[-1]
            msgs = [downlink.mission_item_reached(last)]
            item = self.mission[last]
            self.route_items = []
            if item.command in LAND_ITEMS:
                if self._vtol_land(item.command):
                    self.start_vtol_landing(item.position_enu)
                else:
                    self.fixed_wing_landing()
            elif item.command == A.MAV_CMD_NAV_LOITER_UNLIM or len(self.mission) <= last + 1:
                self.loiter_here(item.position_enu)
            else:
                self.fly_mission(last + 1)
            return msgs
        if self.mode in (M.RTL, M.QRTL):
            if self.vtol_land_after:
                self.vtol_land_after = False
                self.start_vtol_landing(self.home)
            else:
                self.loiter_here(self.home, self.home[2] + self.p("RTL_ALTITUDE"),
                                 abs(self.p("RTL_RADIUS")) or None)
        elif self.mode == M.GUIDED and self.guided_target is not None:
            return []  # GUIDED circles its target from the start (fly_to)
        else:
            self.loiter_here()
        return []

"""ArduPlane on the wire, plain (Q_ENABLE=0) and QuadPlane (Q_ENABLE=1): its modes, the
commands and setpoints it accepts (with ArduPlane's MAV_RESULT for each refusal), take-off,
guided flight, loitering, landing, RTL, AUTO missions and the long GCS failsafe.

Sources: ``ArduPlane/GCS_MAVLink_Plane.cpp`` (``handle_command_int_packet``,
``handle_command_int_do_reposition``, ``handle_set_position_target_global_int``,
``handle_set_position_target_local_ned``), ``ArduPlane/commands_logic.cpp``
(``Plane::do_change_speed``), ``ArduPlane/mode_takeoff.cpp`` (``ModeTakeoff::update``),
``ArduPlane/mode_guided.cpp``, ``ArduPlane/mode.cpp`` (``Mode::enter``), ``ArduPlane/events.cpp``
(``failsafe_long_on_event``), ``ArduPlane/quadplane.cpp`` (``do_user_takeoff``,
``handle_do_vtol_transition``); summarised in ``shared/reference/ardupilot.md`` §2-§4.

Split by concern: the manoeuvres are in :mod:`.plane_flight`, the commands and setpoints in
:mod:`.plane_commands`, AUTO missions in :mod:`.plane_mission`; here the modes, the timers, the
long GCS failsafe and parameter changes.
"""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion import model
from companion.mavlink.codec import PlaneMode as M
from companion.mavlink.parameters import to_model
from simulator.mavlink import downlink
from simulator.mavlink.plane_commands import PlaneCommands
from simulator.mavlink.plane_mission import LAND_ITEMS, TAKEOFF_ITEMS, PlaneMission

A = mav
#: Modes a pilot flies with the sticks; with no RC input the simulated plane holds its heading
#: and altitude (the stick-free behaviour of FBWB/CRUISE; MANUAL/FBWA in trim do about that).
PILOT_MODES = (M.MANUAL, M.STABILIZE, M.TRAINING, M.ACRO, M.FBWA, M.FBWB, M.CRUISE, M.AUTOTUNE)
#: VTOL modes that hold position on the rotors (no sticks: QSTABILIZE/QACRO in trim hover too).
HOVER_MODES = (M.QSTABILIZE, M.QHOVER, M.QLOITER, M.QACRO, M.QAUTOTUNE)
#: Modes in which a GCS loss with FS_LONG_ACTN=0 changes nothing (``failsafe_long_on_event``).
CONTINUE_MODES = (M.GUIDED, M.AVOID_ADSB, M.AUTO)
NO_ACTION_MODES = (M.QLAND, M.QRTL, M.LOITER_ALT_QLAND, M.AUTOLAND)
#: On its GUIDED circle within this of the radius: the loiter has started [m].
REACHED_M = 5.0
TAKEOFF_TOLERANCE_M = 2.0  # the takeoff stage ends within 2 m of TKOFF_ALT (ModeTakeoff::update)


class PlaneAutopilot(PlaneCommands, PlaneMission):
    """ArduPlane; a QuadPlane when its frame is :attr:`Frame.QUADPLANE` (Q_ENABLE=1)."""

    modes = M
    boot_mode = M.MANUAL

    # -- modes -----------------------------------------------------------------------------------

    def set_mode(self, mode: M, now: float) -> bool:
        """Enter ``mode`` (``Plane::set_mode``, ``Mode::enter``): a DO_CHANGE_SPEED override,
        a GUIDED_CHANGE_ALTITUDE and a pending long failsafe do not survive a mode change."""
        if not self.selectable(mode):
            return False  # a Q mode on a plain plane (Q_ENABLE=0), or INITIALISING
        self.mode = mode
        self.new_airspeed = None
        self.alt_override = None
        self.failsafe_pending = False
        self.guided_radius = None
        self.vtol_land_after = False
        self.auto_item = None
        self.route_items = []
        if not self.flying:
            self.takeoff_stage = self.vtol_takeoff = False
            self.landing = False
            return True  # TAKEOFF/AUTO start from frame_tick once armed
        if self.takeoff_stage and not (mode == M.TAKEOFF and not self.vtol_takeoff):
            self.takeoff_stage = self.vtol_takeoff = False
        self.landing = False
        if mode in (M.LOITER, M.CIRCLE):
            self.loiter_here()
        elif mode == M.RTL:
            # ``ModeRTL``: home at RTL_ALTITUDE, then circle it (route_done)
            self.air.set_route(self.i, np.stack([self.position, self.home]),
                               self.home[2] + self.p("RTL_ALTITUDE"), self.cruise())
        elif mode == M.AUTO:
            self.fly_mission(max(self.mission_current, 1))
        elif mode == M.GUIDED:
            # ``ModeGuided::_enter``: the target is where it is, radius back to WP_LOITER_RAD;
            # a QuadPlane hovering after its VTOL climb keeps hovering there
            self.guided_target = None
            if self.hovering:
                self.hover(self.position, self.position[2])
            else:
                self.loiter_here()
        elif mode == M.TAKEOFF:
            # already flying: just climb to TKOFF_ALT and loiter (``ModeTakeoff::update``)
            self.loiter_here(altitude=max(self.position[2], self.home[2] + self.p("TKOFF_ALT")))
        elif mode in PILOT_MODES:
            self.straight_ahead()
        elif mode in HOVER_MODES:
            self.hover(self.stop_point(), self.position[2])
        elif mode == M.QLAND:
            self.start_vtol_landing()
        elif mode == M.QRTL:
            self.vtol_return(self.p("Q_RTL_ALT"))
        elif mode == M.LOITER_ALT_QLAND:
            # loiter down to Q_RTL_ALT, then QLAND (``ModeLoiterAltQLand``)
            if self.hovering:
                self.start_vtol_landing()
            else:
                self.loiter_here(altitude=self.home[2] + self.p("Q_RTL_ALT"))
                self.vtol_land_after = True
        return True

    def vtol_return(self, rtl_alt: float) -> None:
        """QRTL: fixed-wing home when far, then a VTOL descent over home (``ModeQRTL``)."""
        far = np.linalg.norm(self.position[:2] - self.home[:2]) > 2 * abs(self.p("WP_LOITER_RAD"))
        if far and not self.hovering:
            self.air.set_route(self.i, np.stack([self.position, self.home]),
                               self.home[2] + max(rtl_alt, self.p("RTL_ALTITUDE")),
                               self.cruise())
            self.vtol_land_after = True
        else:
            self.start_vtol_landing(self.home)

    # -- timers ----------------------------------------------------------------------------------

    def frame_tick(self, now: float) -> None:
        if not self.flying:
            if self.armed and not self.crashed and self.mode == M.TAKEOFF:
                self.start_takeoff()
            elif self.armed and not self.crashed and self.mode == M.AUTO and \
                    self._next_nav_item(max(self.mission_current, 1)) in TAKEOFF_ITEMS:
                self.fly_mission(max(self.mission_current, 1))  # AUTO starts with a take-off
            return
        z = float(self.air.state[self.i, model.Z])
        if self.takeoff_stage and self.takeoff_alt is not None:
            done = z >= self.takeoff_alt - (1.0 if self.vtol_takeoff else TAKEOFF_TOLERANCE_M)
            far = self.takeoff_centre is not None and self.mode == M.TAKEOFF and \
                np.linalg.norm(self.position[:2] - self.home[:2]) >= self.p("TKOFF_DIST")
            if done or far:
                self._takeoff_done(now)
        if self.vtol_land_after and self.mode == M.LOITER_ALT_QLAND and \
                z <= self.home[2] + self.p("Q_RTL_ALT") + 1.0:
            self.vtol_land_after = False
            self.set_mode(M.QLAND, now)
        self.mission_progress()
        self._guided_progress()
        if self.mode == M.AUTO and self.route_items and not self.landing and \
                not self.quadplane and self.current_item() in LAND_ITEMS:
            self.landing = True  # the LAND flight stage starts with the approach to NAV_LAND
        if self.landing and z <= self.home[2] + 0.3:
            self.touch_down(self.home[2])

    def _guided_progress(self) -> None:
        """GUIDED: the loiter round the target starts once the plane is on its circle
        (``Plane::update_loiter``: MISSION_ITEM_REACHED(0); with Q_GUIDED_MODE a QuadPlane
        then hovers over the point, ``quadplane.guided_start``)."""
        g = self.guided_target
        if self.mode != M.GUIDED or g is None or self.guided_reached or self.landing:
            return
        radius = float(self.air.loiter_radius[self.i])
        if np.linalg.norm(self.position[:2] - g.position_enu[:2]) > radius + REACHED_M:
            return
        self.guided_reached = True
        if self.quadplane and self.p("Q_GUIDED_MODE") >= 1:
            self.hover(g.position_enu, float(g.position_enu[2]))
        self.outbox.append(downlink.mission_item_reached(0))

    def _takeoff_done(self, now: float) -> None:
        top = self.takeoff_alt
        self.takeoff_stage = False
        vtol, self.vtol_takeoff = self.vtol_takeoff, False
        if self.mode == M.AUTO and self.auto_item is not None:
            self._mission_item_done(now)
        elif vtol:
            self.hover(self.position, top)  # GUIDED: hover there (VTOL loiter)
        else:
            self.say(A.MAV_SEVERITY_INFO, "Takeoff complete")
            self.loiter_here(self.takeoff_centre, top)
        if self.failsafe_pending:  # the long failsafe waited for the take-off to end
            self.failsafe_pending = False
            self._long_failsafe_action(now)

    # -- GCS failsafe ----------------------------------------------------------------------------

    def gcs_failsafe_enabled(self) -> bool:
        """FS_GCS_ENABL (``Plane::check_long_failsafe``): 0 off (default), 1 heartbeat, 2
        heartbeat or RADIO_STATUS, 3 heartbeat in AUTO only; never during a landing."""
        enabled = int(self.p("FS_GCS_ENABL"))
        if enabled == 3:
            enabled = 1 if self.mode == M.AUTO else 0
        return enabled in (1, 2) and not self.landing

    def gcs_timeout(self) -> float:
        return self.p("FS_LONG_TIMEOUT")

    def on_gcs_lost(self, now: float) -> None:
        """``Plane::failsafe_long_on_event``: the action by mode and FS_LONG_ACTN; during the
        TAKEOFF stage it waits (unless glide or parachute) for the climb to end."""
        self.say(A.MAV_SEVERITY_WARNING, "Failsafe. Long event on: type=GCS")
        action = int(self.p("FS_LONG_ACTN"))
        if self.takeoff_stage and self.mode == M.TAKEOFF and action not in (2, 3):
            self.failsafe_pending = True
            return
        self._long_failsafe_action(now)

    def _long_failsafe_action(self, now: float) -> None:
        action = int(self.p("FS_LONG_ACTN"))
        mode = self.mode
        if mode in NO_ACTION_MODES or not self.flying:
            return
        if mode in HOVER_MODES:
            self.set_mode(M.QLAND, now)
            return
        if mode == M.RTL:
            if action == 4:
                self.set_mode(M.AUTO, now)
            return
        if mode == M.AUTO and self.landing:
            return  # a landing sequence continues
        if mode == M.AUTO and self.vtol_takeoff:
            self.set_mode(M.QLAND, now)
            return
        if mode in CONTINUE_MODES and action == 0:
            return  # FS_LONG_ACTN 0: carry on in GUIDED/AUTO
        target = {2: M.FBWA, 3: M.FBWA, 4: M.AUTO}.get(action, M.RTL)
        self.set_mode(target, now)

    # -- parameters ------------------------------------------------------------------------------

    def apply_param(self, name: str, value: float) -> None:
        row = self.air.params[self.i]
        mapped = to_model(name, value)  # (model column, value in model units)
        if mapped is not None:
            row[mapped[0]] = mapped[1]
        elif name == "AIRSPEED_CRUISE" and self.flying:
            self.air.speed_ref[self.i] = self.cruise()

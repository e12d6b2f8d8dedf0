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
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion import model
from companion.mavlink.codec import PlaneMode as M
from companion.mavlink.frames import Frame
from companion.mavlink.parameters import to_model
from simulator.mavlink import downlink, uplink
from simulator.mavlink.autopilot import Autopilot

A = mav
#: Modes a pilot flies with the sticks; with no RC input the simulated plane holds its heading
#: and altitude (the stick-free behaviour of FBWB/CRUISE; MANUAL/FBWA in trim do about that).
PILOT_MODES = (M.MANUAL, M.STABILIZE, M.TRAINING, M.ACRO, M.FBWA, M.FBWB, M.CRUISE, M.AUTOTUNE)
#: VTOL modes that hold position on the rotors (no sticks: QSTABILIZE/QACRO in trim hover too).
HOVER_MODES = (M.QSTABILIZE, M.QHOVER, M.QLOITER, M.QACRO, M.QAUTOTUNE)
#: Modes in which DO_CHANGE_SPEED is taken (``Plane::do_change_speed`` via
#: ``handle_command_int_packet``: GUIDED, AVOID_ADSB, AUTO).
SPEED_MODES = (M.GUIDED, M.AVOID_ADSB, M.AUTO)
#: Modes in which a GCS loss with FS_LONG_ACTN=0 changes nothing (``failsafe_long_on_event``).
CONTINUE_MODES = (M.GUIDED, M.AVOID_ADSB, M.AUTO)
NO_ACTION_MODES = (M.QLAND, M.QRTL, M.LOITER_ALT_QLAND, M.AUTOLAND)
#: TKOFF_LVL_PITCH default [deg]: the climb angle of a TAKEOFF-mode departure.
#: A loiter radius of at most 1 m means this (``LOITER_RADIUS_DEFAULT``, ArduPlane defines.h).
LOITER_RADIUS_DEFAULT_M = 60.0
#: On its GUIDED circle within this of the radius: the loiter has started [m].
REACHED_M = 5.0
TAKEOFF_TOLERANCE_M = 2.0  # the takeoff stage ends within 2 m of TKOFF_ALT (ModeTakeoff::update)
NAV_POSITION_ITEMS = (A.MAV_CMD_NAV_WAYPOINT, A.MAV_CMD_NAV_LOITER_UNLIM,
                      A.MAV_CMD_NAV_LOITER_TIME, A.MAV_CMD_NAV_LOITER_TURNS,
                      A.MAV_CMD_NAV_LOITER_TO_ALT)
TAKEOFF_ITEMS = (A.MAV_CMD_NAV_TAKEOFF, A.MAV_CMD_NAV_VTOL_TAKEOFF)
LAND_ITEMS = (A.MAV_CMD_NAV_LAND, A.MAV_CMD_NAV_VTOL_LAND)


def _ahead(p: np.ndarray, heading: float, distance: float) -> np.ndarray:
    """(3,) the point ``distance`` [m] from ``p`` along compass ``heading`` [rad], same z."""
    return p + distance * np.array([math.sin(heading), math.cos(heading), 0.0])


class PlaneAutopilot(Autopilot):
    """ArduPlane; a QuadPlane when its frame is :attr:`Frame.QUADPLANE` (Q_ENABLE=1)."""

    modes = M
    boot_mode = M.MANUAL

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.takeoff_stage = False  # ModeTakeoff's TAKEOFF flight stage (or an AUTO take-off)
        self.takeoff_alt: float | None = None  # [m ENU] end of the take-off climb
        self.takeoff_centre: np.ndarray | None = None  # loiter point after a TAKEOFF departure
        self.vtol_takeoff = False  # QuadPlane vertical climb (GUIDED NAV_TAKEOFF or AUTO item)
        self.failsafe_pending = False  # long failsafe waiting for the take-off stage to end
        self.new_airspeed: float | None = None  # DO_CHANGE_SPEED override [m/s]
        self.alt_override: float | None = None  # GUIDED_CHANGE_ALTITUDE target [m ENU]
        self.guided_radius: float | None = None  # DO_REPOSITION param3 [m]
        self.guided_reached = False  # the GUIDED loiter has started (MISSION_ITEM_REACHED)
        self.vtol_land_after: bool = False  # QRTL / LOITER_ALT_QLAND: descend when there
        self.auto_item: int | None = None  # the AUTO item being flown (take-off or landing)

    @property
    def quadplane(self) -> bool:
        return self.frame is Frame.QUADPLANE

    def cruise(self) -> float:
        return self.new_airspeed if self.new_airspeed is not None else self.p("AIRSPEED_CRUISE")

    def landed_state(self) -> int:
        if self.flying and self.takeoff_stage:
            return A.MAV_LANDED_STATE_TAKEOFF
        return super().landed_state()

    # -- flying ----------------------------------------------------------------------------------

    def loiter_here(self, centre: np.ndarray | None = None, altitude: float | None = None,
                    radius: float | None = None) -> None:
        """Circle ``centre`` (default: here) at ``radius`` (default WP_LOITER_RAD) in fixed-wing
        flight (``Plane::update_loiter``); a QuadPlane in VTOL flight transitions first."""
        c = self.position if centre is None else np.asarray(centre, float)
        alt = self.position[2] if altitude is None else altitude
        r = abs(self.p("WP_LOITER_RAD")) if radius is None else radius
        self.air.loiter(self.i, c, r, alt, self.cruise())

    def hover(self, xy: np.ndarray, altitude: float) -> None:
        """VTOL flight to ``xy`` (ENU [m]) at Q_WP_SPEED, vertically to ``altitude`` [m] at
        Q_WP_SPEED_UP / Q_WP_SPEED_DN (``QuadPlane`` position controller, Q_ prefixed AC_WPNav)."""
        self.air.hover_at(self.i, xy, altitude, self.p("Q_WP_SPEED_UP") / 100.0,
                          self.p("Q_WP_SPEED_DN") / 100.0, self.p("Q_WP_SPEED") / 100.0)

    def stop_point(self) -> np.ndarray:
        """Where a QuadPlane stops on its rotors from forward flight: v²/(2 Q_TRANS_DECEL)
        ahead (``QuadPlane::stopping_distance``)."""
        p = self.position
        if self.hovering:
            return p
        v = float(self.air.state[self.i, model.V])
        return _ahead(p, float(self.air.state[self.i, model.PSI]),
                      v * v / (2.0 * self.p("Q_TRANS_DECEL")))

    def start_vtol_landing(self, centre: np.ndarray | None = None) -> None:
        """QLAND: stop on the rotors (or over ``centre``), then descend vertically to the ground
        at Q_WP_SPEED_DN / Q_LAND_SPEED (``QuadPlane::init_qland``,
        ``vtol_position_controller``)."""
        c = self.stop_point() if centre is None else np.asarray(centre, float)
        self.hover(c, self.home[2] - 1.0)
        self.landing = True

    def straight_ahead(self, altitude: float | None = None) -> None:
        """Hold the current heading and altitude (stick-free pilot modes)."""
        psi = float(self.air.state[self.i, model.PSI])
        p = self.position
        self.air.set_route(self.i, np.stack([p, _ahead(p, psi, 5000.0)]),
                           p[2] if altitude is None else altitude, self.cruise())

    def fly_to(self, target: np.ndarray, radius: float | None = None) -> None:
        """GUIDED to ``target``: circle it at ``radius`` (default WP_LOITER_RAD) from the start.

        ``Plane::set_guided_WP`` turns cross-track off, and GUIDED then runs
        ``Plane::update_loiter``, which with cross-track off always calls
        ``AP_L1_Control::update_loiter``: outside the circle the L1 capture heads for it,
        inside it the plane turns out onto it (a target nearer than the loiter radius is
        circled, not reached). MISSION_ITEM_REACHED(0) comes once the circle is reached
        (``reached_loiter_target``: see :meth:`frame_tick`)."""
        target = np.asarray(target, float)
        self.guided_target = uplink.Target(target, loiter_radius=radius)
        self.guided_reached = False
        alt = float(target[2]) if self.alt_override is None else self.alt_override
        r = abs(self.p("WP_LOITER_RAD")) if radius is None else radius
        self.air.loiter(self.i, target, r if r > 1.0 else LOITER_RADIUS_DEFAULT_M, alt,
                        self.cruise())

    def start_takeoff(self) -> None:
        """TAKEOFF mode on the ground (``ModeTakeoff::update``): climb along the heading it has
        on entry to TKOFF_ALT, at most TKOFF_DIST, then loiter round the point TKOFF_DIST
        along that bearing."""
        self.air.launch(self.i)
        psi = float(self.air.state[self.i, model.PSI])
        self.takeoff_alt = self.home[2] + self.p("TKOFF_ALT")
        self.takeoff_centre = _ahead(self.position, psi, self.p("TKOFF_DIST"))
        self.takeoff_stage = True
        self.air.set_route(self.i, np.stack([self.position, _ahead(self.position, psi, 5000.0)]),
                           self.takeoff_alt, self.cruise())

    def start_vtol_takeoff(self, top: float) -> None:
        """Straight up on the rotors to ``top`` [m ENU] (``QuadPlane::do_user_takeoff``)."""
        self.air.launch(self.i)
        self.takeoff_alt = top
        self.hover(self.position, top)
        self.vtol_takeoff = True
        self.takeoff_stage = True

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

    # -- commands --------------------------------------------------------------------------------

    def frame_command(self, msg, now, as_int):
        c = msg.command
        if c == A.MAV_CMD_NAV_TAKEOFF:
            return self._user_takeoff(msg, as_int)
        if c in (A.MAV_CMD_NAV_LOITER_UNLIM, A.MAV_CMD_NAV_RETURN_TO_LAUNCH,
                 A.MAV_CMD_MISSION_START):
            mode = {A.MAV_CMD_NAV_LOITER_UNLIM: M.LOITER, A.MAV_CMD_NAV_RETURN_TO_LAUNCH: M.RTL,
                    A.MAV_CMD_MISSION_START: M.AUTO}[c]
            return A.MAV_RESULT_ACCEPTED if self.set_mode(mode, now) else A.MAV_RESULT_FAILED
        if c == A.MAV_CMD_DO_REPOSITION:
            return self._reposition(msg, now)
        if c == A.MAV_CMD_DO_CHANGE_SPEED:
            return self._change_speed(msg)
        if c == A.MAV_CMD_DO_CHANGE_ALTITUDE:
            return self._change_altitude(msg)
        if c in (A.MAV_CMD_GUIDED_CHANGE_SPEED, A.MAV_CMD_GUIDED_CHANGE_ALTITUDE,
                 A.MAV_CMD_GUIDED_CHANGE_HEADING):
            return self._guided_slew(msg, as_int)
        if c == A.MAV_CMD_DO_LAND_START:
            return self._land_start(now)
        if c == A.MAV_CMD_DO_VTOL_TRANSITION:
            return self._vtol_transition(msg)
        # NAV_LAND / NAV_VTOL_LAND / NAV_VTOL_TAKEOFF are mission items only: UNSUPPORTED
        return None

    def _user_takeoff(self, msg, as_int) -> int:
        """NAV_TAKEOFF (``GCS_MAVLINK_Plane::handle_command_MAV_CMD_NAV_TAKEOFF``,
        ``QuadPlane::do_user_takeoff``): QuadPlanes only (else FAILED); COMMAND_INT must be
        LOCAL_OFFSET_NED with z = −climb (else DENIED); GUIDED, armed and on the ground, else
        FAILED; climbs from the current altitude."""
        if as_int is not None:
            if msg.frame != A.MAV_FRAME_LOCAL_OFFSET_NED:
                return A.MAV_RESULT_DENIED
            climb = -float(msg.z)
        else:
            climb = float(msg.param7)
        if not self.quadplane:
            return A.MAV_RESULT_FAILED
        if self.mode != M.GUIDED:
            self.say(A.MAV_SEVERITY_INFO, "User Takeoff only in GUIDED mode")
            return A.MAV_RESULT_FAILED
        if not self.armed:
            self.say(A.MAV_SEVERITY_INFO, "Must be armed for takeoff")
            return A.MAV_RESULT_FAILED
        if self.flying:
            self.say(A.MAV_SEVERITY_INFO, "Already flying - no takeoff")
            return A.MAV_RESULT_FAILED
        if not (math.isfinite(climb) and climb > 0):
            return A.MAV_RESULT_FAILED
        self.start_vtol_takeoff(self.position[2] + climb)
        return A.MAV_RESULT_ACCEPTED

    def _reposition(self, msg, now) -> int:
        """DO_REPOSITION (``handle_command_int_do_reposition``): a location that needs
        sanitising (lat = lon = 0, relative altitude 0) or cannot be read → DENIED; not in
        GUIDED without the CHANGE_MODE flag → FAILED; param1 (speed) ignored; param3 > 0 the
        loiter radius."""
        decoded = uplink.decode_reposition(msg, self.geo, self.home_alt)
        relative = msg.frame in (A.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                 A.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
        if decoded is None or (msg.x == 0 and msg.y == 0) or (relative and msg.z == 0):
            return A.MAV_RESULT_DENIED
        target, _speed, change_mode = decoded
        if self.mode != M.GUIDED:
            if not change_mode:
                return A.MAV_RESULT_FAILED
            self.set_mode(M.GUIDED, now)
        if not self.flying:
            return A.MAV_RESULT_ACCEPTED  # the target is stored; GUIDED does not take off
        # ``Plane::set_guided_WP`` ends a QuadPlane's guided take-off and its VTOL hover
        self.vtol_takeoff = self.takeoff_stage = False
        if target.loiter_radius is not None:
            self.guided_radius = target.loiter_radius
        self.fly_to(target.position_enu, self.guided_radius)
        return A.MAV_RESULT_ACCEPTED

    def _change_speed(self, msg) -> int:
        """``Plane::do_change_speed``: GUIDED/AVOID_ADSB/AUTO only, else FAILED; airspeed −2 =
        back to AIRSPEED_CRUISE, otherwise within [AIRSPEED_MIN, AIRSPEED_MAX] or FAILED; type 1
        (ground speed) sets MIN_GROUNDSPEED."""
        if self.mode not in SPEED_MODES:
            return A.MAV_RESULT_FAILED
        kind, speed = msg.param1, float(msg.param2)
        if kind == 1:  # SPEED_TYPE_GROUNDSPEED
            if not (math.isfinite(speed) and speed >= 0):
                return A.MAV_RESULT_FAILED
            self.params["MIN_GROUNDSPEED"].value = speed
            return A.MAV_RESULT_ACCEPTED
        if kind != 0:
            return A.MAV_RESULT_FAILED
        if speed == -2:
            self.new_airspeed = None
        elif math.isfinite(speed) and self.p("AIRSPEED_MIN") <= speed <= self.p("AIRSPEED_MAX"):
            self.new_airspeed = speed
        else:
            return A.MAV_RESULT_FAILED
        self.air.speed_ref[self.i] = self.cruise()
        return A.MAV_RESULT_ACCEPTED

    def _retarget_altitude(self, alt_enu: float) -> None:
        """The next waypoint's altitude changes (the route being flown)."""
        self.air.alt_ref[self.i] = alt_enu
        self.air.waypoints[self.i, int(self.air.leg[self.i]) + 1:, 2] = alt_enu

    def _frame_altitude(self, alt: float, frame: int) -> float | None:
        """An altitude in a MAV_FRAME to local z [m]; None for a frame that is not a location
        frame (``mavlink_coordinate_frame_to_location_alt_frame``)."""
        if not math.isfinite(alt):
            return None
        if frame in (A.MAV_FRAME_GLOBAL, A.MAV_FRAME_GLOBAL_INT):
            return alt - self.geo.alt0
        if frame in (A.MAV_FRAME_GLOBAL_RELATIVE_ALT, A.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                     A.MAV_FRAME_GLOBAL_TERRAIN_ALT, A.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT):
            return self.home[2] + alt  # no terrain database: terrain frames as above home
        return None

    def _change_altitude(self, msg) -> int:
        """DO_CHANGE_ALTITUDE (``handle_command_int_packet``): any mode, param1 altitude in the
        param2 frame (not a location frame → DENIED)."""
        alt = self._frame_altitude(float(msg.param1), int(msg.param2)
                                   if math.isfinite(msg.param2) else -1)
        if alt is None:
            return A.MAV_RESULT_DENIED
        if self.flying:
            self._retarget_altitude(alt)
        return A.MAV_RESULT_ACCEPTED

    def _guided_slew(self, msg, as_int) -> int:
        """GUIDED_CHANGE_SPEED / _ALTITUDE / _HEADING
        (``handle_command_int_guided_slew_commands``): GUIDED only, else FAILED."""
        if self.mode != M.GUIDED:
            return A.MAV_RESULT_FAILED
        c = msg.command
        if c == A.MAV_CMD_GUIDED_CHANGE_SPEED:
            if msg.param1 != 0 or not (math.isfinite(msg.param2) and msg.param2 > 0):
                return A.MAV_RESULT_DENIED  # airspeed only
            self.new_airspeed = float(np.clip(msg.param2, self.p("AIRSPEED_MIN"),
                                              self.p("AIRSPEED_MAX")))
            self.air.speed_ref[self.i] = self.cruise()
            return A.MAV_RESULT_ACCEPTED
        if c == A.MAV_CMD_GUIDED_CHANGE_ALTITUDE:
            z = float(msg.z if as_int is not None else msg.param7)
            frame = msg.frame if as_int is not None else A.MAV_FRAME_GLOBAL_RELATIVE_ALT
            if z in (-1.0, 0.0):
                return A.MAV_RESULT_DENIED
            alt = self._frame_altitude(z, frame)
            if alt is None:
                return A.MAV_RESULT_DENIED
            self.alt_override = alt  # sticky until the mode changes (``update_target_altitude``)
            if self.flying:
                self._retarget_altitude(alt)
            return A.MAV_RESULT_ACCEPTED
        kind, heading = msg.param1, float(msg.param2)
        if kind == 2:  # HEADING_TYPE_DEFAULT: back to the guided target
            if self.guided_target is not None and self.flying:
                self.fly_to(self.guided_target.position_enu, self.guided_radius)
            return A.MAV_RESULT_ACCEPTED
        if kind not in (0, 1) or not (math.isfinite(heading) and 0 <= heading < 360):
            return A.MAV_RESULT_DENIED
        if self.flying:
            p = self.position
            self.air.set_route(self.i, np.stack([p, _ahead(p, math.radians(heading), 5000.0)]),
                               p[2] if self.alt_override is None else self.alt_override,
                               self.cruise())
        return A.MAV_RESULT_ACCEPTED

    def _land_start(self, now) -> int:
        """DO_LAND_START command: jump to the nearest DO_LAND_START item and fly AUTO; none →
        FAILED (``Plane::do_land_start`` via ``AP_Mission::jump_to_landing_sequence``)."""
        starts = [it for it in self.mission if it.command == A.MAV_CMD_DO_LAND_START]
        if not starts:
            return A.MAV_RESULT_FAILED
        here = self.position[:2]
        best = min(starts, key=lambda it: 0.0 if it.position_enu is None else
                   float(np.linalg.norm(it.position_enu[:2] - here)))
        self.mission_current = best.seq
        return A.MAV_RESULT_ACCEPTED if self.set_mode(M.AUTO, now) else A.MAV_RESULT_FAILED

    def _vtol_transition(self, msg) -> int:
        """DO_VTOL_TRANSITION (``QuadPlane::handle_do_vtol_transition``): a QuadPlane in AUTO
        only ("VTOL transition only in AUTO"), param1 3 = to hover, 4 = to fixed wing."""
        if not self.quadplane:
            self.say(A.MAV_SEVERITY_NOTICE, "VTOL not available")
            return A.MAV_RESULT_FAILED
        if self.mode != M.AUTO:
            self.say(A.MAV_SEVERITY_NOTICE, "VTOL transition only in AUTO")
            return A.MAV_RESULT_FAILED
        if msg.param1 == A.MAV_VTOL_STATE_MC:
            if self.flying:
                self.hover(self.stop_point(), self.position[2])
        elif msg.param1 == A.MAV_VTOL_STATE_FW:
            if self.hovering:
                self.fly_mission(max(self.mission_current, 1))
        else:
            return A.MAV_RESULT_FAILED
        return A.MAV_RESULT_ACCEPTED

    # -- setpoints -------------------------------------------------------------------------------

    def setpoint_global(self, msg, now) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT (``handle_set_position_target_global_int``): GUIDED
        only, and only its altitude counts (lat/lon, velocity and yaw are ignored); z is used
        unless Z_IGNORE; an unknown frame is reported and dropped."""
        if self.mode != M.GUIDED:
            self.ignored(msg, now, "not in GUIDED")
            return
        mask = msg.type_mask
        if ~mask & (A.POSITION_TARGET_TYPEMASK_X_IGNORE | A.POSITION_TARGET_TYPEMASK_Y_IGNORE):
            self.ignored(msg, now, "lat/lon (ArduPlane takes the altitude only)")
        elif ~mask & (A.POSITION_TARGET_TYPEMASK_VX_IGNORE | A.POSITION_TARGET_TYPEMASK_VY_IGNORE |
                      A.POSITION_TARGET_TYPEMASK_VZ_IGNORE):
            self.ignored(msg, now, "velocity (ArduPlane takes the altitude only)")
        if mask & A.POSITION_TARGET_TYPEMASK_Z_IGNORE:
            return
        if not math.isfinite(msg.alt):
            self.ignored(msg, now, "altitude not finite")
            return  # (a NaN altitude is dropped, never stored as a target)
        alt = self._frame_altitude(float(msg.alt), msg.coordinate_frame)
        if alt is None:
            self.say(A.MAV_SEVERITY_WARNING, "Invalid coord frame in SET_POSTION_TARGET_GLOBAL_INT")
            self.ignored(msg, now, "invalid frame")
            return
        if self.flying:
            self._retarget_altitude(alt)

    def setpoint_local(self, msg, now) -> None:
        """SET_POSITION_TARGET_LOCAL_NED (``handle_set_position_target_local_ned``): in GUIDED,
        only LOCAL_OFFSET_NED's z counts: the next waypoint's altitude moves by −z."""
        if self.mode != M.GUIDED or msg.coordinate_frame != A.MAV_FRAME_LOCAL_OFFSET_NED or \
                not math.isfinite(msg.z) or not self.flying:
            self.ignored(msg, now, "not in GUIDED" if self.mode != M.GUIDED else
                         "not LOCAL_OFFSET_NED" if msg.coordinate_frame !=
                         A.MAV_FRAME_LOCAL_OFFSET_NED else
                         "z not finite" if not math.isfinite(msg.z) else "on the ground")
            return
        alt = float(self.air.alt_ref[self.i]) - float(msg.z)
        self._retarget_altitude(alt)
        self.say(A.MAV_SEVERITY_INFO, f"Change alt to {alt + self.geo.alt0:.1f}")

    def guided_item(self, msg, now) -> list:
        """MISSION_ITEM_INT current=2 (``GCS_MAVLINK_Plane::handle_guided_request``): GUIDED only
        (else MISSION_ACK ERROR), a DO_REPOSITION without the radius; current=3 changes the
        target altitude in any mode (``handle_change_alt_request``)."""
        item = uplink.decode_mission_item_int(msg, self.geo, self.home_alt)
        if item is None:
            return [self._mission_ack(msg, A.MAV_MISSION_INVALID)]
        if msg.current == 3:
            if item.alt_enu is not None and self.flying:
                self._retarget_altitude(item.alt_enu)
            return [self._mission_ack(msg, A.MAV_MISSION_ACCEPTED)]
        if self.mode != M.GUIDED or item.position_enu is None:
            return [self._mission_ack(msg, A.MAV_MISSION_ERROR)]
        if self.flying:
            self.vtol_takeoff = self.takeoff_stage = False
            self.fly_to(item.position_enu, self.guided_radius)
        return [self._mission_ack(msg, A.MAV_MISSION_ACCEPTED)]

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
                psi = float(self.air.state[self.i, model.PSI])
                self.takeoff_alt, self.takeoff_stage = top, True
                self.air.set_route(self.i, np.stack([self.position,
                                                     _ahead(self.position, psi, 5000.0)]),
                                   top, self.cruise())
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

    def fixed_wing_landing(self) -> None:
        """NAV_LAND on a plane: glide down straight ahead at the descent limit to touch-down."""
        psi = float(self.air.state[self.i, model.PSI])
        p = self.position
        self.air.set_route(self.i, np.stack([p, _ahead(p, psi, 5000.0)]), self.home[2] - 20.0,
                           self.p("AIRSPEED_MIN"))
        self.landing = True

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

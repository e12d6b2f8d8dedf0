"""What a simulated ArduPlane (plain and QuadPlane) accepts from a peer: COMMAND_LONG /
COMMAND_INT (with ArduPlane's MAV_RESULT for each refusal), SET_POSITION_TARGET_* setpoints and
guided MISSION_ITEM_INTs.

Sources: ``ArduPlane/GCS_MAVLink_Plane.cpp`` (``handle_command_int_packet``,
``handle_command_int_do_reposition``, ``handle_set_position_target_global_int``,
``handle_set_position_target_local_ned``, ``handle_guided_request``),
``ArduPlane/commands_logic.cpp`` (``Plane::do_change_speed``), ``ArduPlane/quadplane.cpp``
(``do_user_takeoff``, ``handle_do_vtol_transition``); summarised in
``shared/reference/ardupilot.md`` §2-§4.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.codec import PlaneMode as M
from simulator.mavlink import uplink
from simulator.mavlink.plane_flight import PlaneFlight

A = mav
#: Modes in which DO_CHANGE_SPEED is taken (``Plane::do_change_speed`` via
#: ``handle_command_int_packet``: GUIDED, AVOID_ADSB, AUTO).
SPEED_MODES = (M.GUIDED, M.AVOID_ADSB, M.AUTO)


class PlaneCommands(PlaneFlight):
    """ArduPlane's commands and setpoints (the modes and missions they start are the
    :class:`simulator.mavlink.plane.PlaneAutopilot`'s)."""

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
            self.fly_heading(math.radians(heading), self.position[2]
                             if self.alt_override is None else self.alt_override)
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

"""ArduCopter on the wire: its modes, the commands and GUIDED setpoints it accepts (with
ArduCopter's MAV_RESULT for each refusal and its type_mask rules), GUID_TIMEOUT, take-off,
landing in place, RTL, BRAKE, AUTO missions and the GCS failsafe.

Sources: ``ArduCopter/GCS_MAVLink_Copter.cpp`` (``handle_command_int_packet``,
``handle_command_int_do_reposition``, ``handle_message_set_position_target_local_ned``,
``handle_message_set_position_target_global_int``), ``ArduCopter/mode.cpp``
(``Mode::do_user_takeoff``), ``ArduCopter/mode_guided.cpp`` (``ModeGuided::get_timeout_ms``,
``set_destination``, ``set_velocity``), ``ArduCopter/mode_land.cpp``, ``ArduCopter/mode_rtl.cpp``,
``ArduCopter/events.cpp`` (``Copter::failsafe_gcs_on_event``), ``ArduCopter/motors.cpp``
(``Copter::auto_disarm_check``); summarised in ``shared/reference/ardupilot.md`` §2-§4.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.codec import CopterMode as M
from simulator.mavlink import downlink, uplink
from simulator.mavlink.autopilot import Autopilot

A = mav
#: Modes whose horizontal position controller runs (base_mode GUIDED_ENABLED).
POSITION_MODES = (M.AUTO, M.GUIDED, M.LOITER, M.RTL, M.LAND, M.BRAKE, M.POSHOLD,
                  M.AUTO_RTL, M.SMART_RTL)
#: ``Mode::allows_arming``: not in the modes that fly themselves home or down (AUTO needs
#: AUTO_OPTIONS bit 0).
NO_ARMING_MODES = (M.RTL, M.LAND, M.SMART_RTL, M.AUTO_RTL, M.AVOID_ADSB, M.FOLLOW)
#: ``Mode::has_user_takeoff``: NAV_TAKEOFF is taken in these modes only.
TAKEOFF_MODES = (M.GUIDED, M.LOITER, M.POSHOLD, M.ALT_HOLD, M.SPORT, M.FLOWHOLD)
#: ``Mode::set_speed_xy``: DO_CHANGE_SPEED works in these.
SPEED_MODES = (M.AUTO, M.GUIDED, M.RTL, M.SMART_RTL)
#: Modes a pilot flies (no RC here: they hold where they are); FS_OPTIONS bit 4 keeps them.
PILOT_MODES = (M.STABILIZE, M.ACRO, M.ALT_HOLD, M.LOITER, M.POSHOLD, M.SPORT, M.DRIFT)
LAND_ITEMS = (A.MAV_CMD_NAV_LAND, A.MAV_CMD_NAV_VTOL_LAND)
TAKEOFF_ITEMS = (A.MAV_CMD_NAV_TAKEOFF, A.MAV_CMD_NAV_VTOL_TAKEOFF)
#: A velocity component or acceleration beyond this stops the vehicle (``sane_vel_or_acc_vector``).
SANE_LIMIT = 1000.0


class CopterAutopilot(Autopilot):
    """ArduCopter (MAV_TYPE_QUADROTOR)."""

    modes = M
    boot_mode = M.STABILIZE

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.target_pos: np.ndarray | None = None  # [m ENU] position held/flown to
        self.target_vel: np.ndarray | None = None  # [m/s ENU] velocity (feed-forward)
        self.velocity_deadline = math.inf  # GUID_TIMEOUT of a velocity target [s]
        self.takeoff_alt: float | None = None  # [m ENU] top of a take-off climb
        self.stage = ""  # RTL: climb, return, descend; AUTO: takeoff, goto, land
        self.speed = self.p("WPNAV_SPEED") / 100.0  # horizontal speed [m/s]

    # -- flying ----------------------------------------------------------------------------------

    def position_control(self) -> bool:
        return self.mode in POSITION_MODES

    def landed_state(self) -> int:
        if self.flying and self.takeoff_alt is not None:
            return A.MAV_LANDED_STATE_TAKEOFF
        return super().landed_state()

    def fly(self, position: np.ndarray | None, velocity: np.ndarray | None = None,
            descent: float | None = None) -> None:
        """Position / velocity / position+velocity target for the position controller
        (``AC_PosControl``, limits WPNAV_SPEED, WPNAV_SPEED_UP/DN, WPNAV_ACCEL)."""
        self.target_pos = None if position is None else np.asarray(position, float)
        self.target_vel = None if velocity is None else np.asarray(velocity, float)
        down = self.p("WPNAV_SPEED_DN") / 100.0 if descent is None else descent
        self.air.hover_at(self.i, self.target_pos[:2] if self.target_pos is not None else
                          self.position[:2],
                          float(self.target_pos[2]) if self.target_pos is not None else
                          float(self.position[2]), self.p("WPNAV_SPEED_UP") / 100.0, down,
                          self.speed, climb_anywhere=True)
        self.air.track(self.i, self.target_pos, self.target_vel)

    def stop_point(self) -> np.ndarray:
        """Where it stops braking at WPNAV_ACCEL (``AC_PosControl::get_stopping_point_NE``)."""
        v = self.air.velocity[self.i, :2]
        speed = float(np.hypot(*v))
        if speed < 0.1:
            return self.position
        d = speed * speed / (2.0 * self.p("WPNAV_ACCEL") / 100.0)
        return self.position + np.r_[v / speed * d, 0.0]

    def hold(self) -> None:
        """Stop and hold (``mode_guided.init(true)``: a position target at the stopping point)."""
        self.velocity_deadline = math.inf
        self.fly(self.stop_point())

    def start_landing(self) -> None:
        """LAND: descend where it stops (lat/lon of a NAV_LAND command are ignored), at
        LAND_SPEED_HIGH (0 → WPNAV_SPEED_DN) and LAND_SPEED below LAND_ALT_LOW."""
        self.landing = True
        self.stage = ""
        self.fly(np.r_[self.stop_point()[:2], self.home[2] - 1.0])

    def start_takeoff(self, top: float) -> None:
        """Climb vertically to ``top`` [m ENU] at WPNAV_SPEED_UP, then hold."""
        self.air.launch(self.i)
        self.takeoff_alt = top
        self.fly(np.r_[self.position[:2], top])

    # -- modes -----------------------------------------------------------------------------------

    def set_mode(self, mode: M, now: float) -> bool:
        if not self.selectable(mode):
            return False
        if mode == M.AUTO_RTL:
            return self._land_start(now) == A.MAV_RESULT_ACCEPTED
        self.mode = mode
        self.landing = False
        self.stage = ""
        self.route_items = []
        self.velocity_deadline = math.inf
        self.speed = self.p("WPNAV_SPEED") / 100.0
        if not self.flying:
            self.takeoff_alt = None
            return True
        self.takeoff_alt = None
        if mode == M.LAND:
            self.start_landing()
        elif mode == M.RTL:
            self.stage = "climb"
            self.fly(np.r_[self.stop_point()[:2],
                           max(self.position[2], self.home[2] + self.p("RTL_ALT") / 100.0)])
        elif mode == M.AUTO:
            self.fly_mission(max(self.mission_current, 1))
        else:  # GUIDED, LOITER, BRAKE, POSHOLD, ALT_HOLD, STABILIZE...: stop and hold
            self.hold()
        return True

    # -- commands --------------------------------------------------------------------------------

    def _arm_disarm(self, msg, now) -> int:
        if msg.param1 == 1 and not self.armed and msg.param2 not in (2989, 21196) and (
                self.mode in NO_ARMING_MODES or
                (self.mode == M.AUTO and not int(self.p("AUTO_OPTIONS")) & 1)):
            self.say(A.MAV_SEVERITY_CRITICAL, "Arm: Mode not armable")
            return A.MAV_RESULT_FAILED
        return super()._arm_disarm(msg, now)

    def frame_command(self, msg, now, as_int):
        c = msg.command
        if c in TAKEOFF_ITEMS:
            return self._user_takeoff(msg, as_int)
        if c in LAND_ITEMS:
            return A.MAV_RESULT_ACCEPTED if self.set_mode(M.LAND, now) else A.MAV_RESULT_FAILED
        if c in (A.MAV_CMD_NAV_LOITER_UNLIM, A.MAV_CMD_NAV_RETURN_TO_LAUNCH):
            mode = M.LOITER if c == A.MAV_CMD_NAV_LOITER_UNLIM else M.RTL
            return A.MAV_RESULT_ACCEPTED if self.set_mode(mode, now) else A.MAV_RESULT_FAILED
        if c == A.MAV_CMD_MISSION_START:
            # ``handle_command_mission_start``: sets auto-armed and starts or resumes AUTO
            if not self.mission or not self.set_mode(M.AUTO, now):
                return A.MAV_RESULT_FAILED
            if not self.flying and self.armed:
                self.fly_mission(max(self.mission_current, 1))
            return A.MAV_RESULT_ACCEPTED
        if c == A.MAV_CMD_DO_REPOSITION:
            return self._reposition(msg, now)
        if c == A.MAV_CMD_DO_CHANGE_SPEED:
            return self._change_speed(msg)
        if c == A.MAV_CMD_DO_LAND_START:
            return self._land_start(now)
        if c == A.MAV_CMD_CONDITION_YAW:
            return A.MAV_RESULT_ACCEPTED if self.mode in (M.GUIDED, M.AUTO) else \
                A.MAV_RESULT_FAILED
        return None  # DO_CHANGE_ALTITUDE, GUIDED_CHANGE_*, DO_VTOL_TRANSITION...: UNSUPPORTED

    def _user_takeoff(self, msg, as_int) -> int:
        """NAV_TAKEOFF / NAV_VTOL_TAKEOFF (``GCS_MAVLINK_Copter::handle_command_int_packet``,
        ``Mode::do_user_takeoff``): param7 / z = altitude above home; COMMAND_INT only in
        GLOBAL_RELATIVE_ALT (3, else DENIED); armed, landed, a mode with a user take-off and a
        target above the current altitude, else FAILED."""
        if as_int is not None:
            if msg.frame != A.MAV_FRAME_GLOBAL_RELATIVE_ALT:
                return A.MAV_RESULT_DENIED
            alt = float(msg.z)
        else:
            alt = float(msg.param7)
        if not self.armed or self.flying or self.mode not in TAKEOFF_MODES or \
                not math.isfinite(alt) or self.home[2] + alt <= self.position[2]:
            return A.MAV_RESULT_FAILED
        self.start_takeoff(self.home[2] + alt)
        return A.MAV_RESULT_ACCEPTED

    def _reposition(self, msg, now) -> int:
        """DO_REPOSITION (``GCS_MAVLINK_Copter::handle_command_int_do_reposition``): not in
        GUIDED and no CHANGE_MODE flag → DENIED; a bad location → DENIED; param1 and param4
        ignored; the target becomes GUIDED's destination."""
        decoded = uplink.decode_reposition(msg, self.geo, self.home_alt)
        if decoded is None or (msg.x == 0 and msg.y == 0):
            return A.MAV_RESULT_DENIED
        target, _speed, change_mode = decoded
        if self.mode != M.GUIDED:
            if not change_mode:
                return A.MAV_RESULT_DENIED
            self.set_mode(M.GUIDED, now)
        if self.flying:
            self.velocity_deadline = math.inf
            self.fly(target.position_enu)
        return A.MAV_RESULT_ACCEPTED

    def _change_speed(self, msg) -> int:
        """DO_CHANGE_SPEED (``handle_MAV_CMD_DO_CHANGE_SPEED``): param2 ≤ 0 → DENIED; type 0/1
        horizontal, 2 climb, 3 descent; FAILED where the mode cannot take it."""
        speed = float(msg.param2)
        if not (math.isfinite(speed) and speed > 0):
            return A.MAV_RESULT_DENIED
        if self.mode not in SPEED_MODES or msg.param1 not in (0, 1, 2, 3):
            return A.MAV_RESULT_FAILED
        if msg.param1 in (0, 1):
            self.speed = speed
            self.air.hover_speed[self.i] = speed
        elif msg.param1 == 2:
            self.air.vz_limits[self.i, 0] = speed
        else:
            self.air.vz_limits[self.i, 1] = speed
        return A.MAV_RESULT_ACCEPTED

    def _land_start(self, now) -> int:
        """DO_LAND_START (``Copter::do_land_start`` → AUTO_RTL): the landing sequence of the
        mission, flown in AUTO reported as AUTO_RTL; none → FAILED."""
        starts = [it for it in self.mission if it.command == A.MAV_CMD_DO_LAND_START]
        if not starts or not self.flying:
            return A.MAV_RESULT_FAILED
        self.mode = M.AUTO_RTL
        self.landing = False
        self.fly_mission(starts[0].seq)
        return A.MAV_RESULT_ACCEPTED

    # -- setpoints -------------------------------------------------------------------------------

    def _guided_setpoint(self, msg, target: uplink.Target | None, now: float) -> None:
        """Pos / vel / pos+vel (acceleration is not modelled); an invalid one stops it
        (``mode_guided.init(true)``). Velocity targets expire after GUID_TIMEOUT."""
        if not self.flying:
            # landed: ``ModeGuided::run`` keeps it on the ground, the take-off resets the
            # target (``Mode::do_user_takeoff`` → ``ModeGuided::do_user_takeoff_start``)
            self.ignored(msg, now, "on the ground")
            return
        self.takeoff_alt = None
        if target is None or (target.velocity_enu is not None and
                              np.abs(target.velocity_enu).max() > SANE_LIMIT):
            self.ignored(msg, now, "invalid target (it stops)")
            self.hold()
            return
        if target.position_enu is None:  # velocity only: from here, ``set_velocity``
            self.fly(None, target.velocity_enu)
        else:
            self.fly(target.position_enu, target.velocity_enu)
        self.velocity_deadline = now + self.p("GUID_TIMEOUT") if \
            target.velocity_enu is not None else math.inf

    def setpoint_local(self, msg, now) -> None:
        """SET_POSITION_TARGET_LOCAL_NED (``handle_message_set_position_target_local_ned``):
        GUIDED only; LOCAL_NED from the EKF origin, LOCAL_OFFSET_NED from the
        vehicle, BODY frames rotated by its yaw; anything else stops it."""
        if self.mode != M.GUIDED:
            self.ignored(msg, now, "not in GUIDED")
            return
        psi = float(self.air.state[self.i, 3])
        target = uplink.decode_position_target_local(msg, self.position - self.origin, psi)
        if target is not None and target.position_enu is not None:
            target = uplink.Target(np.asarray(target.position_enu) + self.origin,
                                   target.velocity_enu, target.yaw)
        self._guided_setpoint(msg, target, now)

    def setpoint_global(self, msg, now) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT (``handle_message_set_position_target_global_int``):
        GUIDED only; pos+vel refuses the terrain frames; bad lat/lon or mask stops it."""
        if self.mode != M.GUIDED:
            self.ignored(msg, now, "not in GUIDED")
            return
        target = uplink.decode_position_target_global(msg, self.geo, self.home_alt)
        terrain = msg.coordinate_frame in (A.MAV_FRAME_GLOBAL_TERRAIN_ALT,
                                           A.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)
        if target is not None and terrain and target.position_enu is not None and \
                target.velocity_enu is not None:
            target = None
        self._guided_setpoint(msg, target, now)

    def guided_item(self, msg, now) -> list:
        """MISSION_ITEM_INT current=2 (``ModeAuto::do_guided`` / ``handle_guided_request``):
        GUIDED only, a NAV_WAYPOINT becomes the destination; else MISSION_ACK ERROR. current=3
        is acknowledged without effect (no vehicle override in ArduCopter)."""
        if msg.current == 3:
            return [self._mission_ack(msg, A.MAV_MISSION_ACCEPTED)]
        item = uplink.decode_mission_item_int(msg, self.geo, self.home_alt)
        if self.mode != M.GUIDED or item is None or item.position_enu is None or \
                item.command != A.MAV_CMD_NAV_WAYPOINT:
            return [self._mission_ack(msg, A.MAV_MISSION_ERROR)]
        if self.flying:
            self.fly(item.position_enu)
        return [self._mission_ack(msg, A.MAV_MISSION_ACCEPTED)]

    # -- missions --------------------------------------------------------------------------------

    def fly_mission(self, start_seq: int) -> None:
        """AUTO from item ``start_seq``: NAV_TAKEOFF climbs vertically, waypoints are flown one
        by one (reached within WPNAV_RADIUS), NAV_LAND lands at its point (here when lat = lon
        = 0), NAV_RETURN_TO_LAUNCH returns, NAV_LOITER_UNLIM holds."""
        seq = start_seq
        items = self.mission
        while seq < len(items):
            it = items[seq]
            if it.command in TAKEOFF_ITEMS:
                self.mission_current, self.stage = seq, "takeoff"
                alt = it.alt_enu if it.alt_enu is not None else self.position[2] + 10.0
                if not self.flying:
                    self.start_takeoff(alt)
                else:
                    self.fly(np.r_[self.position[:2], max(alt, self.position[2])])
                return
            if it.command in (A.MAV_CMD_NAV_WAYPOINT, A.MAV_CMD_NAV_LOITER_UNLIM,
                              A.MAV_CMD_NAV_LOITER_TIME, A.MAV_CMD_NAV_LOITER_TURNS,
                              *LAND_ITEMS):
                if not self.flying:
                    return  # AUTO on the ground starts with a take-off item only
                self.mission_current, self.stage = seq, "goto"
                goal = it.position_enu
                if goal is None:  # lat = lon = 0: here, at the item's altitude
                    goal = np.r_[self.position[:2], it.alt_enu if it.alt_enu is not None
                                 else self.position[2]]
                if it.command in LAND_ITEMS:
                    goal = np.r_[goal[:2], self.position[2]]
                    self.stage = "land"
                self.fly(goal)
                return
            if it.command == A.MAV_CMD_NAV_RETURN_TO_LAUNCH:
                self.mission_current = seq
                self.set_mode(M.RTL, 0.0)
                return
            seq += 1  # DO_* items: nothing to fly
        if self.flying:
            self.hold()

    def route_done(self, now: float) -> list:
        return []  # multirotor flight is followed in frame_tick (no fixed-wing route)

    # -- timers ----------------------------------------------------------------------------------

    def _arrived(self, radius: float) -> bool:
        if self.target_pos is None:
            return False
        return bool(np.linalg.norm(self.position - self.target_pos) <= radius and
                    np.linalg.norm(self.air.velocity[self.i]) < 1.0)

    def frame_tick(self, now: float) -> None:
        if not self.flying:
            if self.armed and not self.crashed and now - self.armed_on_ground > \
                    self.p("DISARM_DELAY") > 0:
                self.armed = False  # ``Copter::auto_disarm_check``: armed, landed, idle
                self.say(A.MAV_SEVERITY_INFO, "Disarming motors")
            return
        self.armed_on_ground = math.inf
        z = float(self.air.state[self.i, 2])
        if now > self.velocity_deadline:
            self.hold()  # GUID_TIMEOUT: the velocity target expired, it stops
        if self.takeoff_alt is not None and z >= self.takeoff_alt - 0.5:
            self.takeoff_alt = None
            if self.mode == M.AUTO and self.stage == "takeoff":
                self._next_item()
        reach = self.p("WPNAV_RADIUS") / 100.0
        if self.mode in (M.AUTO, M.AUTO_RTL) and self.stage in ("goto", "land") and \
                self._arrived(reach):
            if self.stage == "land":
                self.start_landing()
            else:
                self._next_item()
        if self.mode == M.RTL:
            self._rtl_stages()
        if self.landing:
            low = z - self.home[2] < self.p("LAND_ALT_LOW") / 100.0
            self.air.vz_limits[self.i, 1] = self.p("LAND_SPEED") / 100.0 if low else \
                (self.p("LAND_SPEED_HIGH") or self.p("WPNAV_SPEED_DN")) / 100.0
            if z <= self.home[2] + 0.3:
                k = self.mission_current
                if self.mode in (M.AUTO, M.AUTO_RTL) and 0 <= k < len(self.mission) and \
                        self.mission[k].command in LAND_ITEMS:
                    # ``AP_Mission::update``: the landing item verifies once landed
                    self.outbox.append(downlink.mission_item_reached(self.mission_current))
                self.touch_down(self.home[2])

    def _next_item(self) -> None:
        seq = self.mission_current
        if not 0 <= seq < len(self.mission):
            self.hold()
            return
        self.outbox.append(downlink.mission_item_reached(seq))
        it = self.mission[seq]
        if it.command == A.MAV_CMD_NAV_LOITER_UNLIM:
            return  # holds there for ever
        self.fly_mission(seq + 1)

    def _rtl_stages(self) -> None:
        """``ModeRTL``: climb to RTL_ALT, return at WPNAV_SPEED (RTL_SPEED 0), descend, land."""
        if self.stage == "climb" and self._arrived(1.0):
            self.stage = "return"
            self.fly(np.r_[self.home[:2], self.position[2]])
        elif self.stage == "return" and self._arrived(self.p("WPNAV_RADIUS") / 100.0):
            self.start_landing()

    # -- GCS failsafe ----------------------------------------------------------------------------

    def gcs_failsafe_enabled(self) -> bool:
        return int(self.p("FS_GCS_ENABLE")) > 0

    def gcs_timeout(self) -> float:
        return self.p("FS_GCS_TIMEOUT")

    def on_gcs_lost(self, now: float) -> None:
        """``Copter::failsafe_gcs_on_event``: disarmed → a message; landed → disarm; a landing
        continues with FS_OPTIONS bit 3, AUTO with bit 1, pilot modes with bit 4; otherwise
        FS_GCS_ENABLE picks the action (no 'continue in GUIDED' exists)."""
        self.say(A.MAV_SEVERITY_WARNING, "GCS Failsafe")
        if not self.armed:
            return
        if not self.flying:
            self.armed = False
            return
        options = int(self.p("FS_OPTIONS"))
        if self.landing and options & 8:
            return
        if self.mode == M.AUTO and options & 2:
            return
        if self.mode in PILOT_MODES and options & 16:
            return
        action = int(self.p("FS_GCS_ENABLE"))
        target = {1: M.RTL, 2: M.RTL, 3: M.RTL, 4: M.LAND, 5: M.LAND, 6: M.RTL,
                  7: M.BRAKE}.get(action, M.RTL)
        if action == 6 and any(it.command == A.MAV_CMD_DO_LAND_START for it in self.mission):
            self._land_start(now)
            return
        if target == M.LAND and self.landing:
            return
        self.set_mode(target, now)

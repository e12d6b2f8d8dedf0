"""One simulated vehicle's ArduPlane-like behaviour: modes, arming, commands, parameters,
missions, guided setpoints and the lost-control failsafe (reference: shared mavlink.md).

Pure state machine over decoded MAVLink messages: ``handle(msg, now)`` returns the replies for
the sender; ``tick(now)`` runs timers and returns messages for every link. The physics lives in
:class:`simulator.mavlink.airframe.Airframe`; this class only rewrites its vehicle's row.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion import model
from companion.mavlink import codec, frames
from companion.mavlink.codec import PlaneMode
from companion.mavlink.frames import Frame
from simulator.mavlink import ftp
from simulator.mavlink.airframe import Airframe
from simulator.mavlink.params import Param

A = mav  # enum namespace
FORCE_DISARM = 21196
UPLOAD_RETRY_S = 1.5
GUIDED_VELOCITY_TIMEOUT_S = 3.0
#: What the simulator can send on REQUEST_MESSAGE / at a SET_MESSAGE_INTERVAL rate (the
#: server's telemetry); ArduPilot answers FAILED for anything else.
STREAMABLE = frozenset(getattr(mav, f"MAVLINK_MSG_ID_{n}") for n in
                       (*codec.DEFAULT_RATES_HZ, "HOME_POSITION", "AUTOPILOT_VERSION",
                        "GPS_GLOBAL_ORIGIN"))
AVAILABLE_MODES_ID = 435
FLYING_MODES = (PlaneMode.AUTO, PlaneMode.GUIDED, PlaneMode.LOITER, PlaneMode.RTL,
                PlaneMode.TAKEOFF, PlaneMode.CIRCLE, PlaneMode.CRUISE, PlaneMode.FBWA,
                PlaneMode.FBWB, PlaneMode.STABILIZE, PlaneMode.MANUAL, PlaneMode.QLAND)


class Autopilot:
    """Vehicle ``index`` of an :class:`Airframe`, MAVLink system ``sysid``."""

    def __init__(self, index: int, sysid: int, air: Airframe, geo: codec.GeoFrame,
                 params: dict[str, Param], home: np.ndarray,
                 frame: Frame = Frame.PLANE) -> None:
        self.i = index
        self.frame = frame
        self.sysid = sysid
        self.air = air
        self.geo = geo
        self.params = params
        self.param_names = list(params)
        self.home = np.asarray(home, float)  # ENU [m]; z is the ground there
        self.home_alt = float(geo.enu_to_geodetic(*self.home)[2])  # [m AMSL] for the wire
        # the EKF origin (ENU [m]): set once, at the first position fix, which is where the
        # vehicle starts (its first home); LOCAL_POSITION_NED, LOCAL_NED setpoints and
        # HOME_POSITION.x/y/z are relative to it (AP_AHRS get_relative_position_NED_origin)
        self.origin = self.home.copy()
        self.param_defaults = {n: p.value for n, p in params.items()}  # param.pck?withdefaults
        self.ftp = ftp.FtpServer(self._ftp_params)
        self.mode = PlaneMode.MANUAL
        self.armed = False
        self.landing = False
        self.crashed = False
        self.takeoff_alt: float | None = None
        self.mission: list[codec.MissionItem] = []
        self.mission_current = 0
        self.route_items: list[int] = []  # mission seq of each route waypoint (AUTO)
        self.last_leg = 0
        self.upload: dict | None = None
        self.last_control = -math.inf
        self.failsafe_from: PlaneMode | None = None
        self.guided_target: codec.Target | None = None
        self.velocity_deadline = math.inf
        self.outbox: list = []
        self.vtol_takeoff = False

    # -- helpers -------------------------------------------------------------------------------

    def p(self, name: str) -> float:
        return self.params[name].value

    @property
    def flying(self) -> bool:
        return bool(self.air.flying[self.i])

    @property
    def position(self) -> np.ndarray:
        return self.air.state[self.i, :3].copy()

    def cruise(self) -> float:
        return self.p("AIRSPEED_CRUISE")

    def say(self, severity: int, text: str) -> None:
        self.outbox.append(codec.statustext(severity, text))

    def ack(self, msg, result: int):
        return codec.command_ack(msg.command, result, msg.get_srcSystem(),
                                 msg.get_srcComponent())

    def landed_state(self) -> int:
        if not self.flying:
            return A.MAV_LANDED_STATE_ON_GROUND
        if self.landing:
            return A.MAV_LANDED_STATE_LANDING
        if self.mode == PlaneMode.TAKEOFF:
            return A.MAV_LANDED_STATE_TAKEOFF
        return A.MAV_LANDED_STATE_IN_AIR

    def system_status(self) -> int:
        if self.crashed or self.failsafe_from is not None:
            return A.MAV_STATE_CRITICAL
        return A.MAV_STATE_ACTIVE if self.flying else A.MAV_STATE_STANDBY

    # -- behaviours ------------------------------------------------------------------------------

    def set_mode(self, mode: PlaneMode, now: float) -> bool:
        """Enter ``mode``; False if it cannot be entered now."""
        if mode == PlaneMode.QLAND and (self.p("Q_ENABLE") < 1 or not self.flying):
            return False  # not a QuadPlane, or nothing to land
        self.vtol_takeoff = False
        self.mode = mode
        self.failsafe_from = None if mode != PlaneMode.LOITER else self.failsafe_from
        self.landing = False
        if not self.flying:
            if mode == PlaneMode.TAKEOFF and self.armed:
                self.start_takeoff(self.p("TKOFF_ALT"))
            elif mode == PlaneMode.AUTO and self.armed and len(self.mission) > 1:
                self.air.launch(self.i)
                self.fly_mission(1)
            return True
        self.takeoff_alt = None if self.hovering else self.takeoff_alt
        if mode == PlaneMode.LOITER or mode == PlaneMode.CIRCLE:
            self.loiter_here()
        elif mode == PlaneMode.RTL:
            home = self.home.copy()
            self.air.set_route(self.i, np.stack([self.position, home]),
                               self.home[2] + self.p("RTL_ALTITUDE"), self.cruise())
        elif mode == PlaneMode.AUTO:
            self.fly_mission(max(self.mission_current, 1))
        elif mode == PlaneMode.GUIDED:
            self.loiter_here()  # until a target arrives (ArduPlane loiters in GUIDED)
        elif mode == PlaneMode.TAKEOFF:
            self.loiter_here()
        elif mode == PlaneMode.QLAND:
            self.start_vertical_landing()
        return True

    def loiter_here(self, centre: np.ndarray | None = None, altitude: float | None = None,
                    radius: float | None = None, speed: float | None = None) -> None:
        """Circle ``centre`` (default: here); in VTOL flight, hover where it is instead (a
        QuadPlane hovering in GUIDED or LOITER holds position on its rotors)."""
        if self.hovering:
            self.hover(self.position, self.position[2] if altitude is None else altitude)
            return
        c = self.position if centre is None else centre
        alt = self.position[2] if altitude is None else altitude
        r = self.p("WP_LOITER_RAD") if radius is None else radius
        self.air.loiter(self.i, c, r, alt, self.cruise() if speed is None else speed)

    @property
    def hovering(self) -> bool:
        """In VTOL (rotor) flight."""
        return bool(self.air.hover[self.i]) and self.flying

    def hover(self, xy: np.ndarray, altitude: float) -> None:
        """VTOL flight to ``xy`` (ENU [m]) at ``Q_WP_SPEED``, then straight up or down to
        ``altitude`` [m] at ``Q_WP_SPEED_UP`` / ``Q_WP_SPEED_DN``."""
        self.air.hover_at(self.i, xy, altitude, self.p("Q_WP_SPEED_UP") / 100.0,
                          self.p("Q_WP_SPEED_DN") / 100.0, self.p("Q_WP_SPEED") / 100.0)

    def start_vtol_takeoff(self, rel_alt: float) -> None:
        """NAV_VTOL_TAKEOFF: straight up over home on the rotors to ``rel_alt``."""
        self.air.launch(self.i)
        self.takeoff_alt = self.home[2] + rel_alt
        self.hover(self.position, self.takeoff_alt)
        self.vtol_takeoff = True
        self.mode = PlaneMode.TAKEOFF

    def hold_guided_circle(self) -> None:
        """Loiter; on the circle a guided target asked for when already holding there (a
        failsafe must not swing the vehicle onto a new, larger circle next to buildings)."""
        g = self.guided_target
        if g is not None and g.loiter_radius is not None and g.position_enu is not None and \
                np.linalg.norm(self.position[:2] - g.position_enu[:2]) < 2 * g.loiter_radius:
            self.loiter_here(g.position_enu, float(g.position_enu[2]), g.loiter_radius)
        else:
            self.loiter_here()

    def start_vertical_landing(self, centre: np.ndarray | None = None) -> None:
        """QLAND: stop on the rotors over ``centre`` (ENU [m]) or where it is, then descend
        vertically to touch-down."""
        c = self.position if centre is None else np.asarray(centre, float)
        self.air.hover_at(self.i, c, self.home[2] - 1.0, self.p("Q_WP_SPEED_UP") / 100.0,
                          self.p("Q_WP_SPEED_DN") / 100.0, self.p("Q_WP_SPEED") / 100.0)
        self.landing = True
        self.say(A.MAV_SEVERITY_INFO, "QLAND: descending")

    def start_takeoff(self, rel_alt: float) -> None:
        """Launch and climb straight ahead to ``rel_alt`` above home."""
        self.air.launch(self.i)
        self.takeoff_alt = self.home[2] + rel_alt
        psi = self.air.state[self.i, model.PSI]
        ahead = self.position + 5000.0 * np.array([math.sin(psi), math.cos(psi), 0.0])
        self.air.set_route(self.i, np.stack([self.position, ahead]), self.takeoff_alt,
                           self.cruise())
        self.mode = PlaneMode.TAKEOFF

    def start_landing(self) -> None:
        """Glide down straight ahead at the descent limit until touch-down."""
        psi = self.air.state[self.i, model.PSI]
        ahead = self.position + 5000.0 * np.array([math.sin(psi), math.cos(psi), 0.0])
        self.air.set_route(self.i, np.stack([self.position, ahead]), self.home[2] - 20.0,
                           self.air.params[self.i, model.V_MIN])
        self.landing = True

    def go_to(self, target: codec.Target, speed: float | None = None) -> None:
        """Fly to a guided target (position or velocity), then loiter there."""
        self.vtol_takeoff = False
        self.guided_target = target
        spd = self.cruise() if speed is None or speed <= 0 else speed
        near = target.position_enu is not None and target.loiter_radius is not None and \
            np.linalg.norm(self.position[:2] - target.position_enu[:2]) <= \
            1.2 * target.loiter_radius
        if near:
            # DO_REPOSITION with a radius, already by its circle: join it and hold it (from
            # farther away the vehicle flies to the centre first, see route_done)
            self.air.loiter(self.i, target.position_enu, target.loiter_radius,
                            float(target.position_enu[2]), spd)
            self.velocity_deadline = math.inf
        elif target.position_enu is not None:
            self.air.set_route(self.i, np.stack([self.position, target.position_enu]),
                               float(target.position_enu[2]), spd)
            self.velocity_deadline = math.inf
        elif target.velocity_enu is not None:
            v = np.asarray(target.velocity_enu, float)
            horizontal = float(np.hypot(v[0], v[1]))
            psi = math.atan2(v[0], v[1]) if horizontal > 0.1 else \
                float(self.air.state[self.i, model.PSI])
            ahead = self.position + 5000.0 * np.array([math.sin(psi), math.cos(psi), 0.0])
            alt = self.position[2] + float(np.clip(v[2] * 10.0, -50, 50))
            self.air.set_route(self.i, np.stack([self.position, ahead]), alt,
                               horizontal if horizontal > 0.1 else self.cruise())

    def fly_mission(self, start_seq: int) -> None:
        """AUTO: route through the mission's position items from ``start_seq`` on."""
        pts, seqs = [self.position], []
        for item in self.mission[start_seq:]:
            if item.position_enu is not None and item.command in (
                    A.MAV_CMD_NAV_WAYPOINT, A.MAV_CMD_NAV_TAKEOFF, A.MAV_CMD_NAV_LAND,
                    A.MAV_CMD_NAV_LOITER_UNLIM, A.MAV_CMD_NAV_LOITER_TIME,
                    A.MAV_CMD_NAV_LOITER_TURNS):
                p = np.array(item.position_enu, float)
                if item.command == A.MAV_CMD_NAV_TAKEOFF:
                    p[:2] = self.position[:2] if not seqs else pts[-1][:2]
                pts.append(p)
                seqs.append(item.seq)
            if item.command in (A.MAV_CMD_NAV_LAND, A.MAV_CMD_NAV_RETURN_TO_LAUNCH,
                                A.MAV_CMD_NAV_LOITER_UNLIM):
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

    # -- messages ------------------------------------------------------------------------------

    def handle(self, msg, now: float) -> list:
        """Replies (pymavlink messages) to one decoded message from a client."""
        kind = msg.get_type()
        target = getattr(msg, "target_system", None)
        if target not in (None, 0, self.sysid):
            return []  # for another vehicle
        if getattr(msg, "target_component", 0) not in (0, 1):
            return []  # for another component of this system (ArduPilot's routing rule)
        handler = getattr(self, f"_on_{kind.lower()}", None)
        return handler(msg, now) or [] if handler else []

    def _control(self, now: float) -> None:
        self.last_control = now
        if self.failsafe_from is not None:
            mode, self.failsafe_from = self.failsafe_from, None
            self.mode = mode
            if mode == PlaneMode.GUIDED and self.guided_target is not None:
                self.go_to(self.guided_target)
            self.say(A.MAV_SEVERITY_INFO, "GCS failsafe cleared: control resumed")

    def _on_heartbeat(self, msg, now):
        if msg.type == A.MAV_TYPE_GCS or msg.get_srcSystem() != self.sysid:
            self._control(now)

    def _on_set_mode(self, msg, now):
        mode = codec.mode_from_set_mode(msg.base_mode, msg.custom_mode)
        if mode is not None:
            self.set_mode(mode, now)

    def _on_command_long(self, msg, now):
        return self._command(msg, now, None)

    def _on_command_int(self, msg, now):
        return self._command(msg, now, msg)

    def _command(self, msg, now, as_int):
        c = msg.command
        if c == A.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 == 1:
                self.armed = True
                return [self.ack(msg, A.MAV_RESULT_ACCEPTED)]
            if msg.param1 != 0:  # ArduPilot: 1 arms, 0 disarms, anything else (NaN) neither
                return [self.ack(msg, A.MAV_RESULT_UNSUPPORTED)]
            if self.flying and msg.param2 != FORCE_DISARM:
                self.say(A.MAV_SEVERITY_WARNING, "Disarm refused: flying")
                return [self.ack(msg, A.MAV_RESULT_FAILED)]
            self.armed = False
            return [self.ack(msg, A.MAV_RESULT_ACCEPTED)]
        if c == A.MAV_CMD_DO_SET_MODE:
            mode = codec.mode_from_set_mode(msg.param1, msg.param2)
            if mode is None or not self.set_mode(mode, now):
                return [self.ack(msg, A.MAV_RESULT_FAILED)]
            return [self.ack(msg, A.MAV_RESULT_ACCEPTED)]
        if c == A.MAV_CMD_NAV_TAKEOFF:
            alt = float(msg.z if as_int is not None else msg.param7)
            if not self.armed or self.flying or not math.isfinite(alt) or alt <= 0:
                return [self.ack(msg, A.MAV_RESULT_DENIED if self.flying else
                                 A.MAV_RESULT_FAILED)]
            self.start_takeoff(alt)
            return [self.ack(msg, A.MAV_RESULT_ACCEPTED)]
        if c == A.MAV_CMD_NAV_VTOL_LAND:
            if self.p("Q_ENABLE") < 1:
                return [self.ack(msg, A.MAV_RESULT_UNSUPPORTED)]
            if not self.flying:
                return [self.ack(msg, A.MAV_RESULT_DENIED)]
            lat = float(msg.x / 1e7 if as_int is not None else msg.param5)
            lon = float(msg.y / 1e7 if as_int is not None else msg.param6)
            centre = None
            if math.isfinite(lat) and math.isfinite(lon) and (lat, lon) != (0.0, 0.0):
                if not (-90 <= lat <= 90 and -180 <= lon <= 180):
                    return [self.ack(msg, A.MAV_RESULT_DENIED)]
                centre = np.array(self.geo.geodetic_to_enu(lat, lon, self.home_alt))
                if np.linalg.norm(centre[:2] - self.position[:2]) > 200.0:
                    return [self.ack(msg, A.MAV_RESULT_DENIED)]  # a landing, not a transit
            self.set_mode(PlaneMode.QLAND, now)
            if centre is not None:
                self.start_vertical_landing(centre)
            return [self.ack(msg, A.MAV_RESULT_ACCEPTED)]
        if c == A.MAV_CMD_NAV_VTOL_TAKEOFF:
            alt = float(msg.z if as_int is not None else msg.param7)
            if self.p("Q_ENABLE") < 1:
                return [self.ack(msg, A.MAV_RESULT_UNSUPPORTED)]
            if not self.armed or self.flying or not math.isfinite(alt) or alt <= 0:
                return [self.ack(msg, A.MAV_RESULT_DENIED if self.flying else
                                 A.MAV_RESULT_FAILED)]
            self.start_vtol_takeoff(alt)
            return [self.ack(msg, A.MAV_RESULT_ACCEPTED)]
        if c == A.MAV_CMD_NAV_LAND:
            if not self.flying:
                return [self.ack(msg, A.MAV_RESULT_DENIED)]
            self.start_landing()
            return [self.ack(msg, A.MAV_RESULT_ACCEPTED)]
        if c in (A.MAV_CMD_NAV_RETURN_TO_LAUNCH, A.MAV_CMD_NAV_LOITER_UNLIM,
                 A.MAV_CMD_MISSION_START):
            mode = {A.MAV_CMD_NAV_RETURN_TO_LAUNCH: PlaneMode.RTL,
                    A.MAV_CMD_NAV_LOITER_UNLIM: PlaneMode.LOITER,
                    A.MAV_CMD_MISSION_START: PlaneMode.AUTO}[c]
            self.set_mode(mode, now)
            return [self.ack(msg, A.MAV_RESULT_ACCEPTED)]
        if c == A.MAV_CMD_DO_REPOSITION:
            if as_int is None:
                return [self.ack(msg, A.MAV_RESULT_UNSUPPORTED)]  # ArduPilot: COMMAND_INT only
            decoded = codec.decode_reposition(msg, self.geo, self.home_alt)
            if decoded is None or not self.flying:
                return [self.ack(msg, A.MAV_RESULT_DENIED)]
            target, speed, change_mode = decoded
            if self.mode != PlaneMode.GUIDED and not change_mode:
                return [self.ack(msg, A.MAV_RESULT_DENIED)]
            self.mode = PlaneMode.GUIDED
            self._control(now)
            self.go_to(target, speed)
            return [self.ack(msg, A.MAV_RESULT_ACCEPTED)]
        if c == A.MAV_CMD_DO_CHANGE_SPEED:
            speed = float(msg.param2)
            if not (math.isfinite(speed) and speed > 0):
                return [self.ack(msg, A.MAV_RESULT_DENIED)]
            lo, hi = self.air.params[self.i, model.V_MIN], self.air.params[self.i, model.V_MAX]
            cruise = self.params["AIRSPEED_CRUISE"]  # within its own bounds too, as PARAM_SET
            cruise.value = float(np.clip(np.clip(speed, lo, hi), cruise.lo, cruise.hi))
            self.air.speed_ref[self.i] = self.cruise()
            return [self.ack(msg, A.MAV_RESULT_ACCEPTED)]
        if c == A.MAV_CMD_GUIDED_CHANGE_ALTITUDE:
            alt = float(msg.param7 if as_int is None else msg.z)
            if self.mode != PlaneMode.GUIDED or not math.isfinite(alt) or not self.flying:
                return [self.ack(msg, A.MAV_RESULT_DENIED)]
            self.air.alt_ref[self.i] = self.home[2] + alt
            self.air.waypoints[self.i, :, 2] = self.home[2] + alt
            return [self.ack(msg, A.MAV_RESULT_ACCEPTED)]
        if c in (A.MAV_CMD_REQUEST_MESSAGE, A.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                 A.MAV_CMD_GET_HOME_POSITION):
            legacy = {A.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
                      mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                      A.MAV_CMD_GET_HOME_POSITION: mav.MAVLINK_MSG_ID_HOME_POSITION}
            wanted = legacy.get(c, int(msg.param1) if math.isfinite(msg.param1) else -1)
            if c == A.MAV_CMD_GET_HOME_POSITION:
                # GCS_MAVLINK::handle_command_get_home_position: home and the origin
                return [self.ack(msg, A.MAV_RESULT_ACCEPTED), self.home_position(now),
                        self.gps_global_origin(now)]
            if wanted == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                return [self.ack(msg, A.MAV_RESULT_ACCEPTED), self.autopilot_version()]
            if wanted == mav.MAVLINK_MSG_ID_HOME_POSITION:  # REQUEST_MESSAGE: MSG_HOME only
                return [self.ack(msg, A.MAV_RESULT_ACCEPTED), self.home_position(now)]
            if wanted == AVAILABLE_MODES_ID and c == A.MAV_CMD_REQUEST_MESSAGE:
                index = int(msg.param2) if math.isfinite(msg.param2) else 0
                return [self.ack(msg, A.MAV_RESULT_ACCEPTED), *self.available_modes(index)]
            # anything else without an ap_message mapping (COMPONENT_INFORMATION 395,
            # COMPONENT_METADATA 397, ...) -> FAILED (handle_command_request_message)
            if wanted not in STREAMABLE:
                return [self.ack(msg, A.MAV_RESULT_FAILED)]
            return [self.ack(msg, A.MAV_RESULT_ACCEPTED), ("request", wanted)]
        if c == A.MAV_CMD_SET_MESSAGE_INTERVAL:
            if not (math.isfinite(msg.param1) and math.isfinite(msg.param2)):
                return [self.ack(msg, A.MAV_RESULT_DENIED)]
            if int(msg.param1) not in STREAMABLE:  # (each id would grow the link's schedule)
                return [self.ack(msg, A.MAV_RESULT_FAILED)]
            return [self.ack(msg, A.MAV_RESULT_ACCEPTED),
                    ("interval", int(msg.param1), float(msg.param2))]
        return [self.ack(msg, A.MAV_RESULT_UNSUPPORTED)]

    def _on_set_position_target_local_ned(self, msg, now):
        # LOCAL_NED's origin is the EKF origin, the decoder's is its own
        target = codec.decode_position_target_local(
            msg, self.position - self.origin, float(self.air.state[self.i, model.PSI]))
        if target is not None and target.position_enu is not None:
            target = codec.Target(np.asarray(target.position_enu) + self.origin,
                                  target.velocity_enu, target.yaw)
        self._setpoint(target, now)

    def _on_set_position_target_global_int(self, msg, now):
        self._setpoint(codec.decode_position_target_global(msg, self.geo, self.home_alt), now)

    def _setpoint(self, target, now):
        if target is None or self.mode != PlaneMode.GUIDED or not self.flying:
            return  # setpoints are not commands: ignored silently outside GUIDED
        self._control(now)
        self.go_to(target)
        if target.position_enu is None:
            self.velocity_deadline = now + GUIDED_VELOCITY_TIMEOUT_S

    # parameters
    def _param_msg(self, name: str):
        p = self.params[name]
        return codec.param_value(name, p.value, p.type, len(self.params),
                                 self.param_names.index(name))

    def _on_param_request_list(self, msg, now):
        return [self._param_msg(n) for n in self.param_names]

    def _on_param_request_read(self, msg, now):
        if msg.param_index >= 0:
            if msg.param_index < len(self.param_names):
                return [self._param_msg(self.param_names[msg.param_index])]
            return []
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else \
            msg.param_id.decode(errors="replace").rstrip("\x00")
        return [self._param_msg(name)] if name in self.params else []

    def _on_param_set(self, msg, now):
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else \
            msg.param_id.decode(errors="replace").rstrip("\x00")
        if name not in self.params or not math.isfinite(msg.param_value):
            return []
        p = self.params[name]
        value = float(np.clip(msg.param_value, p.lo, p.hi))
        if p.type != 9:
            value = float(round(value))
        if name == "SYSID_THISMAV":
            value = float(self.sysid)  # identity is fixed for the process' lifetime
        p.value = value
        self._apply_param(name, value)
        return [self._param_msg(name)]

    def _apply_param(self, name: str, value: float) -> None:
        row = self.air.params[self.i]
        column = {"RLL2SRV_TCONST": model.TAU_PHI, "PTCH2SRV_TCONST": model.TAU_GAMMA,
                  "TECS_TIME_CONST": model.TAU_V, "AIRSPEED_MIN": model.V_MIN,
                  "AIRSPEED_MAX": model.V_MAX}.get(name)
        if column is not None:
            row[column] = value
        elif name == "ROLL_LIMIT_DEG":
            row[model.PHI_MAX] = math.radians(value)
        elif name == "PTCH_LIM_MAX_DEG":
            row[model.GAMMA_MAX] = math.radians(value)
        elif name == "PTCH_LIM_MIN_DEG":
            row[model.GAMMA_MIN] = math.radians(value)
        elif name == "AIRSPEED_CRUISE" and self.flying:
            self.air.speed_ref[self.i] = value

    # missions (mission_type 0 only; fence/rally are answered empty)
    def _on_mission_count(self, msg, now):
        kind = getattr(msg, "mission_type", 0)
        if kind != 0:
            return [mav.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                    A.MAV_MISSION_UNSUPPORTED, kind)]
        if msg.count == 0:
            self.mission = []
            return [self._mission_ack(msg, A.MAV_MISSION_ACCEPTED)]
        self.upload = {"count": msg.count, "items": [], "sys": msg.get_srcSystem(),
                       "comp": msg.get_srcComponent(), "asked": now, "tries": 0}
        return [self._request(0)]

    def _request(self, seq: int):
        u = self.upload
        return mav.MAVLink_mission_request_int_message(u["sys"], u["comp"], seq, 0)

    def _mission_ack(self, msg, result: int):
        return mav.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                               result, getattr(msg, "mission_type", 0))

    def _on_mission_item_int(self, msg, now):
        u = self.upload
        if u is None:
            return []
        expected = len(u["items"])
        if msg.seq != expected:
            return [self._request(expected)]
        item = codec.decode_mission_item_int(msg, self.geo, self.home_alt)
        if item is None:
            self.upload = None
            return [self._mission_ack(msg, A.MAV_MISSION_INVALID)]
        u["items"].append(item)
        u["asked"], u["tries"] = now, 0
        if len(u["items"]) < u["count"]:
            return [self._request(len(u["items"]))]
        self.mission = u["items"]
        self.upload = None
        self.mission_current = 1 if len(self.mission) > 1 else 0
        return [self._mission_ack(msg, A.MAV_MISSION_ACCEPTED)]

    def _on_mission_item(self, msg, now):
        # a float MISSION_ITEM is converted, then stored like a MISSION_ITEM_INT
        # (GCS_MAVLINK::handle_mission_item, AP_Mission::convert_MISSION_ITEM_to_MISSION_ITEM_INT)
        if self.upload is None:
            return []
        item = codec.mission_item_to_int(msg)
        if isinstance(item, int):
            self.upload = None
            return [self._mission_ack(msg, item)]
        item._header = msg._header  # the ACK and the next request go back to the sender
        return self._on_mission_item_int(item, now)

    def _on_mission_request_list(self, msg, now):
        kind = getattr(msg, "mission_type", 0)
        n = len(self.mission) if kind == 0 else 0
        return [mav.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                  n, kind)]

    def _on_mission_request_int(self, msg, now):
        if getattr(msg, "mission_type", 0) != 0 or not 0 <= msg.seq < len(self.mission):
            return [self._mission_ack(msg, A.MAV_MISSION_INVALID_SEQUENCE)]
        return [codec.encode_mission_item_int(self.mission[msg.seq], self.geo, self.home_alt,
                                              msg.get_srcSystem(), msg.get_srcComponent())]

    _on_mission_request = _on_mission_request_int  # legacy request: answered with ITEM_INT

    def _on_mission_clear_all(self, msg, now):
        if getattr(msg, "mission_type", 0) in (0, A.MAV_MISSION_TYPE_ALL):  # not fence/rally
            self.mission = []
        return [self._mission_ack(msg, A.MAV_MISSION_ACCEPTED)]

    def _on_mission_set_current(self, msg, now):
        if 0 <= msg.seq < len(self.mission):
            self.mission_current = msg.seq
            if self.mode == PlaneMode.AUTO and self.flying:
                self.fly_mission(max(msg.seq, 1))
        return [codec.mission_current(self.mission_current, len(self.mission))]

    # MAVFTP (simulator/mavlink/ftp.py; libraries/GCS_MAVLink/GCS_FTP.cpp)
    def _ftp_params(self) -> list[ftp.ParamEntry]:
        return [ftp.ParamEntry(n, p.type, p.value, self.param_defaults.get(n, p.value))
                for n, p in self.params.items()]

    def _on_file_transfer_protocol(self, msg, now):
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        payloads, opened_params = self.ftp.handle(msg.payload, src, now)
        out = [mav.MAVLink_file_transfer_protocol_message(0, src[0], src[1], p)
               for p in payloads]
        if opened_params:  # GCS_FTP.cpp: opening @PARAM/param.pck sends the banner
            out.append(codec.statustext(A.MAV_SEVERITY_INFO, self.banner()))
        return out

    # identity, home and modes as ArduPilot reports them
    def banner(self) -> str:
        """The firmware line of ``GCS_MAVLINK::send_banner``."""
        name = "ArduCopter" if self.frame is Frame.COPTER else "ArduPlane"
        major, minor, patch = codec.FIRMWARE_VERSION
        return f"{name} V{major}.{minor}.{patch} ({codec.FIRMWARE_HASH.decode()})"

    def autopilot_version(self):
        """AUTOPILOT_VERSION of this frame; the board serial (uid2) is per vehicle."""
        return codec.autopilot_version(frames.capabilities(self.frame),
                                       b"SKYLANE\0" + int(self.sysid).to_bytes(4, "big"))

    def home_position(self, now: float):
        """HOME_POSITION; ``now`` [s] since boot stamps it."""
        return codec.home_position(self.geo, self.home, self.origin, int(now * 1e6))

    def gps_global_origin(self, now: float):
        return codec.gps_global_origin(self.geo, self.origin, int(now * 1e6))

    def available_modes(self, index: int) -> list:
        """AVAILABLE_MODES for REQUEST_MESSAGE(435, index): every mode for 0, else that one
        (``GCS_MAVLINK::send_available_modes``), in ``frames.available_modes`` order; Plane
        marks INITIALISING NOT_USER_SELECTABLE."""
        modes = frames.available_modes(self.frame)
        wanted = range(1, len(modes) + 1) if index == 0 else \
            ([index] if 1 <= index <= len(modes) else [])
        return [codec.available_modes(i, len(modes), int(modes[i - 1]),
                                      frames.mode_name(self.frame, modes[i - 1]),
                                      frames.selectable(self.frame, modes[i - 1]))
                for i in wanted]

    def _on_timesync(self, msg, now):
        if msg.tc1 == 0:
            return [codec.timesync_reply(msg, int(now * 1e9))]

    # -- timers ------------------------------------------------------------------------------------

    def tick(self, now: float) -> list:
        """Timers: upload retries, takeoff/landing completion, failsafe, velocity timeout."""
        out, self.outbox = self.outbox, []
        u = self.upload
        if u is not None and now - u["asked"] > UPLOAD_RETRY_S:
            u["tries"] += 1
            u["asked"] = now
            if u["tries"] > 5:
                self.upload = None
                self.say(A.MAV_SEVERITY_WARNING, "Mission upload timed out")
            else:
                out.append(self._request(len(u["items"])))
        if not self.flying:
            return out + self._drain()
        z = self.air.state[self.i, model.Z]
        if self.mode == PlaneMode.TAKEOFF and self.takeoff_alt is not None and \
                z >= self.takeoff_alt - 1.0:
            top, self.takeoff_alt = self.takeoff_alt, None
            self.say(A.MAV_SEVERITY_INFO, "Takeoff complete")
            self.mode = PlaneMode.LOITER
            self.vtol_takeoff = False
            self.loiter_here(altitude=top)  # a VTOL hovers there
        if self.landing and z <= self.home[2] + 0.3:
            self.air.land(self.i, self.home[2])
            self.landing = False
            self.armed = False
            self.say(A.MAV_SEVERITY_INFO, "Landed, disarmed")
        if now > self.velocity_deadline:
            self.velocity_deadline = math.inf
            self.loiter_here()
        if (self.mode == PlaneMode.GUIDED and self.p("FS_GCS_ENABL") > 0 and
                now - self.last_control > self.p("FS_GCS_TIMEOUT")
                and self.failsafe_from is None):
            self.failsafe_from = PlaneMode.GUIDED
            action = PlaneMode.RTL if self.p("FS_GCS_ACTION") == 1 else PlaneMode.LOITER
            self.mode = action
            if action == PlaneMode.RTL:
                self.air.set_route(self.i, np.stack([self.position, self.home]),
                                   self.home[2] + self.p("RTL_ALTITUDE"), self.cruise())
            else:
                self.hold_guided_circle()
            self.say(A.MAV_SEVERITY_CRITICAL, f"GCS failsafe: no control, {action.name}")
        if self.mode == PlaneMode.AUTO and self.route_items:
            leg = int(self.air.leg[self.i])
            while self.last_leg < leg and self.last_leg < len(self.route_items):
                out.append(codec.mission_item_reached(self.route_items[self.last_leg]))
                self.last_leg += 1
                if self.last_leg < len(self.route_items):
                    self.mission_current = self.route_items[self.last_leg]
        return out + self._drain()

    def _drain(self) -> list:
        msgs, self.outbox = self.outbox, []
        return msgs

    def route_done(self, now: float) -> list:
        """The vehicle reached the end of its route (not a loiter circle)."""
        if self.landing:
            return []
        if self.mode == PlaneMode.AUTO and self.route_items:
            last = self.route_items[-1]
            msgs = [codec.mission_item_reached(last)]
            item = self.mission[last]
            self.route_items = []
            if item.command == A.MAV_CMD_NAV_LAND:
                self.start_landing()
            elif item.command == A.MAV_CMD_NAV_RETURN_TO_LAUNCH:
                self.set_mode(PlaneMode.RTL, now)
            else:
                self.loiter_here()
            return msgs
        if self.mode == PlaneMode.RTL:
            self.loiter_here(self.home, self.home[2] + self.p("RTL_ALTITUDE"))
        elif self.mode == PlaneMode.GUIDED and self.guided_target is not None:
            g = self.guided_target
            self.loiter_here(g.position_enu if g.loiter_radius is not None else None,
                             radius=g.loiter_radius)
        else:
            self.loiter_here()
        return []

    def crash(self, where: np.ndarray) -> None:
        """Ground truth: the vehicle touched the terrain; it stops where it hit."""
        self.air.land(self.i, float(where[2]))
        self.air.state[self.i, :3] = where
        self.armed = False
        self.crashed = True
        self.landing = False
        self.say(A.MAV_SEVERITY_EMERGENCY, "Crash: touched terrain")

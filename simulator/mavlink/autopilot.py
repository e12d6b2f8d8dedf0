"""What every simulated ArduPilot vehicle shares on the wire: parameters, missions, arming,
mode requests, message requests, time sync, the GCS heartbeat bookkeeping and the timers.

Pure state machine over decoded MAVLink messages: ``handle(msg, now)`` returns the replies for
the sender; ``tick(now)`` runs timers and returns messages for every link. The frame's own
rules (which modes, commands and setpoints it accepts and how it flies them) live in
:mod:`simulator.mavlink.plane` (ArduPlane, plain and QuadPlane) and
:mod:`simulator.mavlink.copter` (ArduCopter); :func:`make_autopilot` picks one. The physics
lives in :class:`simulator.mavlink.airframe.Airframe`; an autopilot only rewrites its vehicle's
row. The mission and parameter protocols are its bases (:mod:`.mission_protocol`,
:mod:`.param_protocol`). Every rule cites the ArduPilot source it follows
(``ArduPilot/ardupilot``; summary in ``shared/reference/ardupilot.md``).
"""

from __future__ import annotations

import enum
import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink import codec, frames
from companion.mavlink.frames import Frame
from simulator.mavlink import conformance, downlink, ftp, uplink
from simulator.mavlink.airframe import Airframe
from simulator.mavlink.mission_protocol import MissionProtocol
from simulator.mavlink.param_protocol import ParameterProtocol
from simulator.mavlink.params import Param

A = mav  # enum namespace
#: COMPONENT_ARM_DISARM param2 magic numbers: arm without checks (2989), force (21196)
#: (``GCS_MAVLINK::handle_command_component_arm_disarm``).
FORCE_ARM = 2989
FORCE_DISARM = 21196
#: What the simulator can send on REQUEST_MESSAGE / at a SET_MESSAGE_INTERVAL rate (the
#: server's telemetry); ArduPilot answers FAILED for ids it has no ap_message for
#: (``GCS_MAVLINK::handle_command_request_message``).
STREAMABLE = frozenset(getattr(mav, f"MAVLINK_MSG_ID_{n}") for n in
                       (*downlink.DEFAULT_RATES_HZ, "HOME_POSITION", "AUTOPILOT_VERSION",
                        "GPS_GLOBAL_ORIGIN"))
AVAILABLE_MODES_ID = 435


class Autopilot(MissionProtocol, ParameterProtocol):
    """Vehicle ``index`` of an :class:`Airframe`, MAVLink system ``sysid``, flying ``frame``.

    Subclasses supply the frame's behaviour: :meth:`set_mode`, :meth:`frame_command`,
    :meth:`setpoint_global`, :meth:`setpoint_local`, :meth:`frame_tick`, :meth:`route_done`,
    :meth:`on_gcs_lost`, :meth:`heartbeat`.
    """

    #: the frame's custom_mode numbering and its mode on boot
    modes: type[enum.IntEnum] = codec.PlaneMode
    boot_mode: enum.IntEnum = codec.PlaneMode.MANUAL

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
        self.mode = self.boot_mode
        self.armed = False
        self.landing = False
        self.crashed = False
        self.mission: list[uplink.MissionItem] = []
        self.mission_current = 0
        self.route_items: list[int] = []  # mission seq of each route waypoint (AUTO)
        self.last_leg = 0
        self.upload: dict | None = None
        self.gcs_heard = -math.inf  # last traffic from the GCS sysid [s]; -inf = never seen
        self.failsafe = False  # the GCS failsafe is active
        self.guided_target: uplink.Target | None = None
        self.outbox: list = []
        self.armed_on_ground = math.inf  # when it was armed and still on the ground [s]
        #: what a peer sent that this firmware refused or ignored (:mod:`.conformance`); the
        #: server drains it
        self.conformance: list[dict] = []

    # -- helpers -------------------------------------------------------------------------------

    def p(self, name: str) -> float:
        return self.params[name].value

    @property
    def flying(self) -> bool:
        return bool(self.air.flying[self.i])

    @property
    def position(self) -> np.ndarray:
        return self.air.state[self.i, :3].copy()

    @property
    def hovering(self) -> bool:
        """In multirotor (rotor-borne) flight."""
        return bool(self.air.hover[self.i]) and self.flying

    def say(self, severity: int, text: str) -> None:
        self.outbox.append(downlink.statustext(severity, text))

    def ack(self, msg, result: int):
        return downlink.command_ack(msg.command, result, msg.get_srcSystem(),
                                    msg.get_srcComponent())

    def landed_state(self) -> int:
        if not self.flying:
            return A.MAV_LANDED_STATE_ON_GROUND
        if self.landing:
            return A.MAV_LANDED_STATE_LANDING
        return A.MAV_LANDED_STATE_IN_AIR

    def system_status(self) -> int:
        """``GCS_MAVLINK_Plane::vehicle_system_status`` / ``GCS_MAVLINK_Copter``: EMERGENCY when
        crashed (Plane), CRITICAL in a failsafe, ACTIVE flying, STANDBY on the ground."""
        if self.crashed:
            return A.MAV_STATE_EMERGENCY if self.frame is not Frame.COPTER else \
                A.MAV_STATE_CRITICAL
        if self.failsafe:
            return A.MAV_STATE_CRITICAL
        return A.MAV_STATE_ACTIVE if self.flying else A.MAV_STATE_STANDBY

    def heartbeat(self):
        """HEARTBEAT as this firmware fills it (:func:`companion.mavlink.frames.base_mode`)."""
        base = frames.base_mode(self.frame, int(self.mode), self.armed,
                                position_control=self.position_control())
        return mav.MAVLink_heartbeat_message(self.frame.mav_type, A.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                             base, int(self.mode), self.system_status(), 3)

    def vtol_state(self) -> int:
        """EXTENDED_SYS_STATE.vtol_state (``GCS_MAVLINK_Plane::vtol_state``): UNDEFINED unless a
        QuadPlane, which reports MC on its rotors and FW in wing-borne flight; Copter keeps the
        common UNDEFINED."""
        if self.frame is not Frame.QUADPLANE:
            return A.MAV_VTOL_STATE_UNDEFINED
        return A.MAV_VTOL_STATE_MC if self.hovering or not self.flying else \
            A.MAV_VTOL_STATE_FW

    def position_control(self) -> bool:
        """Copter's horizontal position controller runs (sets GUIDED_ENABLED); Plane: unused."""
        return False

    def selectable(self, mode: enum.IntEnum) -> bool:
        return frames.selectable(self.frame, mode)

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
        replies = handler(msg, now) or [] if handler else []
        self.conformance += conformance.refusals(msg, replies, t=now, sysid=self.sysid,
                                                 frame=self.frame.value)
        return replies

    def ignored(self, msg, now: float, why: str) -> None:
        """Log that the firmware silently drops ``msg`` (from a peer) because ``why``; the
        caller cites the ArduPilot source that drops it."""
        self.conformance.append(conformance.entry(msg, t=now, sysid=self.sysid,
                                                  frame=self.frame.value,
                                                  outcome=f"ignored:{why}"))

    def is_gcs(self, sysid: int) -> bool:
        """``GCS::sysid_is_gcs``: MAV_GCS_SYSID, or the range up to MAV_GCS_SYSID_HI when that
        is at least MAV_GCS_SYSID (ArduPilot master; SYSID_MYGCS before 4.7)."""
        lo, hi = int(self.p("MAV_GCS_SYSID")), int(self.p("MAV_GCS_SYSID_HI"))
        return sysid == lo or lo <= sysid <= hi

    def _gcs_traffic(self, msg, now: float) -> None:
        """``GCS_MAVLINK::handle_heartbeat`` / ``handle_rc_channels_override`` /
        ``handle_manual_control``: only traffic from the GCS sysid feeds the failsafe."""
        if not self.is_gcs(msg.get_srcSystem()):
            return
        self.gcs_heard = now
        if self.failsafe:
            # Plane ``failsafe_long_off_event`` / Copter ``failsafe_gcs_off_event``: the flag
            # clears, the mode is not restored
            self.failsafe = False
            self.say(A.MAV_SEVERITY_INFO, "GCS Failsafe Cleared")

    def _on_heartbeat(self, msg, now):
        self._gcs_traffic(msg, now)

    def _on_rc_channels_override(self, msg, now):
        self._gcs_traffic(msg, now)

    def _on_manual_control(self, msg, now):
        self._gcs_traffic(msg, now)

    def _on_set_mode(self, msg, now):
        """``GCS_MAVLINK::handle_set_mode``: the rules of DO_SET_MODE (``_set_mode_common``),
        answered by a COMMAND_ACK whose command is the message id, 11 ("extraordinarily
        improper", says the source, but that is what a GCS gets)."""
        result = self._set_mode_common(msg.base_mode, msg.custom_mode, now)
        return [downlink.command_ack(mav.MAVLINK_MSG_ID_SET_MODE, result, msg.get_srcSystem(),
                                     msg.get_srcComponent())]

    def _on_command_long(self, msg, now):
        return self._command(msg, now, None)

    def _on_command_int(self, msg, now):
        return self._command(msg, now, msg)

    def _command(self, msg, now, as_int):
        """One COMMAND_LONG / COMMAND_INT, exactly one COMMAND_ACK
        (``GCS_MAVLINK::handle_command_long`` → ``try_command_long_as_command_int``)."""
        c = msg.command
        if c == A.MAV_CMD_COMPONENT_ARM_DISARM:
            return [self.ack(msg, self._arm_disarm(msg, now))]
        if c == A.MAV_CMD_DO_SET_MODE:
            return [self.ack(msg, self._do_set_mode(msg, now))]
        if c in (A.MAV_CMD_REQUEST_MESSAGE, A.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                 A.MAV_CMD_GET_HOME_POSITION):
            return self._request_message(msg, now)
        if c == A.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._message_interval(msg)
        if c == A.MAV_CMD_DO_REPOSITION and as_int is None:
            # commands that carry a location have no COMMAND_LONG form
            # (``try_command_long_as_command_int``; autotest
            # COMMAND_LONG_positional_command_int_only)
            return [self.ack(msg, A.MAV_RESULT_COMMAND_INT_ONLY)]
        if c == A.MAV_CMD_MISSION_START:
            # ``handle_command_mission_start``: first/last item params must be 0
            if msg.param1 != 0 or msg.param2 != 0:
                return [self.ack(msg, A.MAV_RESULT_DENIED)]
        result = self.frame_command(msg, now, as_int)
        if result is None:
            return [self.ack(msg, A.MAV_RESULT_UNSUPPORTED)]  # unknown to this firmware
        return [self.ack(msg, result)]

    def _arm_disarm(self, msg, now) -> int:
        """``GCS_MAVLINK::handle_command_component_arm_disarm``: 1 arms, 0 disarms (forced with
        21196), anything else UNSUPPORTED; already in the state asked → ACCEPTED."""
        if msg.param1 == 1:
            if not self.armed:
                self.armed = True
                self.armed_on_ground = now if not self.flying else math.inf
            return A.MAV_RESULT_ACCEPTED
        if msg.param1 != 0:
            return A.MAV_RESULT_UNSUPPORTED
        if self.armed and self.flying and msg.param2 != FORCE_DISARM:
            self.say(A.MAV_SEVERITY_WARNING, "Disarm refused: flying")
            return A.MAV_RESULT_FAILED
        if self.flying:
            self.crash(self.position)  # a forced disarm in the air drops it
        self.armed = False
        return A.MAV_RESULT_ACCEPTED

    def _do_set_mode(self, msg, now) -> int:
        return self._set_mode_common(msg.param1, msg.param2, now)

    def _set_mode_common(self, base_mode: float, custom_mode: float, now) -> int:
        """``GCS_MAVLINK::_set_mode_common``: CUSTOM_MODE_ENABLED with a known mode → set it
        (ACCEPTED) or FAILED if it cannot be entered; anything else DENIED."""
        if not (math.isfinite(base_mode) and int(base_mode) &
                A.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
            return A.MAV_RESULT_DENIED
        mode = uplink.mode_from_set_mode(base_mode, custom_mode, self.modes)
        if mode is None or not self.selectable(mode) or not self.set_mode(mode, now):
            return A.MAV_RESULT_FAILED
        return A.MAV_RESULT_ACCEPTED

    def _request_message(self, msg, now: float) -> list:
        """REQUEST_MESSAGE / REQUEST_AUTOPILOT_CAPABILITIES / GET_HOME_POSITION
        (``GCS_MAVLINK::handle_command_request_message``,
        ``handle_command_request_autopilot_capabilities``, ``handle_command_get_home_position``)."""
        c = msg.command
        if c == A.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            if msg.param1 != 1:
                return [self.ack(msg, A.MAV_RESULT_FAILED)]
            wanted = mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION
        elif c == A.MAV_CMD_GET_HOME_POSITION:
            wanted = mav.MAVLINK_MSG_ID_HOME_POSITION
        else:
            wanted = int(msg.param1) if math.isfinite(msg.param1) else -1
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
        # COMPONENT_METADATA 397, ...) -> FAILED
        if wanted not in STREAMABLE:
            return [self.ack(msg, A.MAV_RESULT_FAILED)]
        return [self.ack(msg, A.MAV_RESULT_ACCEPTED), ("request", wanted)]

    def _message_interval(self, msg) -> list:
        """``GCS_MAVLINK::handle_command_set_message_interval``: param3 must be 0 (NaN → DENIED),
        an id it cannot stream → DENIED; −1 stops, 0 restores the default."""
        if not (math.isfinite(msg.param1) and math.isfinite(msg.param2)) or msg.param3 != 0:
            return [self.ack(msg, A.MAV_RESULT_DENIED)]
        if int(msg.param1) not in STREAMABLE:  # (each id would grow the link's schedule)
            return [self.ack(msg, A.MAV_RESULT_DENIED)]
        return [self.ack(msg, A.MAV_RESULT_ACCEPTED),
                ("interval", int(msg.param1), float(msg.param2))]

    def _on_set_position_target_local_ned(self, msg, now):
        self.setpoint_local(msg, now)

    def _on_set_position_target_global_int(self, msg, now):
        self.setpoint_global(msg, now)

    # identity, home and modes as ArduPilot reports them
    def banner(self) -> str:
        """The firmware line of ``GCS_MAVLINK::send_banner``."""
        name = "ArduCopter" if self.frame is Frame.COPTER else "ArduPlane"
        major, minor, patch = downlink.FIRMWARE_VERSION
        return f"{name} V{major}.{minor}.{patch} ({downlink.FIRMWARE_HASH.decode()})"

    def autopilot_version(self):
        """AUTOPILOT_VERSION of this frame; the board serial (uid2) is per vehicle."""
        return downlink.autopilot_version(frames.capabilities(self.frame),
                                          b"SKYLANE\0" + int(self.sysid).to_bytes(4, "big"))

    def home_position(self, now: float):
        """HOME_POSITION; ``now`` [s] since boot stamps it."""
        return downlink.home_position(self.geo, self.home, self.origin, int(now * 1e6))

    def gps_global_origin(self, now: float):
        return downlink.gps_global_origin(self.geo, self.origin, int(now * 1e6))

    def available_modes(self, index: int) -> list:
        """AVAILABLE_MODES for REQUEST_MESSAGE(435, index): every mode for 0, else that one
        (``GCS_MAVLINK::send_available_modes``), in ``frames.available_modes`` order; Plane
        marks INITIALISING NOT_USER_SELECTABLE."""
        modes = frames.available_modes(self.frame)
        wanted = range(1, len(modes) + 1) if index == 0 else \
            ([index] if 1 <= index <= len(modes) else [])
        return [downlink.available_modes(i, len(modes), int(modes[i - 1]),
                                         frames.mode_name(self.frame, modes[i - 1]),
                                         frames.selectable(self.frame, modes[i - 1]))
                for i in wanted]

    def _on_timesync(self, msg, now):
        if msg.tc1 == 0:
            return [downlink.timesync_reply(msg, int(now * 1e9))]

    # -- timers ------------------------------------------------------------------------------------

    def tick(self, now: float) -> list:
        """Timers: upload retries, the GCS failsafe, then the frame's own (take-off and landing
        completion, timeouts, mission progress)."""
        self._retry_upload(now)
        if math.isfinite(self.gcs_heard) and not self.failsafe and \
                now - self.gcs_heard > self.gcs_timeout() and self.gcs_failsafe_enabled():
            # the timers run only once the GCS has been seen (``Plane::check_long_failsafe``,
            # ``Copter::failsafe_gcs_check``)
            self.failsafe = True
            self.on_gcs_lost(now)
        self.frame_tick(now)
        return self._drain()

    def _drain(self) -> list:
        msgs, self.outbox = self.outbox, []
        return msgs

    def mission_progress(self) -> None:
        """AUTO: MISSION_ITEM_REACHED for each route waypoint passed."""
        if self.mode != self.modes["AUTO"] or not self.route_items:
            return
        leg = int(self.air.leg[self.i])
        while self.last_leg < leg and self.last_leg < len(self.route_items):
            self.outbox.append(downlink.mission_item_reached(self.route_items[self.last_leg]))
            self.last_leg += 1
            if self.last_leg < len(self.route_items):
                self.mission_current = self.route_items[self.last_leg]

    def touch_down(self, ground: float) -> None:
        """On the ground after a landing: motors stop, it disarms (Q and C disarm once landed)."""
        self.air.land(self.i, ground)
        self.landing = False
        self.armed = False
        self.say(A.MAV_SEVERITY_INFO, "Landed, disarmed")

    def crash(self, where: np.ndarray) -> None:
        """Ground truth: the vehicle touched the terrain; it stops where it hit."""
        self.air.land(self.i, float(where[2]))
        self.air.state[self.i, :3] = where
        self.armed = False
        self.crashed = True
        self.landing = False
        self.say(A.MAV_SEVERITY_EMERGENCY, "Crash: touched terrain")

    # -- the frame's part ------------------------------------------------------------------------

    def set_mode(self, mode, now: float) -> bool:  # pragma: no cover - abstract
        raise NotImplementedError

    def frame_command(self, msg, now: float, as_int) -> int | None:  # pragma: no cover
        """MAV_RESULT of a command the frame handles, None = UNSUPPORTED."""
        raise NotImplementedError

    def setpoint_global(self, msg, now: float) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def setpoint_local(self, msg, now: float) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def frame_tick(self, now: float) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def route_done(self, now: float) -> list:  # pragma: no cover - abstract
        raise NotImplementedError

    def fly_mission(self, start_seq: int) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def gcs_failsafe_enabled(self) -> bool:  # pragma: no cover - abstract
        raise NotImplementedError

    def gcs_timeout(self) -> float:  # pragma: no cover - abstract
        raise NotImplementedError

    def on_gcs_lost(self, now: float) -> None:  # pragma: no cover - abstract
        raise NotImplementedError


def make_autopilot(index: int, sysid: int, air: Airframe, geo: codec.GeoFrame,
                   params: dict[str, Param], home: np.ndarray, frame: Frame) -> Autopilot:
    """The autopilot of ``frame``: ArduPlane (plain or QuadPlane) or ArduCopter."""
    from simulator.mavlink.copter import CopterAutopilot
    from simulator.mavlink.plane import PlaneAutopilot

    cls = CopterAutopilot if frame is Frame.COPTER else PlaneAutopilot
    return cls(index, sysid, air, geo, params, home, frame)

"""How the companion flies each ArduPilot frame: one driver contract, one driver per frame,
using only commands that firmware accepts (``shared/reference/ardupilot.md`` §0, §3).

A driver is stateless: it reads the companion's bookkeeping of one vehicle (mode and armed
state from its heartbeats, parameters it reported, height above home, acknowledged commands)
and sends the next MAVLink message(s) towards what the runtime wants. Every method may be
called repeatedly: what a lossy link ate is simply sent again.

- **Plane** (ArduPlane, Q_ENABLE=0): take-off by TAKEOFF mode after setting TKOFF_ALT
  (NAV_TAKEOFF as a command is FAILED on a plane: ``handle_command_MAV_CMD_NAV_TAKEOFF``);
  path following by DO_REPOSITION carrots (COMMAND_INT only; SET_POSITION_TARGET_GLOBAL_INT
  lat/lon are ignored by ``GCS_MAVLINK_Plane::handle_set_position_target_global_int``); speed
  by DO_CHANGE_SPEED airspeed, re-sent after every mode change (``Mode::enter`` resets it).
- **QuadPlane** (Q_ENABLE=1): GUIDED, arm, NAV_TAKEOFF with the climb (vertical, from the
  current altitude: ``QuadPlane::do_user_takeoff``); hand-over only once the climb is over (a
  DO_REPOSITION ends it: ``Plane::set_guided_WP``); lands by QLAND (NAV_VTOL_LAND is a
  mission item only).
- **Copter** (ArduCopter): GUIDED, arm, NAV_TAKEOFF to metres above home
  (``Mode::do_user_takeoff``); position targets by SET_POSITION_TARGET_GLOBAL_INT (a position
  target never times out, unlike velocity ones: GUID_TIMEOUT); DO_CHANGE_SPEED ground speed;
  lands by LAND (in place), holds by LOITER.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink import codec
from companion.mavlink.codec import CopterMode, PlaneMode
from companion.mavlink.frames import Frame, frame_of

#: A departure step is re-sent after this much vehicle time without its effect [s].
RETRY_S = 1.5
#: Defaults of the parameters the drivers read when a vehicle did not report them.
DEFAULTS = {"Q_TRANS_DECEL": 2.0, "Q_WP_ACCEL": 100.0, "WPNAV_ACCEL": 250.0,
            "Q_WP_SPEED_UP": 250.0, "WPNAV_SPEED_UP": 250.0, "NAVL1_PERIOD": 17.0,
            "NAVL1_DAMPING": 0.75}
#: Loiter radius of a plane's route carrot [m]: well inside the L1 distance it runs ahead.
CARROT_RADIUS_M = 10.0
#: A plane's carrot is the predicted path's point this many L1 times ahead, then pushed on
#: along the path's tangent there beyond the capture reach (CAPTURE_L1S): GUIDED's capture
#: steers by the target's bearing (``AP_L1_Control::update_loiter``), which then leads the
#: plane's heading by the path's turn over about that lead, while the point itself keeps
#: the plane drawn onto the path. Measured on Midtown-50 planes at 4x (one run each): 1.5
#: L1 times pushed along the bearing cut corners by the chord (into corner buildings 60 m
#: inside their turns); 0.5 along the tangent lost the pull onto the path (tracking margins
#: 0.95 -> 1.55 m median, 36 -> 212 activations, 3 collisions); 1.0 along the tangent: 28
#: activations, 0 collisions.
CARROT_L1S = 1.0
#: A plane's carrot is sent at least this many L1 distances (plus its loiter radius) from
#: the vehicle: one L1 more than the circle's capture needs, for the way the vehicle flies
#: before it arrives (the telemetry it was computed from is a link and a loop pass old).
CAPTURE_L1S = 2.0
#: Guided look-ahead of a copter [s] (its position controller tracks a near target).
LOOKAHEAD_S = 2.0
#: L1 distance per (ground speed x damping x period): 1/pi (``AP_L1_Control``).
L1_TIME_PER_PERIOD = 0.3183099


def plane_lead_s(period: float, damping: float) -> float:
    """A plane's carrot lead [s]: CARROT_L1S L1 times for NAVL1_PERIOD [s] and
    NAVL1_DAMPING (see :meth:`PlaneDriver.lead_s`)."""
    return max(LOOKAHEAD_S, CARROT_L1S * L1_TIME_PER_PERIOD * damping * period)


def plane_capture_reach(period: float, damping: float, ground_speed: float) -> float:
    """The least distance [m] of a plane's guided target at ``ground_speed`` [m/s]:
    CAPTURE_L1S L1 distances (NAVL1_PERIOD [s], NAVL1_DAMPING) beyond its loiter circle
    (see :meth:`PlaneDriver.capture_reach`)."""
    return CAPTURE_L1S * L1_TIME_PER_PERIOD * damping * period * ground_speed + \
        CARROT_RADIUS_M


#: Parameter prefixes only one firmware has: ArduCopter's (AC_WPNav); ArduPlane's own, and the
#: QuadPlane Q_ group, which exists only once Q_ENABLE=1 (``QuadPlane::var_info``: Q_ENABLE is
#: AP_PARAM_FLAG_ENABLE, the rest of the group hidden while it is 0). A read of a parameter the
#: vehicle does not have goes unanswered (``GCS_MAVLINK::param_io_timer``).
COPTER_ONLY = ("WPNAV_",)
PLANE_ONLY = ("RLL2SRV_", "PTCH2SRV_", "TECS_", "AIRSPEED_", "TKOFF_", "NAVL1_", "Q_")


def has_param(name: str, heartbeat_type: int, q_enable: float | None) -> bool:
    """The vehicle's firmware (HEARTBEAT.type, and Q_ENABLE once read) has parameter ``name``
    (a Q_ parameter: False until Q_ENABLE is known to be 1; it is asked for then)."""
    copter = frame_of(heartbeat_type, None) is Frame.COPTER
    if name.startswith(COPTER_ONLY):
        return copter
    if name.startswith(PLANE_ONLY):
        if name.startswith("Q_") and name != "Q_ENABLE":
            return not copter and q_enable is not None and q_enable >= 1
        return not copter
    return True


def _command(c, command: int, *params: float) -> None:
    p = list(params) + [0.0] * (7 - len(params))
    c.link.mav.command_long_send(c.sysid, 1, command, 0, *p)


#: Telemetry the companion reads (``CompanionRuntime._on_message``); with no ground station
#: behind it, it stops the rest on its own link. ArduPilot keeps message intervals per
#: channel (``GCS_MAVLINK::set_mavlink_message_id_interval``, −1 = stop), so a GCS on another
#: port keeps its streams. (50 planes at 4x real time send ~5,000 messages a second; the
#: unread 43 % of them kept the link loop seconds behind the vehicles.)
UNREAD_TELEMETRY = ("LOCAL_POSITION_NED", "GPS_RAW_INT", "SYS_STATUS", "BATTERY_STATUS",
                    "SYSTEM_TIME", "MISSION_CURRENT", "EXTENDED_SYS_STATE")


def stop_unread_telemetry(c) -> None:
    """SET_MESSAGE_INTERVAL −1 for each of UNREAD_TELEMETRY on vehicle ``c``'s link
    (``handle_command_set_message_interval``: param3 must be 0)."""
    for name in UNREAD_TELEMETRY:
        msg_id = getattr(mav, f"MAVLINK_MSG_ID_{name}")
        _command(c, mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, -1)


def set_mode(c, mode: int) -> None:
    """DO_SET_MODE with CUSTOM_MODE_ENABLED (``GCS_MAVLINK::_set_mode_common``)."""
    _command(c, mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)


def set_param(c, name: str, value: float, integer: bool = False) -> None:
    """PARAM_SET (the vehicle echoes PARAM_VALUE)."""
    kind = mav.MAV_PARAM_TYPE_INT16 if integer else mav.MAV_PARAM_TYPE_REAL32
    c.link.mav.param_set_send(c.sysid, 1, name.encode(), float(value), kind)


def arm(c) -> None:
    _command(c, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)


def _due(c, key: str, t: float) -> bool:
    """Rate limit of one departure step (vehicle time)."""
    if t - c.sent.get(key, -math.inf) < RETRY_S:
        return False
    c.sent[key] = t
    return True


def _vertical_takeoff(c, climb_to: float, t: float) -> None:
    """NAV_TAKEOFF from the ground; a vehicle found already in the air (a companion restarted
    during its climb: NAV_TAKEOFF needs it landed, ``do_user_takeoff``) is raised straight up
    instead by a target over where it is (a copter's position target; a hovering QuadPlane
    takes the altitude, ``handle_change_alt_request``)."""
    if c.rel_alt < 0.5:
        if c.acks.get(mav.MAV_CMD_NAV_TAKEOFF) == mav.MAV_RESULT_ACCEPTED and c.armed:
            return  # climbing already; its telemetry is behind. Again it would be FAILED
            # ("Already flying": ``Mode::do_user_takeoff`` / ``QuadPlane::do_user_takeoff``)
        # retried on this vehicle's own clock: by then everything it sent before, the ACK
        # included, has been read (the fleet's clock runs ahead of a link that is behind)
        if _due(c, "takeoff", c.clock if math.isfinite(c.clock) else t):
            c.acks.pop(mav.MAV_CMD_NAV_TAKEOFF, None)
            _command(c, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, float(climb_to))
    elif "takeoff" not in c.sent and c.latlon is not None and _due(c, "raise", t):
        lat, lon = c.latlon
        # the position for a copter; the altitude alone for a QuadPlane, whose firmware
        # ignores lat/lon (``GCS_MAVLINK_Plane::handle_set_position_target_global_int``)
        mask = codec.POSITION_ONLY if c.frame is Frame.COPTER else codec.ALTITUDE_ONLY
        c.link.mav.send(codec.position_target_global(
            c.sysid, lat, lon, climb_to, mask, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT))


class Driver:
    """The contract: departure, hand-over, steering, speed, the ways out, and safe stops."""

    frame: Frame
    guided: int
    loiter: int
    #: the modes the companion flies it in (departure and route): leaving them for another
    #: (a pilot, a ground station, a failsafe) releases it from the companion's control
    flight_modes: tuple[int, ...]

    def param(self, c, name: str) -> float:
        return c.params.get(name, DEFAULTS.get(name, math.nan))

    def depart(self, c, climb_to: float, t: float) -> None:  # pragma: no cover - abstract
        """Send the next step of a take-off to ``climb_to`` [m above home]."""
        raise NotImplementedError

    def climbed(self, c, climb_to: float) -> bool:
        """The take-off is over and guided flight may take over."""
        return c.rel_alt >= climb_to - 1.5

    def climb_rate(self, c) -> float:
        """Vertical climb rate of a vertical take-off [m/s]."""
        return 2.5

    def lead_s(self, c) -> float:
        """How far ahead on its route the guided target runs [s of flight]."""
        return LOOKAHEAD_S

    def capture_reach(self, c, ground_speed: float) -> float:
        """The least distance [m] of a guided target from the vehicle at ``ground_speed``
        [m/s] (0: none; a copter's position controller flies to a near target)."""
        return 0.0

    def goto(self, c, lat: float, lon: float, alt_amsl: float) -> None:
        """The next guided target (a carrot ahead on the route)."""
        c.link.mav.send(codec.reposition(c.sysid, lat, lon, alt_amsl))

    def speed(self, c, mps: float) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def hold(self, c, lat: float, lon: float, alt_amsl: float, radius: float) -> None:
        """Circle (plane) or hover (copter) at a holding point: DO_REPOSITION with a radius."""
        c.link.mav.send(codec.reposition(c.sysid, lat, lon, alt_amsl, radius))

    #: the mode of a vertical landing, None for a frame that cannot land vertically
    land_mode: int | None = None

    def approach(self, c, lat: float, lon: float, alt_amsl: float, t: float,
                 reach: float) -> None:
        """Fly to a landing column's top and hover over it (vertical landing frames only;
        ``reach`` [m]: how far out it starts braking for it, where the firmware asks):
        the landing mode comes only once it is there. Its mode lands where the vehicle
        stops, and from cruise that point was where telemetry a second old and the wind
        put it: QuadPlanes of campaign-100 came down 7-9 m past their checked columns, into
        the buildings beside them."""
        self.goto(c, lat, lon, alt_amsl)

    def stop_distance(self, c, speed: float) -> float:
        """How far it travels before a vertical landing starts descending [m]."""
        return 0.0

    def safe_mode(self, climbing_vertically: bool) -> int:
        """The mode an airborne vehicle is left in when the companion stops."""
        return self.loiter


def guided_takeoff(driver: Driver, c, climb_to: float, t: float) -> None:
    """A QuadPlane's and a copter's departure: GUIDED, arm, then the vertical take-off."""
    if c.mode != driver.guided:
        if _due(c, "mode", t):
            set_mode(c, driver.guided)
        return
    if not c.armed:
        if _due(c, "arm", t):
            arm(c)
        return
    _vertical_takeoff(c, climb_to, t)


#: A plane's TAKEOFF climbs to this far above the height it is handed over at [m].
TAKEOFF_BEYOND_M = 15.0


class PlaneDriver(Driver):
    frame = Frame.PLANE
    guided = PlaneMode.GUIDED
    loiter = PlaneMode.LOITER
    flight_modes = (PlaneMode.TAKEOFF, PlaneMode.GUIDED)

    def depart(self, c, climb_to: float, t: float) -> None:
        """TKOFF_ALT (read back), arm, TAKEOFF (``ModeTakeoff::update``). TKOFF_ALT is set
        TAKEOFF_BEYOND_M above the hand-over height: TAKEOFF flattens its climb into
        TKOFF_ALT, and a plane levelling off a few metres up in a street, below the climb its
        departure was checked for, hit the building ahead (Midtown); handed over while
        still climbing, GUIDED carries the climb on to the mission altitude."""
        target = climb_to + TAKEOFF_BEYOND_M
        if abs(c.params.get("TKOFF_ALT", math.nan) - target) > 0.05:
            if _due(c, "tkoff_alt", t):
                set_param(c, "TKOFF_ALT", target)
            return
        if not c.armed:
            if _due(c, "arm", t):
                arm(c)
            return
        if c.mode != PlaneMode.TAKEOFF and _due(c, "mode", t):
            set_mode(c, PlaneMode.TAKEOFF)

    def climbed(self, c, climb_to: float) -> bool:
        return c.rel_alt >= climb_to  # still climbing to TKOFF_ALT, TAKEOFF_BEYOND_M higher

    def lead_s(self, c) -> float:
        """The plane's L1 time: its L1 distance over ground speed, 1/pi NAVL1_DAMPING
        NAVL1_PERIOD (``AP_L1_Control::update_waypoint``, ``_L1_dist``). A carrot nearer
        than L1 is chased as a line through it that L1 guidance aims beyond, overshooting
        every corner; at the L1 distance on the checked path the plane flies L1's own
        pursuit of that path (and stays out of the loiter radius: ardupilot.md §3)."""
        return plane_lead_s(self.param(c, "NAVL1_PERIOD"), self.param(c, "NAVL1_DAMPING"))

    def capture_reach(self, c, ground_speed: float) -> float:
        """GUIDED heads straight for its target only while farther than L1 plus the loiter
        radius from it (``AP_L1_Control::update_loiter``: the circle's radial PD term
        err Kx outweighs the inbound v Kv beyond err = L1, L1 = 1/pi NAVL1_DAMPING
        NAVL1_PERIOD ground speed); nearer, it turns out onto the circle, to the left of a
        clockwise one. A carrot the route's corner or the model's slow start brings nearer
        (Midtown as QuadPlanes: 11 of 13 terrain contacts came 31-56 m from their target)
        is moved out along its bearing to CAPTURE_L1S L1 distances beyond the circle: the
        capture's heading depends on that bearing alone, so the plane steers as the target
        asked, in capture. (Sent from telemetry a second of vehicle time old, at 4x real
        time with 50 planes, a target 1.5 L1 out arrived 42-47 m away: inside the circle's
        reach, and the plane bore off the turn it was asked for into a building.)"""
        return plane_capture_reach(self.param(c, "NAVL1_PERIOD"),
                                   self.param(c, "NAVL1_DAMPING"), ground_speed)

    def goto(self, c, lat: float, lon: float, alt_amsl: float) -> None:
        """DO_REPOSITION carrot with a CARROT_RADIUS_M loiter radius (param3 > 1:
        ``handle_command_int_do_reposition`` → ``ModeGuided::set_radius_and_direction``):
        GUIDED circles its target from the start (``Plane::update_loiter``), so at the
        default WP_LOITER_RAD (60 m) a carrot one L1 distance ahead would be joined as a
        circle; outside a small circle L1 heads straight for it."""
        c.link.mav.send(codec.reposition(c.sysid, lat, lon, alt_amsl, CARROT_RADIUS_M))

    def speed(self, c, mps: float) -> None:
        """DO_CHANGE_SPEED airspeed (within AIRSPEED_MIN..MAX, GUIDED/AUTO only)."""
        _command(c, mav.MAV_CMD_DO_CHANGE_SPEED, 0, float(mps), -1)


#: A QuadPlane's vertical take-off climbs this far above the mission altitude [m].
VTOL_BEYOND_M = 1.5


class QuadPlaneDriver(PlaneDriver):
    frame = Frame.QUADPLANE
    land_mode = PlaneMode.QLAND

    def depart(self, c, climb_to: float, t: float) -> None:
        """GUIDED, arm, NAV_TAKEOFF (param7: the climb from where it is) to VTOL_BEYOND_M
        above ``climb_to``: the transition to the wing starts where the climb is handed
        over, and handed over short of the mission altitude it flew its first leg below it
        while TECS made up the rest (grazing a roof under a route checked at that altitude,
        rush-hour-20)."""
        guided_takeoff(self, c, climb_to + VTOL_BEYOND_M, t)

    def climbed(self, c, climb_to: float) -> bool:
        return c.rel_alt >= climb_to  # still climbing, VTOL_BEYOND_M short of its top

    def climb_rate(self, c) -> float:
        return self.param(c, "Q_WP_SPEED_UP") / 100.0

    def approach(self, c, lat: float, lon: float, alt_amsl: float, t: float,
                 reach: float) -> None:
        """Q_GUIDED_MODE 1 (read back), then DO_REPOSITION to the column with a loiter
        radius of ``reach`` (at least CARROT_RADIUS_M): once on that circle, GUIDED goes over
        to the rotors and hovers over the point (``Plane::update_loiter`` →
        ``QuadPlane::guided_start``), braking from there."""
        if self.param(c, "Q_GUIDED_MODE") != 1:
            if _due(c, "q_guided_mode", t):
                set_param(c, "Q_GUIDED_MODE", 1, integer=True)
            return
        c.link.mav.send(codec.reposition(c.sysid, lat, lon, alt_amsl,
                                         max(CARROT_RADIUS_M, reach)))

    def stop_distance(self, c, speed: float) -> float:
        """Stopping on the rotors from ``speed``: v²/(2 a), a the lower of Q_TRANS_DECEL (the
        braking ``QuadPlane::vtol_position_controller`` plans, POSITION1) and Q_WP_ACCEL (the
        position controller's limit it hands over to)."""
        decel = min(self.param(c, "Q_TRANS_DECEL"), self.param(c, "Q_WP_ACCEL") / 100.0)
        return speed * speed / (2.0 * decel)

    def safe_mode(self, climbing_vertically: bool) -> int:
        return PlaneMode.QLAND if climbing_vertically else PlaneMode.LOITER


class CopterDriver(Driver):
    frame = Frame.COPTER
    guided = CopterMode.GUIDED
    loiter = CopterMode.LOITER
    flight_modes = (CopterMode.GUIDED,)
    land_mode = CopterMode.LAND

    depart = guided_takeoff  # NAV_TAKEOFF param7 = metres above home; re-armed if it
    # disarmed while waiting (``Copter::auto_disarm_check``)

    def climb_rate(self, c) -> float:
        return self.param(c, "WPNAV_SPEED_UP") / 100.0

    def goto(self, c, lat: float, lon: float, alt_amsl: float) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT, the position alone."""
        c.link.mav.send(codec.position_target_global(c.sysid, lat, lon, alt_amsl))

    def speed(self, c, mps: float) -> None:
        """DO_CHANGE_SPEED ground speed (type 1)."""
        _command(c, mav.MAV_CMD_DO_CHANGE_SPEED, 1, float(mps), -1)

    def stop_distance(self, c, speed: float) -> float:
        """LAND holds the stopping point: v²/(2 WPNAV_ACCEL)."""
        return speed * speed / (2.0 * self.param(c, "WPNAV_ACCEL") / 100.0)

    def safe_mode(self, climbing_vertically: bool) -> int:
        return CopterMode.LAND if climbing_vertically else CopterMode.LOITER


DRIVERS = {Frame.PLANE: PlaneDriver(), Frame.QUADPLANE: QuadPlaneDriver(),
           Frame.COPTER: CopterDriver()}


def driver_for(frame: Frame) -> Driver:
    return DRIVERS[frame]

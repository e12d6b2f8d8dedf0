"""What the simulated vehicle decodes: mode requests, guided setpoints and mission items.

The vehicle's half of the MAVLink <-> domain translation, with :mod:`simulator.mavlink.downlink`
(what it sends); the companion's half (the setpoints it sends, the telemetry it reads, the mode
numbers and the frame parser both ends use) lives in ``companion/mavlink/codec.py``, which never
imports this.

Pure functions: no sockets, no globals, no import-time side effects. Decoders turn client
messages into domain targets/items (local ENU of a :class:`~companion.mavlink.geo.GeoFrame`),
returning ``None`` to reject; :func:`encode_mission_item_int` is the inverse used for the
mission download. The behaviour follows ``shared/reference/mavlink.md`` (ArduPilot SITL as seen
by pymavlink, MAVProxy, MAVSDK, QGC).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.mavlink.codec import PlaneMode
from companion.mavlink.geo import (
    GeoFrame,
    body_to_enu,
    deg_to_e7,
    e7_to_deg,
    ned_to_enu,
    valid_latlon,
    wrap_pi,
)
from simulator.mavlink.downlink import i32, vec3

m2 = mavlink2
Message = mavlink2.MAVLink_message

# --- mode requests ---------------------------------------------------------------------------


def mode_from_set_mode(base_mode: float, custom_mode: float,
                       modes: type[enum.IntEnum] = PlaneMode) -> enum.IntEnum | None:
    """Validate a mode request (``SET_MODE`` or ``MAV_CMD_DO_SET_MODE`` param1/param2).

    Returns the requested mode of ``modes`` (:class:`PlaneMode` or :class:`CopterMode`), or
    ``None`` when ``CUSTOM_MODE_ENABLED`` is not set in ``base_mode`` or ``custom_mode`` is not
    an integral mode number of that firmware.
    """
    try:
        base, custom = float(base_mode), float(custom_mode)
    except (TypeError, ValueError):
        return None
    if not (math.isfinite(base) and math.isfinite(custom)) or custom != int(custom):
        return None
    if not int(base) & m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return None
    try:
        return modes(int(custom))
    except ValueError:
        return None


# --- guided setpoints ------------------------------------------------------------------------


@dataclass(frozen=True)
class Target:
    """A guided-mode setpoint in the domain frame.

    Attributes
    ----------
    position_enu : (3,) ndarray or None
        Local ENU position [m].
    velocity_enu : (3,) ndarray or None
        ENU velocity [m/s].
    yaw : float or None
        Compass heading [rad] in [-pi, pi).
    loiter_radius : float or None
        Radius of the circle held at the target [m] (DO_REPOSITION param3); None = WP_LOITER_RAD.
    """

    position_enu: np.ndarray | None = None
    velocity_enu: np.ndarray | None = None
    yaw: float | None = None
    loiter_radius: float | None = None


_POS_IGNORE = 0b111
_VEL_IGNORE = 0b111 << 3
_ACC_IGNORE = 0b111 << 6
_LOCAL_FRAMES = (m2.MAV_FRAME_LOCAL_NED, m2.MAV_FRAME_LOCAL_OFFSET_NED, m2.MAV_FRAME_BODY_NED,
                 m2.MAV_FRAME_BODY_OFFSET_NED)
_BODY_FRAMES = (m2.MAV_FRAME_BODY_NED, m2.MAV_FRAME_BODY_OFFSET_NED)
_AMSL_FRAMES = (m2.MAV_FRAME_GLOBAL, m2.MAV_FRAME_GLOBAL_INT)
# no terrain model on the wire: terrain-relative altitudes are taken as above home
_RELATIVE_FRAMES = (m2.MAV_FRAME_GLOBAL_RELATIVE_ALT, m2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                    m2.MAV_FRAME_GLOBAL_TERRAIN_ALT, m2.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)


def _setpoint_parts(msg: Message):
    """Split a SET_POSITION_TARGET_* type_mask as ArduCopter does: a group (position, velocity,
    acceleration) counts as ignored only when all its three bits are set.

    Returns (use_pos, use_vel, use_yaw) or None when the combination is rejected (FORCE_SET with
    acceleration, acceleration without position and velocity, nothing at all).
    """
    mask = int(msg.type_mask)
    use_pos = mask & _POS_IGNORE != _POS_IGNORE
    use_vel = mask & _VEL_IGNORE != _VEL_IGNORE
    use_acc = mask & _ACC_IGNORE != _ACC_IGNORE
    if use_acc and mask & m2.POSITION_TARGET_TYPEMASK_FORCE_SET:
        return None
    if not (use_pos or use_vel):
        return None  # acceleration only (no such controller here) or nothing usable
    use_yaw = not mask & m2.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    vel = (msg.vx, msg.vy, msg.vz)
    if (use_vel and not all(map(math.isfinite, vel))) or (use_yaw and not math.isfinite(msg.yaw)):
        return None
    return use_pos, use_vel, use_yaw


def decode_position_target_local(msg: Message, current_enu, current_heading: float
                                 ) -> Target | None:
    """Decode SET_POSITION_TARGET_LOCAL_NED (reference section 6).

    Parameters
    ----------
    msg : MAVLink_set_position_target_local_ned_message
    current_enu : (3,) array_like
        Vehicle position [m] (origin of the OFFSET and BODY frames).
    current_heading : float
        Vehicle compass heading [rad] (rotation of the BODY frames).

    Returns
    -------
    Target or None
        ``None`` rejects the setpoint (ArduPilot would stop/hold): unsupported frame, bad
        type_mask combination, non-finite used field. Frames: LOCAL_NED (origin = local frame
        origin), LOCAL_OFFSET_NED (position relative to the vehicle), BODY_NED and
        BODY_OFFSET_NED (position offset and velocity rotated by the heading, yaw relative to
        it). Acceleration and yaw_rate are ignored.
    """
    if msg.coordinate_frame not in _LOCAL_FRAMES:
        return None
    parts = _setpoint_parts(msg)
    if parts is None:
        return None
    use_pos, use_vel, use_yaw = parts
    body = msg.coordinate_frame in _BODY_FRAMES
    position = velocity = yaw = None
    if use_pos:
        ned = (msg.x, msg.y, msg.z)
        if not all(map(math.isfinite, ned)):
            return None
        position = body_to_enu(ned, current_heading) if body else ned_to_enu(np.array(ned))
        if msg.coordinate_frame != m2.MAV_FRAME_LOCAL_NED:
            position = position + vec3(current_enu)
    if use_vel:
        ned = (msg.vx, msg.vy, msg.vz)
        velocity = body_to_enu(ned, current_heading) if body else ned_to_enu(np.array(ned))
    if use_yaw:
        yaw = wrap_pi(msg.yaw + (current_heading if body else 0.0))
    return Target(position, velocity, yaw)


#: Largest altitude a Location holds [m] (libraries/AP_Common/Location.h, LOCATION_ALT_MAX_M:
#: int32 cm): ArduPilot refuses a mission item (MAV_MISSION_INVALID_PARAM7,
#: ``AP_Mission::mavlink_int_to_mission_cmd``) or a DO_REPOSITION (DENIED) beyond it.
LOCATION_ALT_MAX_M = 83000.0


def _global_to_enu(lat_e7: int, lon_e7: int, alt: float, coord_frame: int, frame: GeoFrame,
                   home_alt: float) -> np.ndarray | None:
    """lat/lon [degE7] and an altitude [m] in ``coord_frame`` to local ENU; None if invalid."""
    lat, lon = e7_to_deg(lat_e7), e7_to_deg(lon_e7)
    if not valid_latlon(lat, lon) or not math.isfinite(alt):
        return None
    if coord_frame in _RELATIVE_FRAMES:
        alt = alt + home_alt
    elif coord_frame not in _AMSL_FRAMES:
        return None
    return np.array(frame.geodetic_to_enu(lat, lon, alt))


def decode_position_target_global(msg: Message, frame: GeoFrame, home_alt: float
                                  ) -> Target | None:
    """Decode SET_POSITION_TARGET_GLOBAL_INT (reference section 6).

    lat_int/lon_int [degE7]; alt [m] AMSL in GLOBAL_INT (5), above home (``home_alt`` [m AMSL])
    in GLOBAL_RELATIVE_ALT_INT (6) and GLOBAL_TERRAIN_ALT_INT (11, no terrain on the wire); the
    non-INT frame numbers 0/3/10 are accepted alike. Velocity is NED [m/s], yaw absolute.
    ``None`` rejects: other frames, bad lat/lon, non-finite used fields, bad type_mask.
    """
    if msg.coordinate_frame not in _AMSL_FRAMES + _RELATIVE_FRAMES:
        return None
    parts = _setpoint_parts(msg)
    if parts is None:
        return None
    use_pos, use_vel, use_yaw = parts
    position = velocity = yaw = None
    if use_pos:
        position = _global_to_enu(msg.lat_int, msg.lon_int, msg.alt, msg.coordinate_frame, frame,
                                  home_alt)
        if position is None:
            return None
    if use_vel:
        velocity = ned_to_enu(np.array([msg.vx, msg.vy, msg.vz]))
    if use_yaw:
        yaw = wrap_pi(msg.yaw)
    return Target(position, velocity, yaw)


def decode_reposition(msg: Message, frame: GeoFrame, home_alt: float
                      ) -> tuple[Target, float | None, bool] | None:
    """Decode COMMAND_INT MAV_CMD_DO_REPOSITION.

    x/y = lat/lon [degE7], z = altitude [m] in the command's frame (as for setpoints), param1 =
    ground speed [m/s] (<= 0 or NaN, e.g. -1 -> ``None`` = default), param2 bit CHANGE_MODE,
    param3 = loiter radius [m] (ArduPlane; <= 0 or NaN -> ``None`` = WP_LOITER_RAD), param4 = yaw
    [deg] (NaN -> ``None``; ArduPlane reads it as loiter direction).

    Returns
    -------
    (Target, speed, change_mode) or None
        ``None`` if not DO_REPOSITION, unsupported frame, bad lat/lon or altitude.
    """
    if msg.command != m2.MAV_CMD_DO_REPOSITION:
        return None
    if not abs(msg.z) <= LOCATION_ALT_MAX_M:  # GCS_MAVLINK::handle_command_int_do_reposition
        return None
    position = _global_to_enu(msg.x, msg.y, msg.z, msg.frame, frame, home_alt)
    if position is None:
        return None
    speed = float(msg.param1) if math.isfinite(msg.param1) and msg.param1 > 0 else None
    change_mode = math.isfinite(msg.param2) and bool(
        int(msg.param2) & m2.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE)
    yaw = wrap_pi(math.radians(msg.param4)) if math.isfinite(msg.param4) else None
    radius = float(msg.param3) if math.isfinite(msg.param3) and 0 < msg.param3 < 10_000 else None
    return Target(position, None, yaw, radius), speed, change_mode


# --- missions --------------------------------------------------------------------------------


@dataclass(frozen=True)
class MissionItem:
    """One mission item in the domain frame.

    Attributes
    ----------
    seq, command, frame : int
        Sequence number, MAV_CMD, MAV_FRAME as received (kept for the download echo).
    position_enu : (3,) ndarray or None
        Local ENU position [m] for items in a global frame with a location; ``None`` for items
        without one (frame MISSION, or lat = lon = 0 meaning "here" in ArduPilot).
    p1, p2, p3, p4 : float
        Params 1-4 (NaN allowed: "unchanged/default" for many commands).
    autocontinue : bool
    alt_enu : float or None
        Local z [m] of the item's altitude, also set when lat = lon = 0 (e.g. NAV_TAKEOFF);
        without a location it is ``alt_amsl - alt0`` (no Earth-curvature term).

    Notes
    -----
    Params 5-7 of items without a location (frame MISSION) are not kept; they are sent back
    as 0 on download.
    """

    seq: int
    command: int
    frame: int
    position_enu: np.ndarray | None
    p1: float = 0.0
    p2: float = 0.0
    p3: float = 0.0
    p4: float = 0.0
    autocontinue: bool = True
    alt_enu: float | None = None


def decode_mission_item_int(msg: Message, frame: GeoFrame, home_alt: float
                            ) -> MissionItem | None:
    """MISSION_ITEM_INT to a :class:`MissionItem`.

    Frames GLOBAL (0) / GLOBAL_INT (5): z [m AMSL]; GLOBAL_RELATIVE_ALT (3) / _INT (6) and the
    terrain frames (10/11, no terrain on the wire): z [m] above home (``home_alt`` [m AMSL]);
    MISSION (2): no position. ``None`` (reject) for other frames, bad lat/lon or a non-finite z.
    """
    coord = msg.frame
    position = alt_enu = None
    if coord in _AMSL_FRAMES + _RELATIVE_FRAMES:
        if msg.x == 0 and msg.y == 0:
            if not math.isfinite(msg.z):
                return None
            alt_enu = msg.z + (home_alt if coord in _RELATIVE_FRAMES else 0.0) - frame.alt0
        else:
            position = _global_to_enu(msg.x, msg.y, msg.z, coord, frame, home_alt)
            if position is None:
                return None
            alt_enu = float(position[2])
    elif coord != m2.MAV_FRAME_MISSION:
        return None
    return MissionItem(int(msg.seq), int(msg.command), int(coord), position, float(msg.param1),
                       float(msg.param2), float(msg.param3), float(msg.param4),
                       bool(msg.autocontinue), alt_enu)


#: Commands whose MISSION_ITEM x/y are not a latitude/longitude (AP_Mission.cpp, the
#: MISSION_ITEM <-> MISSION_ITEM_INT converters): passed through unscaled.
_XY_NOT_LATLON = (m2.MAV_CMD_DO_DIGICAM_CONTROL, m2.MAV_CMD_DO_DIGICAM_CONFIGURE,
                  m2.MAV_CMD_NAV_ATTITUDE_TIME, m2.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW)


def mission_item_to_int(msg: Message) -> Message | int:
    """A float MISSION_ITEM as the MISSION_ITEM_INT ArduPilot turns it into
    (``AP_Mission::convert_MISSION_ITEM_to_MISSION_ITEM_INT``, called from
    ``GCS_MAVLINK::handle_mission_item``), or the MAV_MISSION_RESULT it refuses it with.

    Every field is copied; x/y [deg] become degE7 by a float32 multiplication by 1e7 truncated
    to an integer, as the C code does, after ``check_lat`` (|x| <= 90, else
    INVALID_PARAM5_X) and ``check_lng`` (|y| <= 180, else INVALID_PARAM6_Y); for the commands
    whose x/y are not a location they are copied unscaled.
    """
    x, y = float(msg.x), float(msg.y)
    if msg.command in _XY_NOT_LATLON:
        xi, yi = i32(x), i32(y)
    else:
        if not abs(x) <= 90.0:  # NaN fails too
            return m2.MAV_MISSION_INVALID_PARAM5_X
        if not abs(y) <= 180.0:
            return m2.MAV_MISSION_INVALID_PARAM6_Y
        xi = int(np.float32(x) * np.float32(1e7))
        yi = int(np.float32(y) * np.float32(1e7))
    return m2.MAVLink_mission_item_int_message(
        msg.target_system, msg.target_component, msg.seq, msg.frame, msg.command, msg.current,
        msg.autocontinue, msg.param1, msg.param2, msg.param3, msg.param4, xi, yi, msg.z,
        getattr(msg, "mission_type", 0))


def encode_mission_item_int(item: MissionItem, frame: GeoFrame, home_alt: float,
                            target_system: int, target_component: int, current: bool = False,
                            mission_type: int = 0) -> Message:
    """:class:`MissionItem` to MISSION_ITEM_INT (mission download); inverse of
    :func:`decode_mission_item_int` with z in the item's own altitude frame."""
    x = y = 0
    z = 0.0
    if item.frame in _AMSL_FRAMES + _RELATIVE_FRAMES:
        offset = home_alt if item.frame in _RELATIVE_FRAMES else 0.0
        if item.position_enu is not None:
            lat, lon, alt = frame.enu_to_geodetic(*vec3(item.position_enu))
            x, y, z = deg_to_e7(lat), deg_to_e7(lon), alt - offset
        elif item.alt_enu is not None:
            z = item.alt_enu + frame.alt0 - offset
    return m2.MAVLink_mission_item_int_message(
        int(target_system), int(target_component), int(item.seq), int(item.frame),
        int(item.command), int(current), int(item.autocontinue), item.p1, item.p2, item.p3,
        item.p4, x, y, float(z), int(mission_type))


__all__ = [
    "LOCATION_ALT_MAX_M", "MissionItem", "Target", "decode_mission_item_int",
    "decode_position_target_global", "decode_position_target_local", "decode_reposition",
    "encode_mission_item_int", "mission_item_to_int", "mode_from_set_mode",
]

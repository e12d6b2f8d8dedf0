"""The one place where MAVLink messages and the domain model are translated into each other.

Pure functions: no sockets, no globals, no import-time side effects. Builders take one
vehicle's domain values (state row ``X, Y, Z, PSI, GAMMA, PHI, V`` of :mod:`companion.model`,
ENU velocity, a :class:`~companion.mavlink.geo.GeoFrame`) and return pymavlink message objects
of the MAVLink 2 ``ardupilotmega`` dialect; pack them with ``msg.pack(mav)`` on a
``mavlink2.MAVLink`` whose ``srcSystem`` is the vehicle's sysid. Decoders turn client messages
into domain targets/items, returning ``None`` to reject. The behaviour follows
``shared/reference/mavlink.md`` (ArduPilot SITL as seen by pymavlink, MAVProxy, MAVSDK, QGC).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from pymavlink.dialects.v20 import development as _development

from companion.mavlink.geo import (
    HDG_UNKNOWN,
    GeoFrame,
    body_to_enu,
    deg_to_e7,
    e7_to_deg,
    enu_to_ned,
    heading_to_cdeg,
    heading_to_yaw,
    ned_to_enu,
    valid_latlon,
    wrap_pi,
)
from companion.model import GAMMA, PHI, PSI, V, X, Y, Z

m2 = mavlink2
Message = mavlink2.MAVLink_message

# --- small numeric helpers -------------------------------------------------------------------


def _int(value: float, lo: int, hi: int, default: int = 0) -> int:
    """Round and saturate to an integer wire field; non-finite -> ``default``."""
    value = float(value)
    if not math.isfinite(value):
        return default
    return min(max(round(value), lo), hi)


def _i16(value: float) -> int:
    return _int(value, -32768, 32767)


def _i32(value: float) -> int:
    return _int(value, -(2**31), 2**31 - 1)


def _text(text: str, size: int) -> bytes:
    """UTF-8 encode and cut to ``size`` bytes without splitting a character."""
    return text.encode("utf-8")[:size].decode("utf-8", "ignore").encode("utf-8")


def _vec3(v) -> np.ndarray:
    return np.asarray(v, dtype=float).reshape(3)


# --- parsing ---------------------------------------------------------------------------------


def parse_frames(mav: mavlink2.MAVLink, data: bytes) -> list[Message]:
    """Feed bytes to a pymavlink parser and return only the valid decoded messages.

    Bad CRCs, bad signatures, junk prefixes (``BAD_DATA`` or ``MAVError`` depending on
    ``mav.robust_parsing``) and messages unknown to the dialect are dropped; never raises.
    Incomplete frames stay buffered in ``mav`` for the next call.
    """
    out: list[Message] = []
    chunk = bytes(data)
    remaining = mav.buf_len() + len(chunk)
    for _ in range(remaining + 2):  # every productive step consumes at least one byte
        try:
            msg = mav.parse_char(chunk)
        except Exception:  # pymavlink raises MAVError, struct.error, ... on corrupt frames
            msg = None
        chunk = b""
        if msg is not None:
            if not isinstance(msg, mavlink2.MAVLink_bad_data | mavlink2.MAVLink_unknown):
                out.append(msg)
        elif mav.buf_len() >= remaining:
            break  # no progress: waiting for more bytes
        remaining = mav.buf_len()
    return out


# --- ArduPlane modes -------------------------------------------------------------------------


class PlaneMode(enum.IntEnum):
    """ArduPlane ``custom_mode`` numbers (``ArduPlane/mode.h`` ``Mode::Number``)."""

    MANUAL = 0
    CIRCLE = 1
    STABILIZE = 2
    TRAINING = 3
    ACRO = 4
    FBWA = 5
    FBWB = 6
    CRUISE = 7
    AUTOTUNE = 8
    AUTO = 10
    RTL = 11
    LOITER = 12
    TAKEOFF = 13
    AVOID_ADSB = 14
    GUIDED = 15
    INITIALISING = 16
    QSTABILIZE = 17  # the Q modes need Q_ENABLE (a QuadPlane)
    QHOVER = 18
    QLOITER = 19
    QLAND = 20
    QRTL = 21
    QAUTOTUNE = 22
    QACRO = 23
    THERMAL = 24
    LOITER_ALT_QLAND = 25
    AUTOLAND = 26


class CopterMode(enum.IntEnum):
    """ArduCopter ``custom_mode`` numbers (``ArduCopter/mode.h`` ``Mode::Number``)."""

    STABILIZE = 0
    ACRO = 1
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    CIRCLE = 7
    LAND = 9
    DRIFT = 11
    SPORT = 13
    FLIP = 14
    AUTOTUNE = 15
    POSHOLD = 16
    BRAKE = 17
    THROW = 18
    AVOID_ADSB = 19
    GUIDED_NOGPS = 20
    SMART_RTL = 21
    FLOWHOLD = 22
    FOLLOW = 23
    ZIGZAG = 24
    SYSTEMID = 25
    AUTOROTATE = 26
    AUTO_RTL = 27
    TURTLE = 28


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


# --- streams ---------------------------------------------------------------------------------

_STREAMS: dict[int, tuple[str, ...]] = {
    m2.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "GPS_RAW_INT", "MISSION_CURRENT",
                                         "EXTENDED_SYS_STATE"),
    m2.MAV_DATA_STREAM_POSITION: ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),
    m2.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE",),
    m2.MAV_DATA_STREAM_EXTRA2: ("VFR_HUD",),
    m2.MAV_DATA_STREAM_EXTRA3: ("SYSTEM_TIME", "BATTERY_STATUS"),
}
#: REQUEST_DATA_STREAM stream id -> names of the messages we emit in that group (ALL = every one).
STREAM_MESSAGES: dict[int, tuple[str, ...]] = {
    m2.MAV_DATA_STREAM_ALL: tuple(n for names in _STREAMS.values() for n in names),
    **_STREAMS,
}

#: Rates [Hz] used when no client asked for anything (reference section 7).
DEFAULT_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "GLOBAL_POSITION_INT": 4.0, "LOCAL_POSITION_NED": 4.0, "ATTITUDE": 4.0, "VFR_HUD": 4.0,
    "SYS_STATUS": 2.0, "GPS_RAW_INT": 2.0,
    "EXTENDED_SYS_STATE": 1.0, "BATTERY_STATUS": 1.0, "MISSION_CURRENT": 1.0, "SYSTEM_TIME": 1.0,
}

# --- telemetry builders ----------------------------------------------------------------------

_BASE_MODE = (m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | m2.MAV_MODE_FLAG_STABILIZE_ENABLED
              | m2.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)


def heartbeat(mode_number: int, armed: bool, guided_active: bool, system_status: int,
              fixed_wing: bool = True) -> Message:
    """HEARTBEAT of an ArduPilot autopilot (send at 1 Hz, always).

    Parameters
    ----------
    mode_number : int
        ``custom_mode`` (a :class:`PlaneMode` for a plane).
    armed, guided_active : bool
        Set SAFETY_ARMED / GUIDED_ENABLED (position controller active) in ``base_mode``.
    system_status : int
        MAV_STATE (STANDBY 3 landed, ACTIVE 4 flying, CRITICAL 5 failsafe, ...).
    fixed_wing : bool
        MAV_TYPE_FIXED_WING, else MAV_TYPE_QUADROTOR.
    """
    base = _BASE_MODE
    if guided_active:
        base |= m2.MAV_MODE_FLAG_GUIDED_ENABLED
    if armed:
        base |= m2.MAV_MODE_FLAG_SAFETY_ARMED
    kind = m2.MAV_TYPE_FIXED_WING if fixed_wing else m2.MAV_TYPE_QUADROTOR
    return m2.MAVLink_heartbeat_message(kind, m2.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
                                        int(mode_number), int(system_status), 3)


def global_position_int(state, velocity_enu, frame: GeoFrame, home_alt: float,
                        time_boot_ms: int) -> Message:
    """GLOBAL_POSITION_INT: lat/lon [degE7], alt [mm AMSL], relative_alt [mm above home],
    vx/vy/vz [cm/s NED], hdg [cdeg] from a (7,) state row [m, rad, m/s] and ENU velocity [m/s];
    ``home_alt`` [m AMSL]."""
    lat, lon, alt = frame.enu_to_geodetic(state[X], state[Y], state[Z])
    vn, ve, vd = enu_to_ned(_vec3(velocity_enu)) * 100.0
    return m2.MAVLink_global_position_int_message(
        int(time_boot_ms), _i32(lat * 1e7), _i32(lon * 1e7), _i32(alt * 1e3),
        _i32((alt - home_alt) * 1e3), _i16(vn), _i16(ve), _i16(vd),
        heading_to_cdeg(float(state[PSI])))


def local_position_ned(state, velocity_enu, time_boot_ms: int) -> Message:
    """LOCAL_POSITION_NED [m, m/s] of a state row already relative to the EKF origin (the
    caller subtracts it: ``GCS_MAVLINK::send_local_position`` reports
    ``get_relative_position_NED_origin``; LOCAL_NED setpoints use the same origin)."""
    n, e, d = enu_to_ned(_vec3([state[X], state[Y], state[Z]]))
    vn, ve, vd = enu_to_ned(_vec3(velocity_enu))
    return m2.MAVLink_local_position_ned_message(int(time_boot_ms), n, e, d, vn, ve, vd)


def attitude(state, rates=None, time_boot_ms: int = 0) -> Message:
    """ATTITUDE [rad, rad/s]: roll = phi, pitch = gamma, yaw = heading in [-pi, pi).

    The point-mass model has no angle of attack, so the flight-path angle gamma stands in for
    the pitch angle. ``rates`` are body rates (roll, pitch, yaw) [rad/s]; for the point mass the
    Euler rates (phi', gamma', psi') are a fair approximation. ``None`` -> zeros.
    """
    p, q, r = (0.0, 0.0, 0.0) if rates is None else _vec3(rates)
    return m2.MAVLink_attitude_message(int(time_boot_ms), float(state[PHI]),
                                       float(state[GAMMA]), heading_to_yaw(float(state[PSI])),
                                       float(p), float(q), float(r))


def vfr_hud(state, velocity_enu, throttle_pct: float, alt_amsl: float) -> Message:
    """VFR_HUD: airspeed = model speed v (no wind) [m/s], groundspeed = horizontal speed [m/s],
    heading [deg 0..359], throttle [% 0..100], alt [m AMSL], climb = ENU vertical speed [m/s]."""
    vel = _vec3(velocity_enu)
    heading_deg = _int(math.degrees(wrap_pi(float(state[PSI]))) % 360.0, 0, 360) % 360
    return m2.MAVLink_vfr_hud_message(float(state[V]), math.hypot(vel[0], vel[1]), heading_deg,
                                      _int(throttle_pct, 0, 100), float(alt_amsl), float(vel[2]))


def gps_raw_int(state, velocity_enu, frame: GeoFrame, time_usec: int, fix_type: int = 3,
                satellites: int = 12) -> Message:
    """GPS_RAW_INT: a healthy 3D fix (12 satellites, eph/epv 100 = HDOP/VDOP 1.0, h_acc 0.3 m,
    v_acc 0.5 m, vel_acc 0.1 m/s).

    lat/lon [degE7], alt [mm AMSL], vel = ground speed [cm/s], cog = course over ground [cdeg]
    (the heading when slower than 0.1 m/s); ``time_usec`` [us] since boot or Unix epoch.
    """
    lat, lon, alt = frame.enu_to_geodetic(state[X], state[Y], state[Z])
    vel = _vec3(velocity_enu)
    ground = math.hypot(vel[0], vel[1])
    course = math.atan2(vel[0], vel[1]) if ground > 0.1 else float(state[PSI])
    alt_mm = _i32(alt * 1e3)
    return m2.MAVLink_gps_raw_int_message(
        int(time_usec), int(fix_type), _i32(lat * 1e7), _i32(lon * 1e7), alt_mm, 100, 100,
        _int(ground * 100.0, 0, 65534), heading_to_cdeg(course), int(satellites),
        alt_ellipsoid=alt_mm, h_acc=300, v_acc=500, vel_acc=100)


_SENSORS = (m2.MAV_SYS_STATUS_SENSOR_3D_GYRO | m2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | m2.MAV_SYS_STATUS_SENSOR_3D_MAG | m2.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | m2.MAV_SYS_STATUS_SENSOR_GPS)


def sys_status(battery_pct: float, voltage_mv: float, current_ca: float = -1,
               prearm_ok: bool = True) -> Message:
    """SYS_STATUS with gyro/accel/mag/baro/GPS present, enabled and healthy.

    Parameters
    ----------
    battery_pct : float
        Remaining [%] (negative = unknown -> -1).
    voltage_mv : float
        Battery voltage [mV] (non-finite -> 65535 unknown).
    current_ca : float
        Current [cA] (-1 unknown).
    prearm_ok : bool
        ArduPilot-style MAV_SYS_STATUS_PREARM_CHECK: always present/enabled, healthy when the
        pre-arm checks pass (GCS "ready to fly" indicators read it).
    """
    present = _SENSORS | m2.MAV_SYS_STATUS_PREARM_CHECK
    health = _SENSORS | (m2.MAV_SYS_STATUS_PREARM_CHECK if prearm_ok else 0)
    pct = -1 if battery_pct < 0 else _int(battery_pct, 0, 100, -1)
    return m2.MAVLink_sys_status_message(present, present, health, 0,
                                         _int(voltage_mv, 0, 65535, 65535),
                                         _int(current_ca, -1, 32767, -1), pct,
                                         0, 0, 0, 0, 0, 0)


def extended_sys_state(landed_state: int,
                       vtol_state: int = m2.MAV_VTOL_STATE_UNDEFINED) -> Message:
    """EXTENDED_SYS_STATE: MAV_LANDED_STATE (ON_GROUND 1, IN_AIR 2, TAKEOFF 3, LANDING 4)."""
    return m2.MAVLink_extended_sys_state_message(int(vtol_state), int(landed_state))


def battery_status(battery_pct: float, voltage_mv: float, current_ca: float = -1,
                   consumed_mah: float = -1, battery_id: int = 0) -> Message:
    """BATTERY_STATUS of one pack: total voltage in cell 0 [mV], current [cA], consumed [mAh],
    remaining [%]; the charge state follows the percentage (<20 LOW, <10 CRITICAL)."""
    pct = -1 if battery_pct < 0 else _int(battery_pct, 0, 100, -1)
    if pct < 0:
        charge = m2.MAV_BATTERY_CHARGE_STATE_UNDEFINED
    elif pct < 10:
        charge = m2.MAV_BATTERY_CHARGE_STATE_CRITICAL
    elif pct < 20:
        charge = m2.MAV_BATTERY_CHARGE_STATE_LOW
    else:
        charge = m2.MAV_BATTERY_CHARGE_STATE_OK
    cells = [_int(voltage_mv, 0, 65534, 65535)] + [65535] * 9
    return m2.MAVLink_battery_status_message(
        int(battery_id), m2.MAV_BATTERY_FUNCTION_UNKNOWN, m2.MAV_BATTERY_TYPE_UNKNOWN, 32767,
        cells, _int(current_ca, -1, 32767, -1), _i32(consumed_mah) if consumed_mah >= 0 else -1,
        -1, pct, charge_state=charge)


def home_position(frame: GeoFrame, home_enu, origin_enu, time_usec: int = 0) -> Message:
    """HOME_POSITION as ``GCS_MAVLINK::send_home_position`` (GCS_Common.cpp) sends it.

    lat/lon [degE7] and alt [mm AMSL] of the home at local ``home_enu`` (3,) [m]; x/y/z = home
    relative to the EKF origin at ``origin_enu`` (3,) [m], NED [m]
    (``Location::get_vector_from_origin_NEU_cm``; NaN while there is no origin: ``origin_enu``
    None); q all NaN (ArduPilot has no ground orientation to report); approach 0;
    ``time_usec`` [us] since boot (``AP_HAL::micros64``).
    """
    home = _vec3(home_enu)
    lat, lon, alt = frame.enu_to_geodetic(*home)
    rel = enu_to_ned(home - _vec3(origin_enu)) if origin_enu is not None else \
        np.full(3, math.nan)
    return m2.MAVLink_home_position_message(_i32(lat * 1e7), _i32(lon * 1e7), _i32(alt * 1e3),
                                            *map(float, rel), [math.nan] * 4, 0.0, 0.0, 0.0,
                                            int(time_usec))


def gps_global_origin(frame: GeoFrame, origin_enu, time_usec: int = 0) -> Message:
    """GPS_GLOBAL_ORIGIN (``GCS_MAVLINK::send_gps_global_origin``): the EKF origin at local
    ``origin_enu`` (3,) [m] as lat/lon [degE7], alt [mm AMSL]; ``time_usec`` [us] since boot."""
    lat, lon, alt = frame.enu_to_geodetic(*_vec3(origin_enu))
    return m2.MAVLink_gps_global_origin_message(_i32(lat * 1e7), _i32(lon * 1e7),
                                                _i32(alt * 1e3), int(time_usec))


#: The simulated firmware's version: 4.7, whose parameter names it uses (MAV_GCS_SYSID, formerly
#: SYSID_MYGCS; AIRSPEED_CRUISE, formerly TRIM_ARSPD_CM), as ArduPilot master's source does.
FIRMWARE_VERSION = (4, 7, 0)
#: flight_custom_version: ArduPilot sends the first 8 characters of the firmware's git hash
#: (``AP_FWVersion::fw_hash_str``); the simulator's "build" has this one.
FIRMWARE_HASH = b"5ky1a4e0"


def autopilot_version(capabilities: int, serial: bytes,
                      version: tuple[int, int, int] = FIRMWARE_VERSION,
                      board_version: int = 0) -> Message:
    """AUTOPILOT_VERSION as ``GCS_MAVLINK::send_autopilot_version`` (GCS_Common.cpp) fills it.

    ``capabilities`` (``frames.capabilities(frame)``: Plane 62319, Copter 64495);
    flight_sw_version = major<<24 | minor<<16 | patch<<8 | FIRMWARE_VERSION_TYPE_OFFICIAL;
    flight_custom_version = the 8-character git hash; board_version = APJ_BOARD_ID << 16 where
    the board defines one (a SITL build: 0); os/middleware versions and USB ids 0; **uid = 0**
    and the board serial (``get_system_id_unformatted``) in uid2: ``serial``, up to 18 bytes.
    """
    major, minor, patch = version
    sw = major << 24 | minor << 16 | patch << 8 | m2.FIRMWARE_VERSION_TYPE_OFFICIAL
    uid2 = list(bytes(serial)[:18].ljust(18, b"\0"))
    return m2.MAVLink_autopilot_version_message(
        int(capabilities), sw, 0, 0, int(board_version), list(FIRMWARE_HASH), [0] * 8, [0] * 8,
        0, 0, 0, uid2)


def available_modes(index: int, count: int, custom_mode: int, name: str,
                    selectable: bool = True) -> Message:
    """AVAILABLE_MODES (435), one mode of ``count`` (``GCS_MAVLINK::send_available_mode``):
    index 1..count, standard_mode 0 (MAV_STANDARD_MODE_NON_STANDARD), the firmware's
    custom_mode and mode name, properties NOT_USER_SELECTABLE when a GCS cannot select it."""
    # pymavlink keeps AVAILABLE_MODES in its development dialect (ArduPilot's own dialect has
    # it); it packs onto an ardupilotmega link like any other message
    props = 0 if selectable else _development.MAV_MODE_PROPERTY_NOT_USER_SELECTABLE
    return _development.MAVLink_available_modes_message(int(count), int(index), 0,
                                                        int(custom_mode), props, _text(name, 35))


def command_ack(command: int, result: int, target_system: int, target_component: int,
                progress: int = 0, result_param2: int = 0) -> Message:
    """COMMAND_ACK addressed to the sender of the command."""
    return m2.MAVLink_command_ack_message(int(command), int(result), int(progress),
                                          int(result_param2), int(target_system),
                                          int(target_component))


def statustext(severity: int, text: str) -> Message:
    """STATUSTEXT (MAV_SEVERITY, text cut to the 50-byte field)."""
    return m2.MAVLink_statustext_message(int(severity), _text(text, 50))


def mission_current(seq: int, total: int = 0, mission_state: int = 0,
                    mission_mode: int = 0) -> Message:
    """MISSION_CURRENT: current item ``seq``, ``total`` items (MISSION_STATE, mode 0 unknown)."""
    return m2.MAVLink_mission_current_message(int(seq), int(total), int(mission_state),
                                              int(mission_mode))


def mission_item_reached(seq: int) -> Message:
    """MISSION_ITEM_REACHED(seq)."""
    return m2.MAVLink_mission_item_reached_message(int(seq))


def timesync_reply(request: Message, now_ns: int) -> Message | None:
    """TIMESYNC reply (tc1 = our time [ns], ts1 = echoed request ts1); ``None`` if ``request``
    is itself a reply (tc1 != 0), which must not be answered."""
    if request.tc1 != 0:
        return None
    return m2.MAVLink_timesync_message(int(now_ns), int(request.ts1))


def param_value(name: str, value: float, type: int, count: int, index: int) -> Message:
    """PARAM_VALUE (name cut to 16 bytes; integer types C-cast to float as in ArduPilot)."""
    return m2.MAVLink_param_value_message(_text(name, 16), float(value), int(type), int(count),
                                          int(index))


def system_time(unix_us: int, boot_ms: int) -> Message:
    """SYSTEM_TIME: Unix time [us] and time since boot [ms]."""
    return m2.MAVLink_system_time_message(int(unix_us), int(boot_ms))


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
            position = position + _vec3(current_enu)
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
        xi, yi = _i32(x), _i32(y)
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
            lat, lon, alt = frame.enu_to_geodetic(*_vec3(item.position_enu))
            x, y, z = deg_to_e7(lat), deg_to_e7(lon), alt - offset
        elif item.alt_enu is not None:
            z = item.alt_enu + frame.alt0 - offset
    return m2.MAVLink_mission_item_int_message(
        int(target_system), int(target_component), int(item.seq), int(item.frame),
        int(item.command), int(current), int(item.autocontinue), item.p1, item.p2, item.p3,
        item.p4, x, y, float(z), int(mission_type))


__all__ = [
    "DEFAULT_RATES_HZ", "HDG_UNKNOWN", "STREAM_MESSAGES", "GeoFrame", "MissionItem",
    "PlaneMode", "Target", "attitude", "autopilot_version", "available_modes",
    "battery_status", "command_ack", "decode_mission_item_int",
    "decode_position_target_global", "decode_position_target_local", "decode_reposition",
    "encode_mission_item_int", "enu_to_ned", "extended_sys_state", "global_position_int",
    "gps_global_origin", "gps_raw_int", "heartbeat", "home_position", "local_position_ned",
    "mavlink2", "mission_current", "mission_item_reached", "mission_item_to_int",
    "mode_from_set_mode", "ned_to_enu", "param_value", "parse_frames", "statustext",
    "sys_status", "system_time", "timesync_reply", "vfr_hud",
]


# -- what the companion sends and reads -------------------------------------------------------
# (the vehicle side of the same messages is above: a round trip through bytes is tested)

#: SET_POSITION_TARGET_* type_mask: the position alone (velocity, acceleration, yaw and yaw
#: rate ignored) ...
POSITION_ONLY = 0x0DF8
#: ... and x, y ignored too: the altitude alone, the one form of
#: SET_POSITION_TARGET_GLOBAL_INT ArduPlane acts on
#: (``GCS_MAVLINK_Plane::handle_set_position_target_global_int``).
ALTITUDE_ONLY = 0x0DFB


def position_target_global(target_system: int, lat: float, lon: float, alt: float,
                           mask: int = POSITION_ONLY,
                           frame: int = mavlink2.MAV_FRAME_GLOBAL_INT) -> Message:
    """SET_POSITION_TARGET_GLOBAL_INT to component 1: lat/lon [deg], ``alt`` [m] in
    ``frame`` (AMSL for GLOBAL_INT, above home for GLOBAL_RELATIVE_ALT_INT)."""
    return m2.MAVLink_set_position_target_global_int_message(
        0, target_system, 1, frame, mask, deg_to_e7(lat), deg_to_e7(lon), float(alt),
        0, 0, 0, 0, 0, 0, 0, 0)


def reposition(target_system: int, lat: float, lon: float, alt_amsl: float,
               radius: float = 0.0) -> Message:
    """COMMAND_INT DO_REPOSITION to component 1 (the only form ArduPlane takes:
    ``handle_command_int_do_reposition``), changing to GUIDED; ``radius`` [m] > 0 sets the
    loiter radius (0: keep the current one); speed -1 (unchanged)."""
    return m2.MAVLink_command_int_message(
        target_system, 1, mavlink2.MAV_FRAME_GLOBAL_INT, mavlink2.MAV_CMD_DO_REPOSITION, 0, 0,
        -1, mavlink2.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, float(radius), 0,
        deg_to_e7(lat), deg_to_e7(lon), float(alt_amsl))


@dataclass(frozen=True)
class PositionReport:
    """A GLOBAL_POSITION_INT as the companion reads it: ENU ``position`` (3,) [m] and
    ``velocity`` (3,) [m/s], the vehicle's ``home_alt`` [m AMSL] and height above home
    ``rel_alt`` [m], and its ``lat``/``lon`` [deg]."""

    position: np.ndarray
    velocity: np.ndarray
    home_alt: float
    rel_alt: float
    lat: float
    lon: float


def decode_global_position(msg: Message, frame: GeoFrame) -> PositionReport:
    """:class:`PositionReport` of a GLOBAL_POSITION_INT (degE7, mm, cm/s NED) in ``frame``."""
    lat, lon, alt = msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1000.0
    p = np.array(frame.geodetic_to_enu(lat, lon, alt))
    v = ned_to_enu(np.array([msg.vx, msg.vy, msg.vz]) / 100.0)
    return PositionReport(p, v, alt - msg.relative_alt / 1000.0, msg.relative_alt / 1000.0,
                          lat, lon)

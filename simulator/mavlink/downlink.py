"""What the simulated vehicle sends: its telemetry, acknowledgements and replies on the wire.

The vehicle's half of the MAVLink <-> domain translation, with :mod:`simulator.mavlink.uplink`
(what it decodes); the companion's half (the setpoints it sends, the telemetry it reads, the
mode numbers and the frame parser both ends use) lives in ``companion/mavlink/codec.py``, which
never imports this.

Pure functions: no sockets, no globals, no import-time side effects. Builders take one
vehicle's domain values (state row ``X, Y, Z, PSI, GAMMA, PHI, V`` of :mod:`companion.model`,
ENU velocity, a :class:`~companion.mavlink.geo.GeoFrame`) and return pymavlink message objects
of the MAVLink 2 ``ardupilotmega`` dialect; pack them with ``msg.pack(mav)`` on a
``mavlink2.MAVLink`` whose ``srcSystem`` is the vehicle's sysid. The behaviour follows
``shared/reference/mavlink.md`` (ArduPilot SITL as seen by pymavlink, MAVProxy, MAVSDK, QGC).
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from pymavlink.dialects.v20 import development as _development

from companion.mavlink.geo import GeoFrame, enu_to_ned, heading_to_cdeg, heading_to_yaw, wrap_pi
from companion.model import GAMMA, PHI, PSI, V, X, Y, Z

m2 = mavlink2
Message = mavlink2.MAVLink_message

# --- wire field helpers (the uplink's decoders use them too) ---------------------------------


def saturate(value: float, lo: int, hi: int, default: int = 0) -> int:
    """Round and saturate to an integer wire field; non-finite -> ``default``."""
    value = float(value)
    if not math.isfinite(value):
        return default
    return min(max(round(value), lo), hi)


def i16(value: float) -> int:
    """:func:`saturate` to an int16 field."""
    return saturate(value, -32768, 32767)


def i32(value: float) -> int:
    """:func:`saturate` to an int32 field."""
    return saturate(value, -(2**31), 2**31 - 1)


def text_field(text: str, size: int) -> bytes:
    """UTF-8 encode and cut to ``size`` bytes without splitting a character."""
    return text.encode("utf-8")[:size].decode("utf-8", "ignore").encode("utf-8")


def vec3(v) -> np.ndarray:
    """``v`` as a (3,) float array."""
    return np.asarray(v, dtype=float).reshape(3)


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
    vn, ve, vd = enu_to_ned(vec3(velocity_enu)) * 100.0
    return m2.MAVLink_global_position_int_message(
        int(time_boot_ms), i32(lat * 1e7), i32(lon * 1e7), i32(alt * 1e3),
        i32((alt - home_alt) * 1e3), i16(vn), i16(ve), i16(vd),
        heading_to_cdeg(float(state[PSI])))


def local_position_ned(state, velocity_enu, time_boot_ms: int) -> Message:
    """LOCAL_POSITION_NED [m, m/s] of a state row already relative to the EKF origin (the
    caller subtracts it: ``GCS_MAVLINK::send_local_position`` reports
    ``get_relative_position_NED_origin``; LOCAL_NED setpoints use the same origin)."""
    n, e, d = enu_to_ned(vec3([state[X], state[Y], state[Z]]))
    vn, ve, vd = enu_to_ned(vec3(velocity_enu))
    return m2.MAVLink_local_position_ned_message(int(time_boot_ms), n, e, d, vn, ve, vd)


def attitude(state, rates=None, time_boot_ms: int = 0) -> Message:
    """ATTITUDE [rad, rad/s]: roll = phi, pitch = gamma, yaw = heading in [-pi, pi).

    The point-mass model has no angle of attack, so the flight-path angle gamma stands in for
    the pitch angle. ``rates`` are body rates (roll, pitch, yaw) [rad/s]; for the point mass the
    Euler rates (phi', gamma', psi') are a fair approximation. ``None`` -> zeros.
    """
    p, q, r = (0.0, 0.0, 0.0) if rates is None else vec3(rates)
    return m2.MAVLink_attitude_message(int(time_boot_ms), float(state[PHI]),
                                       float(state[GAMMA]), heading_to_yaw(float(state[PSI])),
                                       float(p), float(q), float(r))


def vfr_hud(state, velocity_enu, throttle_pct: float, alt_amsl: float) -> Message:
    """VFR_HUD: airspeed = model speed v (no wind) [m/s], groundspeed = horizontal speed [m/s],
    heading [deg 0..359], throttle [% 0..100], alt [m AMSL], climb = ENU vertical speed [m/s]."""
    vel = vec3(velocity_enu)
    heading_deg = saturate(math.degrees(wrap_pi(float(state[PSI]))) % 360.0, 0, 360) % 360
    return m2.MAVLink_vfr_hud_message(float(state[V]), math.hypot(vel[0], vel[1]), heading_deg,
                                      saturate(throttle_pct, 0, 100), float(alt_amsl),
                                      float(vel[2]))


def gps_raw_int(state, velocity_enu, frame: GeoFrame, time_usec: int, fix_type: int = 3,
                satellites: int = 12) -> Message:
    """GPS_RAW_INT: a healthy 3D fix (12 satellites, eph/epv 100 = HDOP/VDOP 1.0, h_acc 0.3 m,
    v_acc 0.5 m, vel_acc 0.1 m/s).

    lat/lon [degE7], alt [mm AMSL], vel = ground speed [cm/s], cog = course over ground [cdeg]
    (the heading when slower than 0.1 m/s); ``time_usec`` [us] since boot or Unix epoch.
    """
    lat, lon, alt = frame.enu_to_geodetic(state[X], state[Y], state[Z])
    vel = vec3(velocity_enu)
    ground = math.hypot(vel[0], vel[1])
    course = math.atan2(vel[0], vel[1]) if ground > 0.1 else float(state[PSI])
    alt_mm = i32(alt * 1e3)
    return m2.MAVLink_gps_raw_int_message(
        int(time_usec), int(fix_type), i32(lat * 1e7), i32(lon * 1e7), alt_mm, 100, 100,
        saturate(ground * 100.0, 0, 65534), heading_to_cdeg(course), int(satellites),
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
    pct = -1 if battery_pct < 0 else saturate(battery_pct, 0, 100, -1)
    return m2.MAVLink_sys_status_message(present, present, health, 0,
                                         saturate(voltage_mv, 0, 65535, 65535),
                                         saturate(current_ca, -1, 32767, -1), pct,
                                         0, 0, 0, 0, 0, 0)


def extended_sys_state(landed_state: int,
                       vtol_state: int = m2.MAV_VTOL_STATE_UNDEFINED) -> Message:
    """EXTENDED_SYS_STATE: MAV_LANDED_STATE (ON_GROUND 1, IN_AIR 2, TAKEOFF 3, LANDING 4)."""
    return m2.MAVLink_extended_sys_state_message(int(vtol_state), int(landed_state))


def battery_status(battery_pct: float, voltage_mv: float, current_ca: float = -1,
                   consumed_mah: float = -1, battery_id: int = 0) -> Message:
    """BATTERY_STATUS of one pack: total voltage in cell 0 [mV], current [cA], consumed [mAh],
    remaining [%]; the charge state follows the percentage (<20 LOW, <10 CRITICAL)."""
    pct = -1 if battery_pct < 0 else saturate(battery_pct, 0, 100, -1)
    if pct < 0:
        charge = m2.MAV_BATTERY_CHARGE_STATE_UNDEFINED
    elif pct < 10:
        charge = m2.MAV_BATTERY_CHARGE_STATE_CRITICAL
    elif pct < 20:
        charge = m2.MAV_BATTERY_CHARGE_STATE_LOW
    else:
        charge = m2.MAV_BATTERY_CHARGE_STATE_OK
    cells = [saturate(voltage_mv, 0, 65534, 65535)] + [65535] * 9
    return m2.MAVLink_battery_status_message(
        int(battery_id), m2.MAV_BATTERY_FUNCTION_UNKNOWN, m2.MAV_BATTERY_TYPE_UNKNOWN, 32767,
        cells, saturate(current_ca, -1, 32767, -1), i32(consumed_mah) if consumed_mah >= 0 else -1,
        -1, pct, charge_state=charge)


def home_position(frame: GeoFrame, home_enu, origin_enu, time_usec: int = 0) -> Message:
    """HOME_POSITION as ``GCS_MAVLINK::send_home_position`` (GCS_Common.cpp) sends it.

    lat/lon [degE7] and alt [mm AMSL] of the home at local ``home_enu`` (3,) [m]; x/y/z = home
    relative to the EKF origin at ``origin_enu`` (3,) [m], NED [m]
    (``Location::get_vector_from_origin_NEU_cm``; NaN while there is no origin: ``origin_enu``
    None); q all NaN (ArduPilot has no ground orientation to report); approach 0;
    ``time_usec`` [us] since boot (``AP_HAL::micros64``).
    """
    home = vec3(home_enu)
    lat, lon, alt = frame.enu_to_geodetic(*home)
    rel = enu_to_ned(home - vec3(origin_enu)) if origin_enu is not None else \
        np.full(3, math.nan)
    return m2.MAVLink_home_position_message(i32(lat * 1e7), i32(lon * 1e7), i32(alt * 1e3),
                                            *map(float, rel), [math.nan] * 4, 0.0, 0.0, 0.0,
                                            int(time_usec))


def gps_global_origin(frame: GeoFrame, origin_enu, time_usec: int = 0) -> Message:
    """GPS_GLOBAL_ORIGIN (``GCS_MAVLINK::send_gps_global_origin``): the EKF origin at local
    ``origin_enu`` (3,) [m] as lat/lon [degE7], alt [mm AMSL]; ``time_usec`` [us] since boot."""
    lat, lon, alt = frame.enu_to_geodetic(*vec3(origin_enu))
    return m2.MAVLink_gps_global_origin_message(i32(lat * 1e7), i32(lon * 1e7),
                                                i32(alt * 1e3), int(time_usec))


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
                                                        int(custom_mode), props,
                                                        text_field(name, 35))


def command_ack(command: int, result: int, target_system: int, target_component: int,
                progress: int = 0, result_param2: int = 0) -> Message:
    """COMMAND_ACK addressed to the sender of the command."""
    return m2.MAVLink_command_ack_message(int(command), int(result), int(progress),
                                          int(result_param2), int(target_system),
                                          int(target_component))


def statustext(severity: int, text: str) -> Message:
    """STATUSTEXT (MAV_SEVERITY, text cut to the 50-byte field)."""
    return m2.MAVLink_statustext_message(int(severity), text_field(text, 50))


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
    return m2.MAVLink_param_value_message(text_field(name, 16), float(value), int(type), int(count),
                                          int(index))


def system_time(unix_us: int, boot_ms: int) -> Message:
    """SYSTEM_TIME: Unix time [us] and time since boot [ms]."""
    return m2.MAVLink_system_time_message(int(unix_us), int(boot_ms))


__all__ = [
    "DEFAULT_RATES_HZ", "FIRMWARE_HASH", "FIRMWARE_VERSION", "STREAM_MESSAGES", "attitude",
    "autopilot_version", "available_modes", "battery_status", "command_ack",
    "extended_sys_state", "global_position_int", "gps_global_origin", "gps_raw_int",
    "heartbeat", "home_position", "i16", "i32", "local_position_ned", "mission_current",
    "mission_item_reached", "param_value", "saturate", "statustext", "sys_status",
    "system_time", "text_field", "timesync_reply", "vec3", "vfr_hud",
]

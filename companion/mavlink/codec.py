"""The companion's half of the MAVLink <-> domain translation: what it sends and what it reads.

Pure functions: no sockets, no globals, no import-time side effects. Encoders build the
commands the companion sends (SET_POSITION_TARGET_GLOBAL_INT, COMMAND_INT DO_REPOSITION) as
pymavlink message objects of the MAVLink 2 ``ardupilotmega`` dialect (pack them with
``msg.pack(mav)``); :func:`decode_global_position` turns the telemetry it reads into local ENU
of a :class:`~companion.mavlink.geo.GeoFrame`. The firmware mode numbers and
:func:`parse_frames` serve both ends of the link. The vehicle's half (the telemetry it sends,
the setpoints and mission items it decodes) lives with the simulated vehicle,
``simulator/mavlink/downlink.py`` and ``simulator/mavlink/uplink.py``, which import this
module, never the reverse. The behaviour follows ``shared/reference/mavlink.md`` (ArduPilot
SITL as seen by pymavlink, MAVProxy, MAVSDK, QGC).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.mavlink.geo import GeoFrame, deg_to_e7, ned_to_enu

m2 = mavlink2
Message = mavlink2.MAVLink_message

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


# --- what the companion sends and reads ------------------------------------------------------
# (the vehicle's side of the same messages: simulator/mavlink/uplink.py and downlink.py;
# a round trip through bytes is tested)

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


__all__ = [
    "ALTITUDE_ONLY", "POSITION_ONLY", "CopterMode", "GeoFrame", "Message", "PlaneMode",
    "PositionReport", "decode_global_position", "mavlink2", "parse_frames",
    "position_target_global", "reposition",
]

"""ADSB_VEHICLE <-> the domain's traffic reports, both directions, pure.

ArduPilot forwards what its ADS-B receiver hears as ADSB_VEHICLE
(``libraries/AP_ADSB/AP_ADSB.cpp`` ``AP_ADSB::send_adsb_vehicle``; SITL's simulated traffic
comes from ``libraries/SITL/SIM_ADSB.cpp``), one message per aircraft per stream period.
Fields: lat/lon degE7, altitude mm (pressure/QNH or geometric AMSL: both are read as AMSL
here), heading cdeg clockwise from north, hor_velocity cm/s, ver_velocity cm/s positive up,
and validity ``flags``. A report without valid coordinates and altitude is no report; one
without a valid heading and velocity is an aircraft whose motion is unknown (taken as still,
with a wider exclusion radius by the companion).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.geo import GeoFrame, deg_to_e7, heading_to_cdeg, valid_latlon

COORDS = mav.ADSB_FLAGS_VALID_COORDS
ALTITUDE = mav.ADSB_FLAGS_VALID_ALTITUDE
HEADING = mav.ADSB_FLAGS_VALID_HEADING
VELOCITY = mav.ADSB_FLAGS_VALID_VELOCITY
CALLSIGN = mav.ADSB_FLAGS_VALID_CALLSIGN
VERTICAL = mav.ADSB_FLAGS_VERTICAL_VELOCITY_VALID
SIMULATED = mav.ADSB_FLAGS_SIMULATED


@dataclass(frozen=True)
class AdsbReport:
    """One aircraft as one ADSB_VEHICLE reported it: ENU position [m] and velocity [m/s]
    (None if not valid), heading [rad, clockwise from north] or None."""

    icao: int
    callsign: str
    position: np.ndarray
    velocity: np.ndarray | None
    heading: float | None


def decode_adsb_vehicle(msg, frame: GeoFrame) -> AdsbReport | None:
    """The report in ``msg`` (an ADSB_VEHICLE), or None when it locates nothing."""
    if not (msg.flags & COORDS and msg.flags & ALTITUDE):
        return None
    lat, lon, alt = msg.lat / 1e7, msg.lon / 1e7, msg.altitude / 1000.0
    if not valid_latlon(lat, lon) or not -1000.0 <= alt <= 30000.0:
        return None
    pos = np.array(frame.geodetic_to_enu(lat, lon, alt), dtype=np.float64)
    heading = None
    if msg.flags & HEADING and msg.heading < 36000:
        heading = math.radians(msg.heading / 100.0)
    velocity = None
    if msg.flags & VELOCITY and heading is not None and msg.hor_velocity < 65535:
        vh = msg.hor_velocity / 100.0
        vz = msg.ver_velocity / 100.0 if msg.flags & VERTICAL else 0.0
        velocity = np.array([vh * math.sin(heading), vh * math.cos(heading), vz])
    callsign = msg.callsign.decode("ascii", "replace") if isinstance(msg.callsign, bytes) \
        else str(msg.callsign)
    return AdsbReport(int(msg.ICAO_address), callsign.strip("\x00 "), pos, velocity, heading)


def adsb_vehicle(icao: int, position_enu, velocity_enu, frame: GeoFrame, callsign: str = "",
                 tslc: int = 0):
    """ADSB_VEHICLE of an aircraft at ``position_enu`` (3,) [m] with ``velocity_enu`` (3,)
    [m/s], geometric altitude, as the simulator's vehicles forward it."""
    lat, lon, alt = frame.enu_to_geodetic(*map(float, position_enu))
    vx, vy, vz = map(float, velocity_enu)
    flags = COORDS | ALTITUDE | HEADING | VELOCITY | VERTICAL | SIMULATED | \
        (CALLSIGN if callsign else 0)
    return mav.MAVLink_adsb_vehicle_message(
        int(icao), deg_to_e7(lat), deg_to_e7(lon), mav.ADSB_ALTITUDE_TYPE_GEOMETRIC,
        round(alt * 1000.0), heading_to_cdeg(math.atan2(vx, vy)),
        min(round(math.hypot(vx, vy) * 100.0), 65534), max(-32768, min(32767, round(vz * 100))),
        callsign.encode("ascii", "replace")[:8].ljust(9, b"\0"),
        mav.ADSB_EMITTER_TYPE_LIGHT, min(max(int(tslc), 0), 255), flags, 0)

"""The simulated vehicle's parameters (ArduPlane names where ArduPlane has one).

Values are floats on the wire (ArduPilot C-casts integers, PARAM_ENCODE_C_CAST); the type is
reported per parameter. Time constants and limits map onto the kinematic model, so a client can
read and tune the vehicle like a real autopilot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.mavlink.frames import Frame
from companion.vehicles import VehicleClass

REAL32, INT8, INT16, INT32 = 9, 2, 4, 6


@dataclass
class Param:
    """One parameter: value (as float), MAV_PARAM_TYPE and optional bounds."""

    value: float
    type: int = REAL32
    lo: float = -math.inf
    hi: float = math.inf


def default_params(sysid: int, cls: VehicleClass, cruise: float,
                   frame: Frame | None = None) -> dict[str, Param]:
    """Parameter table of vehicle ``sysid`` of class ``cls``, in a stable (sorted) order."""
    table = {
        "SYSID_THISMAV": Param(sysid, INT16, 1, 255),
        "SYSID_MYGCS": Param(255, INT16, 1, 255),
        "FORMAT_VERSION": Param(13, INT16),
        "AIRSPEED_CRUISE": Param(cruise, REAL32, cls.v_min, cls.v_max),
        "AIRSPEED_MIN": Param(cls.v_min, INT16, 1, 100),
        "AIRSPEED_MAX": Param(cls.v_max, INT16, 1, 100),
        "ROLL_LIMIT_DEG": Param(math.degrees(cls.phi_max), REAL32, 5, 85),
        "PTCH_LIM_MAX_DEG": Param(math.degrees(cls.gamma_max), REAL32, 1, 85),
        "PTCH_LIM_MIN_DEG": Param(math.degrees(cls.gamma_min), REAL32, -85, -1),
        "RLL2SRV_TCONST": Param(cls.tau_phi, REAL32, 0.05, 5),
        "PTCH2SRV_TCONST": Param(cls.tau_gamma, REAL32, 0.05, 5),
        "TECS_TIME_CONST": Param(cls.tau_v, REAL32, 0.2, 30),
        "TKOFF_ALT": Param(50.0, REAL32, 5, 1000),
        "Q_ENABLE": Param(1 if (frame or Frame(cls.frame)) is Frame.QUADPLANE else 0, INT8, 0, 2),
        "Q_WP_SPEED": Param(500, INT16, 20, 2000),  # VTOL horizontal speed [cm/s]
        "Q_WP_SPEED_UP": Param(250, INT16, 10, 1000),  # VTOL climb rate [cm/s]
        "Q_WP_SPEED_DN": Param(150, INT16, 10, 500),  # VTOL descent rate [cm/s]
        "RTL_ALTITUDE": Param(100.0, REAL32, 5, 1000),
        "WP_RADIUS": Param(10.0, INT16, 1, 500),
        "WP_LOITER_RAD": Param(40.0, INT16, 5, 1000),
        "FS_GCS_ENABL": Param(1, INT8, 0, 2),
        "FS_GCS_TIMEOUT": Param(3.0, REAL32, 0.5, 120),
        "FS_GCS_ACTION": Param(0, INT8, 0, 1),  # 0 loiter, 1 RTL (Skylane; ArduPlane: FS_LONG_ACTN)
        "DISARM_DELAY": Param(10, INT8, 0, 127),
        "ARMING_CHECK": Param(1, INT32),
        "SR0_POSITION": Param(4, INT16, 0, 50),
        "SR0_EXTRA1": Param(4, INT16, 0, 50),
        "SR0_EXTRA2": Param(4, INT16, 0, 50),
        "SR0_EXT_STAT": Param(2, INT16, 0, 50),
        "BATT_CAPACITY": Param(5000, INT32, 0, 1e6),
    }
    return dict(sorted(table.items()))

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
from simulator.environment import SIM_BOUNDS, SIM_DEFAULTS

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
    table.update(navigation_params(frame or Frame(cls.frame)))
    table.update(sim_params())
    return dict(sorted(table.items()))


def navigation_params(frame: Frame) -> dict[str, Param]:
    """The navigation parameters the simulated autopilot flies by (:mod:`simulator.navigation`),
    with ArduPilot's names and defaults: ArduPlane's L1 (`AP_L1_Control.cpp` var_info) and TECS
    (`AP_TECS.cpp` var_info) for a plane or QuadPlane, the QuadPlane's VTOL navigation under
    its Q_ prefix (`QuadPlane` var_info: Q_WP_ = AC_WPNav, Q_P_ = AC_PosControl, Q_A_ =
    attitude control), ArduCopter's WPNAV_ (`AC_WPNav.cpp`), PSC_ (`AC_PosControl.cpp`),
    ANGLE_MAX and ATC_SLEW_YAW (`AC_AttitudeControl.cpp`) for a copter."""
    plane = {
        "NAVL1_PERIOD": Param(17.0, REAL32, 1, 60),
        "NAVL1_DAMPING": Param(0.75, REAL32, 0.6, 1.0),
        "TECS_CLMB_MAX": Param(5.0, REAL32, 0.1, 20),
        "TECS_SINK_MAX": Param(5.0, REAL32, 0, 20),
        "TECS_SINK_MIN": Param(2.0, REAL32, 0.1, 10),
    }
    rotor = {  # name suffix -> (default, type, lo, hi)
        "SPEED_UP": (250, INT16, 10, 1000), "SPEED_DN": (150, INT16, 10, 500),
        "ACCEL_Z": (100, INT16, 20, 500), "RADIUS": (200, INT16, 5, 1000),
    }
    gains = {"POSXY_P": 1.0, "VELXY_P": 2.0, "VELXY_I": 1.0, "POSZ_P": 1.0, "VELZ_P": 5.0}
    if frame is Frame.COPTER:
        out = {"WPNAV_SPEED": Param(1000, INT16, 20, 2000),
               "WPNAV_ACCEL": Param(250, INT16, 50, 500)}
        out.update({f"WPNAV_{k}": Param(*v) for k, v in rotor.items()})
        out.update({f"PSC_{k}": Param(v, REAL32, 0, 10) for k, v in gains.items()})
        out["ANGLE_MAX"] = Param(3000, INT16, 1000, 8000)
        out["ATC_SLEW_YAW"] = Param(6000, REAL32, 500, 18000)
        return out
    if frame is Frame.QUADPLANE:
        # Q_WP_SPEED, Q_WP_SPEED_UP and Q_WP_SPEED_DN are in the table above already
        plane.update({"Q_WP_ACCEL": Param(100, INT16, 50, 500),
                      "Q_WP_ACCEL_Z": Param(*rotor["ACCEL_Z"]),
                      "Q_WP_RADIUS": Param(*rotor["RADIUS"]),
                      "Q_ANGLE_MAX": Param(3000, INT16, 1000, 8000),
                      "Q_A_SLEW_YAW": Param(6000, REAL32, 500, 18000)})
        plane.update({f"Q_P_{k}": Param(v, REAL32, 0, 10) for k, v in gains.items()})
    return plane


def sim_params() -> dict[str, Param]:
    """SITL's disturbance parameters (:data:`simulator.environment.SIM_DEFAULTS`), settable by
    PARAM_SET like SITL's own; the server writes its environment's values over them."""
    return {k: Param(v, INT8 if k == "SIM_WIND_T" else REAL32, *SIM_BOUNDS[k])
            for k, v in SIM_DEFAULTS.items()}

"""The simulated vehicle's parameters (ArduPlane names where ArduPlane has one).

Values are floats on the wire (ArduPilot C-casts integers, PARAM_ENCODE_C_CAST); the type is
reported per parameter. Time constants and limits map onto the kinematic model, so a client can
read and tune the vehicle like a real autopilot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.mavlink.frames import Frame
from companion.mavlink.parameters import from_model
from companion.model import ModelParams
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
    """Parameter table of vehicle ``sysid`` of class ``cls``, in a stable (sorted) order.

    ArduPilot's names and defaults (``ArduPlane/Parameters.cpp``, ``ArduPlane/quadplane.cpp``,
    ``ArduCopter/Parameters.cpp``, ``libraries/AC_WPNav/AC_WPNav.cpp``,
    ``libraries/GCS_MAVLink/GCS.cpp``): the failsafes are off by default
    (FS_GCS_ENABL / FS_GCS_ENABLE = 0), as on a real vehicle. The class sets what the model
    flies: airspeed limits, bank and pitch limits, time constants, the cruise speed.
    """
    frame = frame or Frame(cls.frame)
    table = {
        "SYSID_THISMAV": Param(sysid, INT16, 1, 255),
        # GCS::sysid_is_gcs: MAV_GCS_SYSID, or up to MAV_GCS_SYSID_HI when that is >= it
        "MAV_GCS_SYSID": Param(255, INT16, 1, 255),
        "MAV_GCS_SYSID_HI": Param(0, INT16, 0, 255),
        "FORMAT_VERSION": Param(13 if frame is not Frame.COPTER else 120, INT16),
        "ARMING_CHECK": Param(1, INT32),
        "SR0_POSITION": Param(4, INT16, 0, 50),
        "SR0_EXTRA1": Param(4, INT16, 0, 50),
        "SR0_EXTRA2": Param(4, INT16, 0, 50),
        "SR0_EXT_STAT": Param(2, INT16, 0, 50),
        "BATT_CAPACITY": Param(5000, INT32, 0, 1e6),
    }
    table.update(_copter(cls, cruise) if frame is Frame.COPTER else _plane(cls, cruise, frame))
    for name, param in {**navigation_params(frame), **sim_params()}.items():
        table.setdefault(name, param)  # the frame's own tables above keep their values
    return dict(sorted(table.items()))


#: Type and bounds of the plane parameters that are model columns.
_MODEL_PARAM_TYPES = {
    "AIRSPEED_MIN": (INT16, 1, 100), "AIRSPEED_MAX": (INT16, 1, 100),
    "ROLL_LIMIT_DEG": (REAL32, 5, 85), "PTCH_LIM_MAX_DEG": (REAL32, 1, 85),
    "PTCH_LIM_MIN_DEG": (REAL32, -85, -1), "RLL2SRV_TCONST": (REAL32, 0.05, 5),
    "PTCH2SRV_TCONST": (REAL32, 0.05, 5), "TECS_TIME_CONST": (REAL32, 0.2, 30),
}


def _plane(cls: VehicleClass, cruise: float, frame: Frame) -> dict[str, Param]:
    row = ModelParams.from_classes([cls]).array[0]
    return {
        "AIRSPEED_CRUISE": Param(cruise, REAL32, cls.v_min, cls.v_max),
        "MIN_GROUNDSPEED": Param(0, REAL32, 0, 100),
        # the model's columns (companion.mavlink.parameters), from the class's row
        **{name: Param(from_model(name, row), kind, lo, hi)
           for name, (kind, lo, hi) in _MODEL_PARAM_TYPES.items()},
        "STICK_MIXING": Param(1, INT8, 0, 3),
        "TKOFF_ALT": Param(50.0, REAL32, 0, 300),  # ModeTakeoff: climb target above home [m]
        "TKOFF_DIST": Param(200.0, REAL32, 0, 30000),  # ...and its loiter point ahead [m]
        "TKOFF_LVL_ALT": Param(10.0, REAL32, 0, 50),
        "TKOFF_LVL_PITCH": Param(15, INT8, 0, 30),
        "Q_ENABLE": Param(1 if frame is Frame.QUADPLANE else 0, INT8, 0, 2),
        "Q_WP_SPEED": Param(500, INT16, 20, 2000),  # VTOL horizontal speed [cm/s]
        "Q_WP_SPEED_UP": Param(250, INT16, 10, 1000),  # VTOL climb rate [cm/s]
        "Q_WP_SPEED_DN": Param(150, INT16, 10, 500),  # VTOL descent rate [cm/s]
        "Q_WP_ACCEL": Param(100, INT16, 50, 500),  # VTOL horizontal acceleration [cm/s/s]
        "Q_LAND_SPEED": Param(50, INT16, 30, 200),  # final descent [cm/s]
        "Q_LAND_FINAL_ALT": Param(6.0, REAL32, 0.5, 50),  # [m]
        "Q_RTL_ALT": Param(15, INT16, 1, 200),  # QRTL / LOITER_ALT_QLAND height [m]
        "Q_TRANS_DECEL": Param(2.0, REAL32, 0.2, 5),  # stopping from cruise [m/s/s]
        "Q_GUIDED_MODE": Param(0, INT8, 0, 1),  # 1: hover at GUIDED targets
        "Q_OPTIONS": Param(0, INT32, 0, 2 ** 24),
        "RTL_ALTITUDE": Param(100.0, REAL32, -1, 1000),  # [m above home]
        "RTL_RADIUS": Param(0, INT16, -32767, 32767),  # 0 = WP_LOITER_RAD
        "WP_RADIUS": Param(90, INT16, 1, 32767),  # waypoint reached [m]
        "WP_LOITER_RAD": Param(60, INT16, -32767, 32767),  # loiter radius [m], < 0 = CCW
        # Plane::check_long_failsafe (GCS loss gets no short stage)
        "FS_GCS_ENABL": Param(0, INT8, 0, 3),
        "FS_LONG_ACTN": Param(0, INT8, 0, 5),
        "FS_LONG_TIMEOUT": Param(5.0, REAL32, 1, 300),
        "FS_SHORT_ACTN": Param(0, INT8, 0, 4),
        "FS_SHORT_TIMEOUT": Param(1.5, REAL32, 1, 100),
        "LAND_DISARMDELAY": Param(20, INT8, 0, 127),
    }


def _copter(cls: VehicleClass, cruise: float) -> dict[str, Param]:
    return {
        "ANGLE_MAX": Param(round(math.degrees(cls.phi_max) * 100), INT16, 1000, 8000),
        "WPNAV_SPEED": Param(round(cruise * 100), REAL32, 10, round(cls.v_max * 100)),
        "WPNAV_ACCEL": Param(250, REAL32, 50, 500),
        "WPNAV_SPEED_UP": Param(250, REAL32, 10, 1000),
        "WPNAV_SPEED_DN": Param(150, REAL32, 10, 500),
        "WPNAV_ACCEL_Z": Param(100, REAL32, 50, 500),
        "WPNAV_RADIUS": Param(200, REAL32, 5, 1000),
        "PSC_POSXY_P": Param(1.0, REAL32, 0.5, 2),
        "PSC_VELXY_P": Param(2.0, REAL32, 0.1, 6),
        "GUID_TIMEOUT": Param(3.0, REAL32, 0.1, 5),  # ModeGuided::get_timeout_ms
        "GUID_OPTIONS": Param(0, INT32, 0, 2 ** 16),
        "RTL_ALT": Param(1500, INT16, 30, 300000),  # [cm above home]
        "RTL_SPEED": Param(0, INT16, 0, 2000),  # 0 = WPNAV_SPEED
        "LAND_SPEED": Param(50, INT16, 30, 200),  # below LAND_ALT_LOW [cm/s]
        "LAND_SPEED_HIGH": Param(0, INT16, 0, 500),  # 0 = WPNAV_SPEED_DN
        "LAND_ALT_LOW": Param(1000, INT16, 100, 10000),  # [cm]
        "FS_GCS_ENABLE": Param(0, INT8, 0, 7),  # Copter::failsafe_gcs_check
        "FS_GCS_TIMEOUT": Param(5.0, REAL32, 2, 120),
        "FS_OPTIONS": Param(0, INT32, 0, 2 ** 16),
        "DISARM_DELAY": Param(10, INT8, 0, 127),  # Copter::auto_disarm_check [s]
        "AUTO_OPTIONS": Param(0, INT32, 0, 2 ** 16),
    }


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

"""The navigation and SIM_ parameters a simulated vehicle's navigation reads from its parameter
table: their ArduPilot names and defaults (for a table without them), units, and the per-vehicle
arrays :class:`simulator.mavlink.airframe.Airframe` keeps of them.
"""

from __future__ import annotations

import math

import numpy as np

from companion.mavlink.frames import Frame
from simulator.environment import SIM_DEFAULTS, Environment

#: Navigation parameters read from each vehicle's table (ArduPilot names, ArduPilot defaults
#: for a table without them; see :func:`simulator.mavlink.params.navigation_params`).
WING_PARAMS = {"NAVL1_PERIOD": 17.0, "NAVL1_DAMPING": 0.75, "TECS_CLMB_MAX": 5.0,
               "TECS_SINK_MAX": 5.0, "TECS_TIME_CONST": 5.0, "WP_RADIUS": 90.0}
#: Multirotor parameters by suffix: (copter name, QuadPlane name, default, scale to SI).
ROTOR_PARAMS = {
    "speed_xy": ("WPNAV_SPEED", "Q_WP_SPEED", 500.0, 0.01),
    "speed_up": ("WPNAV_SPEED_UP", "Q_WP_SPEED_UP", 250.0, 0.01),
    "speed_dn": ("WPNAV_SPEED_DN", "Q_WP_SPEED_DN", 150.0, 0.01),
    "accel_xy": ("WPNAV_ACCEL", "Q_WP_ACCEL", 100.0, 0.01),
    "accel_z": ("WPNAV_ACCEL_Z", "Q_WP_ACCEL_Z", 100.0, 0.01),
    "radius": ("WPNAV_RADIUS", "Q_WP_RADIUS", 200.0, 0.01),
    "angle_max": ("ANGLE_MAX", "Q_ANGLE_MAX", 3000.0, math.radians(0.01)),
    "pos_xy_p": ("PSC_POSXY_P", "Q_P_POSXY_P", 1.0, 1.0),
    "vel_xy_p": ("PSC_VELXY_P", "Q_P_VELXY_P", 2.0, 1.0),
    "vel_xy_i": ("PSC_VELXY_I", "Q_P_VELXY_I", 1.0, 1.0),
    "pos_z_p": ("PSC_POSZ_P", "Q_P_POSZ_P", 1.0, 1.0),
    "vel_z_p": ("PSC_VELZ_P", "Q_P_VELZ_P", 5.0, 1.0),
    "slew_yaw": ("ATC_SLEW_YAW", "Q_A_SLEW_YAW", 6000.0, math.radians(0.01)),
    # a QuadPlane stopping from forward flight decelerates at Q_TRANS_DECEL
    # (`QuadPlane::vtol_position_controller`); a copter has no such phase (0)
    "trans_decel": ("", "Q_TRANS_DECEL", 2.0, 1.0),
}


def default_arrays(n: int, env: Environment) -> tuple[dict, dict, dict]:
    """(wing, rotor, sim) parameter arrays of ``n`` vehicles, each (n,) by key: the ArduPilot
    defaults (rotor ones in SI units) and ``env``'s SIM_ values."""
    wing = {k: np.full(n, v) for k, v in WING_PARAMS.items()}
    rotor = {k: np.full(n, d * s) for k, (_, _, d, s) in ROTOR_PARAMS.items()}
    sim = {k: np.full(n, v) for k, v in SIM_DEFAULTS.items()}
    for k, v in env.sim_params().items():
        sim[k][:] = v
    return wing, rotor, sim


def read_tables(tables: list[dict], frames: list[Frame], wing: dict, rotor: dict,
                sim: dict) -> None:
    """Fill the arrays of :func:`default_arrays` from each vehicle's table (a copter's names
    for its rotor parameters, a plane's Q_ ones; a missing name keeps its default, a rotor
    parameter with no name on this frame is 0)."""
    for i, (table, frame) in enumerate(zip(tables, frames, strict=True)):
        for k, d in WING_PARAMS.items():
            p = table.get(k)
            wing[k][i] = d if p is None else p.value
        for k, (copter, quad, d, s) in ROTOR_PARAMS.items():
            name = copter if frame is Frame.COPTER else quad
            p = table.get(name)
            rotor[k][i] = (0.0 if not name else d if p is None else p.value) * s
        for k in SIM_DEFAULTS:
            p = table.get(k)
            if p is not None:
                sim[k][i] = p.value

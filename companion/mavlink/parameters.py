"""ArduPlane parameters that are columns of the kinematic model: the one map, both ways.

The simulator builds a vehicle's parameter table from its class's model row and pushes a
PARAM_SET back into that row; the companion reads the same parameters off a real vehicle as
the prior of its identification. Names and units are ArduPlane's (``ArduPlane/Parameters.cpp``:
RLL2SRV_TCONST and PTCH2SRV_TCONST [s], ``AP_TECS.cpp`` TECS_TIME_CONST [s], AIRSPEED_MIN /
AIRSPEED_MAX [m/s], ROLL_LIMIT_DEG / PTCH_LIM_MAX_DEG / PTCH_LIM_MIN_DEG [deg]); the model's
are seconds, metres per second and radians (:mod:`companion.model`).
"""

from __future__ import annotations

import math

from companion import model

#: ArduPlane parameter -> (model column, whether it is an angle in degrees; the others are
#: in the model's own units).
PLANE_MODEL_PARAMS: dict[str, tuple[int, bool]] = {
    "RLL2SRV_TCONST": (model.TAU_PHI, False),
    "PTCH2SRV_TCONST": (model.TAU_GAMMA, False),
    "TECS_TIME_CONST": (model.TAU_V, False),
    "AIRSPEED_MIN": (model.V_MIN, False),
    "AIRSPEED_MAX": (model.V_MAX, False),
    "ROLL_LIMIT_DEG": (model.PHI_MAX, True),
    "PTCH_LIM_MAX_DEG": (model.GAMMA_MAX, True),
    "PTCH_LIM_MIN_DEG": (model.GAMMA_MIN, True),
}
#: The ones the companion takes from a vehicle as its identification prior: the time
#: constants and airspeed limits. The bank and pitch limits stay the class's, which the
#: route validation and the avoidance's manoeuvres were planned with.
IDENTIFIED_PARAMS = ("RLL2SRV_TCONST", "PTCH2SRV_TCONST", "TECS_TIME_CONST", "AIRSPEED_MIN",
                     "AIRSPEED_MAX")


def to_model(name: str, value: float) -> tuple[int, float] | None:
    """(model column, value in model units) of ArduPlane parameter ``name`` at ``value``, or
    None if it is not a model column."""
    entry = PLANE_MODEL_PARAMS.get(name)
    if entry is None:
        return None
    column, degrees = entry
    return column, math.radians(value) if degrees else float(value)


def from_model(name: str, row) -> float:
    """Parameter ``name``'s value for a model parameter row ``row`` ((8,), model units)."""
    column, degrees = PLANE_MODEL_PARAMS[name]
    return math.degrees(row[column]) if degrees else float(row[column])


__all__ = ["IDENTIFIED_PARAMS", "PLANE_MODEL_PARAMS", "from_model", "to_model"]

"""Mission files (version 1): a YAML description of a fleet flight, validated with pydantic.

Frame: the terrain's local ENU (x east, y north, z up); metres, seconds, m/s. Every problem with
a mission file is a one-line :class:`~companion.errors.UserError` naming the file, the field
path (``vehicles[2].cruise_speed_mps``) and the problem. Schema: ``missions/README.md``.

- :mod:`.schema`: the pydantic models and the bounds;
- :mod:`.loading`: reading a file (bounded YAML), validation and error text;
- :mod:`.qgc_import`: vehicles given as QGroundControl ``.plan`` files;
- :mod:`.checks`: a mission against its terrain, and flown on another frame.
"""

from companion.mission.checks import as_frame, check_against_terrain, points_inside
from companion.mission.loading import load_mission, parse_mission
from companion.mission.schema import (
    MAX_ALTITUDE_M,
    MAX_RADIUS_M,
    MAX_SPEED_MPS,
    MAX_TIME_S,
    MISSION_VERSION,
    AvoidanceSpec,
    CompanionSpec,
    Defaults,
    Mission,
    TrafficSpec,
    VehicleSpec,
)

__all__ = [
    "MAX_ALTITUDE_M", "MAX_RADIUS_M", "MAX_SPEED_MPS", "MAX_TIME_S", "MISSION_VERSION",
    "AvoidanceSpec", "CompanionSpec", "Defaults", "Mission", "TrafficSpec", "VehicleSpec",
    "as_frame", "check_against_terrain", "load_mission", "parse_mission", "points_inside",
]

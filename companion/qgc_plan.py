"""QGroundControl ``.plan`` files: export planned routes for a GCS, import missions from them.

A .plan is JSON (QGC's "Plan" file format version 1, mission version 2): a
``plannedHomePosition`` [lat, lon, alt AMSL] and ``items`` of SimpleItems with a MAVLink command,
frame and seven params (params 5-7 = lat, lon, alt). Skylane writes NAV_TAKEOFF + NAV_WAYPOINTs
(+ DO_CHANGE_SPEED) in MAV_FRAME_GLOBAL_RELATIVE_ALT (3), one file per vehicle.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.documents import load_json
from companion.errors import UserError
from companion.files import atomic_path

NAV_WAYPOINT, NAV_TAKEOFF, DO_CHANGE_SPEED = 16, 22, 178
FRAME_GLOBAL_RELATIVE_ALT = 3
FIRMWARE_ARDUPILOT, VEHICLE_FIXED_WING = 3, 1


@dataclass(frozen=True)
class PlanMission:
    """What a .plan tells Skylane about one vehicle's mission.

    Attributes
    ----------
    start, goal : (2,) float64
        Local ENU x/y [m] (start = planned home).
    waypoints : (K, 2) float64
        Waypoints between start and goal [m] (may be empty).
    altitude_m : float
        Mission altitude above home [m] (first waypoint's).
    speed_mps : float or None
        Cruise speed (DO_CHANGE_SPEED, else the file's cruiseSpeed).
    """

    start: np.ndarray
    goal: np.ndarray
    waypoints: np.ndarray
    altitude_m: float
    speed_mps: float | None


def export_plan(path: str | os.PathLike, waypoints_enu: np.ndarray, geo, speed: float) -> Path:
    """Write one vehicle's route (K, 3) ENU [m], altitude = z above home (waypoint 0 = home on
    the ground below the start) as a .plan, atomically."""
    wp = np.asarray(waypoints_enu, float)
    home = geo.enu_to_geodetic(wp[0, 0], wp[0, 1], 0.0)
    items = [{"type": "SimpleItem", "command": NAV_TAKEOFF, "frame": FRAME_GLOBAL_RELATIVE_ALT,
              "params": [0, 0, 0, None, home[0], home[1], float(wp[0, 2])],
              "autoContinue": True, "doJumpId": 1},
             {"type": "SimpleItem", "command": DO_CHANGE_SPEED, "frame": 2,
              "params": [0, float(speed), -1, 0, 0, 0, 0], "autoContinue": True,
              "doJumpId": 2}]
    for k, p in enumerate(wp[1:], start=3):
        lat, lon, _ = geo.enu_to_geodetic(p[0], p[1], 0.0)
        items.append({"type": "SimpleItem", "command": NAV_WAYPOINT,
                      "frame": FRAME_GLOBAL_RELATIVE_ALT,
                      "params": [0, 0, 0, None, lat, lon, float(p[2])], "autoContinue": True,
                      "doJumpId": k})
    doc = {"fileType": "Plan", "version": 1, "groundStation": "Skylane",
           "mission": {"version": 2, "firmwareType": FIRMWARE_ARDUPILOT,
                       "vehicleType": VEHICLE_FIXED_WING, "cruiseSpeed": float(speed),
                       "hoverSpeed": float(speed), "plannedHomePosition": [home[0], home[1],
                                                                           home[2]],
                       "items": items},
           "geoFence": {"version": 2, "polygons": [], "circles": []},
           "rallyPoints": {"version": 2, "points": []}}
    p = Path(path)
    with atomic_path(p) as tmp, tmp.open("w") as fh:
        json.dump(doc, fh, indent=2)
    return p


def import_plan(path: str | os.PathLike, geo) -> PlanMission:
    """Read a .plan (QGC or Skylane) into start/goal/altitude/speed.

    Raises
    ------
    UserError
        Missing file, not JSON, not a Plan, no usable waypoints, or non-finite coordinates; the
        message names the file and the field.
    """
    p = Path(path)
    if not p.is_file():
        raise UserError(f"{p}: no such file")
    doc = load_json(p)
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise UserError(f"{p}: fileType: expected 'Plan'")
    mission = doc.get("mission")
    if not isinstance(mission, dict) or not isinstance(mission.get("items"), list):
        raise UserError(f"{p}: mission.items: expected a list of mission items")
    home = mission.get("plannedHomePosition")
    if not (isinstance(home, list) and len(home) == 3 and _finite(home)):
        raise UserError(f"{p}: mission.plannedHomePosition: expected [lat, lon, alt]")
    speed = mission.get("cruiseSpeed")
    points, alts = [], []
    for k, item in enumerate(mission["items"]):
        where = f"{p}: mission.items[{k}]"
        if not isinstance(item, dict) or item.get("type") != "SimpleItem":
            continue  # complex items (surveys, ...) carry no route for us
        params = item.get("params")
        if not (isinstance(params, list) and len(params) == 7):
            raise UserError(f"{where}.params: expected 7 values")
        if item.get("command") == DO_CHANGE_SPEED and _finite([params[1]]) and params[1] > 0:
            speed = float(params[1])
        if item.get("command") in (NAV_WAYPOINT, NAV_TAKEOFF):
            lat, lon, alt = params[4], params[5], params[6]
            if not _finite([lat, lon, alt]) or not (-90 <= lat <= 90 and -180 <= lon <= 180):
                raise UserError(f"{where}.params: latitude/longitude/altitude not valid")
            if item.get("command") == NAV_WAYPOINT:
                x, y, _ = geo.geodetic_to_enu(lat, lon, home[2])
                points.append((x, y))
            alts.append(float(alt))
    if not points:
        raise UserError(f"{p}: mission.items: no NAV_WAYPOINT items")
    hx, hy, _ = geo.geodetic_to_enu(home[0], home[1], home[2])
    pts = np.array(points)
    return PlanMission(np.array([hx, hy]), pts[-1], pts[:-1], alts[-1] if alts else 0.0,
                       None if speed is None else float(speed))


def _finite(values) -> bool:
    return all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
               for v in values)

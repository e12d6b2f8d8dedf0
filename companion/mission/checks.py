"""A mission against its terrain and frame: every start, goal and waypoint in free space;
another frame's class swapped in."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from companion.errors import UserError
from companion.vehicles import FRAME_CLASSES, VehicleClass, load_vehicle_classes

if TYPE_CHECKING:
    from companion.terrain.terrain import Terrain
from companion.mission.schema import Mission

# -- terrain checks -------------------------------------------------------------------------------


def as_frame(mission: Mission, frame: str | None, source: str,
             classes: dict[str, VehicleClass] | None = None) -> Mission:
    """``mission`` with every vehicle flown on ``frame`` (plane, quadplane or copter; None:
    unchanged): a vehicle whose class flies another frame takes that frame's shipped class
    (:data:`companion.vehicles.FRAME_CLASSES`), since its limits, and so its routes, are the
    aircraft's. Raises UserError when a vehicle's cruise speed is outside the new class."""
    if frame is None:
        return mission
    known = load_vehicle_classes() if classes is None else classes
    swapped = FRAME_CLASSES[frame]
    vehicles = []
    for i, v in enumerate(mission.vehicles):
        if known[v.vehicle_class].frame != frame:
            vc = known[swapped]
            if not vc.v_min <= v.cruise_speed_mps <= vc.v_max:
                raise UserError(f"{source}: vehicles[{i}].cruise_speed_mps: {v.cruise_speed_mps:g} "
                                f"m/s is outside [{vc.v_min:g}, {vc.v_max:g}] of {swapped!r}, "
                                f"the class it flies as a {frame}")
            v = v.model_copy(update={"vehicle_class": swapped})
        vehicles.append(v)
    return mission.model_copy(update={"vehicles": vehicles})


def check_against_terrain(mission: Mission, terrain: Terrain, source: str) -> None:
    """Check that every start, goal and waypoint, at mission altitude, is in free space.

    A point fails when it is outside the terrain's x/y bounds, inside a building
    (:func:`points_inside`) or within its vehicle's exclusion radius of a triangle
    (distance <= radius). ``source`` names the mission file in messages.

    Raises
    ------
    UserError
        The first failing point, e.g. ``m.yaml: vehicles[0].start: inside a building``, then
        ``(+N more)`` if other points fail too.
    """
    paths, pts, radii = [], [], []
    for i, v in enumerate(mission.vehicles):
        n = len(v.route) - 1
        ends = ["goal"] if v.waypoints is None else [f"waypoints[{k}]" for k in range(n)]
        for name, (x, y) in zip(["start", *ends], v.route, strict=True):
            paths.append(f"vehicles[{i}].{name}")
            pts.append((x, y, v.altitude_m))
            radii.append(v.exclusion_radius_m)
    p, r = np.array(pts, dtype=np.float64), np.array(radii, dtype=np.float64)
    lo, hi = terrain.mesh.bounds()
    outside = ((p[:, :2] < lo[:2]) | (p[:, :2] > hi[:2])).any(axis=1)
    inside = points_inside(terrain, p) & ~outside
    dist, face = terrain.collider.clearance(p, max_distance=float(r.max()) + 1.0)
    bad = np.flatnonzero(outside | inside | ((face >= 0) & (dist <= r)))
    if len(bad) == 0:
        return
    k = int(bad[0])
    if outside[k]:
        problem = (f"outside the terrain bounds [{lo[0]:.1f}, {hi[0]:.1f}] x "
                   f"[{lo[1]:.1f}, {hi[1]:.1f}] m (got [{p[k, 0]:g}, {p[k, 1]:g}])")
    elif inside[k]:
        problem = "inside a building"
    else:
        problem = f"within {r[k]} m of terrain (clearance {dist[k]:.1f} m)"
    more = f" (+{len(bad) - 1} more)" if len(bad) > 1 else ""
    raise UserError(f"{source}: {paths[k]}: {problem}{more}")


def points_inside(terrain: Terrain, points: np.ndarray) -> np.ndarray:
    """Which (N, 3) points [m] lie inside a closed building solid; (N,) bool.

    See :meth:`companion.terrain.collision.TerrainCollider.inside` (vertical ray, roof seen
    from below; coincident faces at the first height all count).
    """
    return terrain.collider.inside(np.atleast_2d(np.asarray(points, dtype=np.float64)))

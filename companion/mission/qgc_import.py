"""Vehicles given as QGroundControl ``.plan`` files (``plan: FILE.plan``), expanded into
mission fields before validation."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from companion.documents import show
from companion.errors import UserError

if TYPE_CHECKING:
    pass
from companion.mission.schema import _beside


def expand_plans(doc: object, path: Path) -> object:
    """Replace each vehicle's ``plan: FILE.plan`` (QGroundControl; relative to the mission
    file) by the start, goal/waypoints, altitude and speed of its mission items. Fields given
    next to ``plan`` win; the plan's lat/lon are placed with the terrain's geodetic anchor."""
    vehicles = doc.get("vehicles") if isinstance(doc, dict) else None
    if not isinstance(vehicles, list) or not any(
            isinstance(v, dict) and "plan" in v for v in vehicles):
        return doc
    from companion.mavlink.geo import GeoFrame
    from companion.qgc_plan import import_plan
    from companion.terrain.terrain import load_raw_mesh

    terrain = doc.get("terrain")
    terrain_path = None
    if isinstance(terrain, str) and terrain:
        terrain_path = _beside(path, terrain)
    seed = doc.get("seed", 0) if isinstance(doc.get("seed", 0), int) else 0
    geo = GeoFrame.from_frame(load_raw_mesh(terrain_path, seed=seed).frame)
    out = []
    for i, v in enumerate(vehicles):
        if not (isinstance(v, dict) and "plan" in v):
            out.append(v)
            continue
        ref = v["plan"]
        if not isinstance(ref, str) or not ref:
            raise UserError(f"{path}: vehicles[{i}].plan: must be a .plan file name "
                            f"(got {show(ref)})")
        plan_path = _beside(path, ref)
        try:
            plan = import_plan(plan_path, geo)
        except UserError as exc:
            raise UserError(f"{path}: vehicles[{i}].plan: {exc}") from None
        fields: dict[str, Any] = {"start": [float(c) for c in plan.start],
                                  "altitude_m": float(plan.altitude_m)}
        if len(plan.waypoints):
            fields["waypoints"] = [[float(x), float(y)] for x, y in plan.waypoints] + \
                [[float(c) for c in plan.goal]]
        else:
            fields["goal"] = [float(c) for c in plan.goal]
        if plan.speed_mps is not None:
            fields["cruise_speed_mps"] = float(plan.speed_mps)
        given = {k: val for k, val in v.items() if k != "plan"}
        if "goal" in given or "waypoints" in given:
            fields.pop("goal", None)
            fields.pop("waypoints", None)
        out.append({**fields, **given})
    return {**doc, "vehicles": out}



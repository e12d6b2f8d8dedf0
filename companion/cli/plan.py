"""``skylane mission schema``, ``skylane plan`` and ``skylane bench planner``: the mission file
and the routes planned for it, without flying them."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from companion import checks
from companion.cli.common import Parser, add_json_flag, add_terrain_flag, emit, positive_int
from companion.errors import UserError

# -- mission -------------------------------------------------------------------------------------


def add_mission_commands(root) -> None:
    """``skylane mission schema``."""
    mission = root.add_parser("mission", help="the mission file format")
    msub = mission.add_subparsers(dest="mission_command", required=True, parser_class=Parser)
    schema = msub.add_parser("schema", help="the mission file's JSON Schema (for editors and "
                                            "validators)")
    schema.add_argument("-o", "--output", type=Path, default=None,
                        help="write it to this .json file (default: print it)")
    schema.set_defaults(handler=_mission_schema)


def _mission_schema(args: argparse.Namespace) -> None:
    """Print or write :func:`companion.mission.schema.json_schema`."""
    from companion.files import atomic_path
    from companion.mission.schema import json_schema

    doc = json_schema()
    text = json.dumps(doc, indent=2) + "\n"
    if args.output is None:
        sys.stdout.write(text)
        return
    if args.output.is_dir() or not args.output.resolve().parent.is_dir():
        raise UserError(f"--output: {args.output}: expected a file in an existing folder")
    with atomic_path(args.output) as tmp:
        tmp.write_text(text)
    print(f"wrote {args.output}")


# -- plan ----------------------------------------------------------------------------------------


def add_plan_commands(root, bench) -> None:
    """``skylane plan`` and ``skylane bench planner``."""
    plan = root.add_parser("plan", help="plan validated routes for a mission file's vehicles")
    plan.add_argument("mission", type=Path)
    plan.add_argument("--terrain", type=Path, default=None, help="override the mission terrain")
    plan.add_argument("--mode", choices=("paper", "improved"), default="improved")
    plan.add_argument("--alternatives", type=positive_int, default=5)
    plan.add_argument("--plot", type=Path, default=None, help="write a top-view PNG")
    plan.add_argument("--frame", choices=("plane", "quadplane", "copter"), default=None,
                      help="plan every vehicle for this firmware, as skylane companion --frame")
    plan.add_argument("--from-the-ground", action="store_true",
                      help="plan the take-offs too, as the companion flies them: each plane's "
                           "climb and the heading it must face to take off")
    plan.add_argument("--export-plan", type=Path, default=None, metavar="DIR",
                      help="write each route as a QGroundControl .plan file into DIR")
    add_json_flag(plan)
    plan.set_defaults(handler=_plan)

    planner = bench.add_parser("planner", help="route planner timing and replan/failure rates")
    add_terrain_flag(planner)
    planner.add_argument("--missions", type=positive_int, default=1000)
    planner.add_argument("--band", type=float, nargs=2, default=(50.0, 60.0),
                         metavar=("LO", "HI"))
    planner.add_argument("--vehicle-class", default="multirotor-delivery")
    planner.add_argument("--speed", type=float, default=10.0)
    planner.add_argument("--radius", type=float, default=2.0)
    add_json_flag(planner)
    planner.set_defaults(handler=_bench_planner)


def _plan(args: argparse.Namespace) -> int:
    from companion.planner.planner import PlannerConfig, rates
    from companion.prepare import prepare_mission

    _check_plan_outputs(args)
    prepared = prepare_mission(args.mission, args.terrain, frame=args.frame)
    mission, terrain = prepared.mission, prepared.terrain
    planner, results = prepared.plan(
        PlannerConfig(mode=args.mode, alternatives=args.alternatives),
        from_the_ground=args.from_the_ground)
    vehicles = [{"id": v.id, **r.as_dict()} for v, r in zip(mission.vehicles, results,
                                                            strict=True)]
    summary = {"mission": str(args.mission), "mode": args.mode, **rates(results),
               "vehicles": vehicles}
    lines = [f"{v['id']}: " + (f"FAILED ({v['reason']})" if v["failed"] else
                               f"{len(v['waypoints'])} waypoints, {v['length_m']:.0f} m, "
                               f"{v['replans']} replans" + _departure_text(v)) for v in vehicles]
    if args.export_plan is not None:
        lines += _export_plans(args.export_plan, mission, terrain, results)
    if args.plot is not None:
        _plot_routes(args, mission, planner, results)
        lines.append(f"wrote {args.plot}")
    emit(summary, args.json, lines)
    return 0


def _check_plan_outputs(args: argparse.Namespace) -> None:
    """--export-plan and --plot, checked before planning: no half-written outputs."""
    if args.export_plan is not None and not args.export_plan.is_dir():
        raise UserError(f"--export-plan: {args.export_plan} is not a directory")
    if args.plot is not None:
        if args.plot.suffix.lower() != ".png":
            raise UserError(f"--plot: {args.plot}: expected a .png file")
        if args.plot.is_dir() or not args.plot.resolve().parent.is_dir():
            raise UserError(f"--plot: {args.plot}: expected a .png file in an existing folder")


def _export_plans(folder: Path, mission, terrain, results) -> list[str]:
    """Write each planned route as ``folder/<id>.plan``; the ``wrote ...`` lines."""
    from companion.mavlink.geo import GeoFrame
    from companion.qgc_plan import export_plan

    geo = GeoFrame.from_frame(terrain.mesh.frame)
    lines = []
    for spec, r in zip(mission.vehicles, results, strict=True):
        if r.waypoints is not None:
            out = export_plan(folder / f"{spec.id}.plan", r.waypoints, geo,
                              spec.cruise_speed_mps)
            lines.append(f"wrote {out}")
    return lines


def _plot_routes(args: argparse.Namespace, mission, planner, results) -> None:
    """The --plot PNG: one panel per obstacle map (altitude, radius), its routes drawn on it;
    at most four panels."""
    from companion.planner.plot import plot_maps

    panels: dict = {}
    for spec, r in zip(mission.vehicles, results, strict=True):
        key = planner.map_key(spec.altitude_m, spec.exclusion_radius_m)
        if key not in panels:
            panels[key] = (*planner.maps(spec.altitude_m, spec.exclusion_radius_m), [])
        if r.waypoints is not None:
            panels[key][2].append((spec.id, r.waypoints))
    plot_maps(args.plot, list(panels.values())[:4], title=f"{args.mission} ({args.mode})")


def _departure_text(v: dict) -> str:
    if not v.get("departure"):
        return ""
    heading = v.get("launch_heading_deg")
    return f"; departs {v['departure']}" + ("" if heading is None else
                                           f", facing {heading:.1f} deg")


def _bench_planner(args: argparse.Namespace) -> int:
    from companion.bench import planner_benchmark
    from companion.terrain.terrain import load_terrain
    from companion.vehicles import load_vehicle_classes

    if args.vehicle_class not in load_vehicle_classes():
        raise UserError(f"--vehicle-class: unknown class {args.vehicle_class!r}")
    lo, hi = args.band
    checks.check(0 <= lo < hi < math.inf, "band", f"need finite 0 <= LO < HI, got {lo} {hi}")
    checks.positive("speed", args.speed, "m/s")
    checks.positive("radius", args.radius, "m")
    terrain = load_terrain(args.terrain, seed=args.seed)
    r = planner_benchmark(terrain, missions=args.missions, seed=args.seed, band=(lo, hi),
                          vehicle_class=args.vehicle_class, speed=args.speed, radius=args.radius)
    emit(r, args.json, [
        f"cold map {r['cold_map_s']} s; route query median {r['paper_route_query_ms_median']} ms"
        f" (paper) / {r['improved_route_query_ms_median']} ms (improved)",
        f"replan rate {r['paper_replan_rate']:.2f} % (paper) / {r['improved_replan_rate']:.2f} %"
        f" (improved); failure rate {r['paper_failure_rate']:.3f} % / "
        f"{r['improved_failure_rate']:.3f} % over {r['attempts']} attempts",
    ])
    return 0

"""The ``skylane`` command line: parse -> config -> call a library function -> print.

Every subcommand is a thin shell. User errors (:class:`~companion.errors.UserError`, bad flags)
print one line on stderr and exit 2. Commands from other packages (the simulator) join through
the ``skylane.commands`` entry-point group, so ``companion`` never imports ``simulator``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Sequence
from importlib.metadata import entry_points
from pathlib import Path

from companion import checks
from companion.errors import FieldError, UserError, flag_message
from companion.resources import data_path, resolve_mission_path

EXIT_USER_ERROR = 2

#: The one place configuration fields meet flags of other names: a command that hands a flag's
#: value to a configuration reports that configuration's :class:`~companion.errors.FieldError`
#: as the flag (``skylane bench sim --threads 1000`` → ``--threads: ...``). Any other plain
#: field is its own flag (``min_separation`` → ``--min-separation``); a dotted configuration
#: path not listed here is set by no flag and printed as it is (``avoidance.horizon_s: ...``).
FIELD_FLAGS = {
    "avoidance.fallback": "fallback",  # skylane bench sim
    "avoidance.threads": "threads",  # skylane bench sim
    "city.seed": "seed",  # the default city's --seed
    "sim.dt": "dt",  # skylane sim
    "sim.t_max": "t_max",  # skylane sim
}


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error as one line (and exit 2), like every other error."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UserError(f"{self.prog}: {message}")


def build_parser() -> argparse.ArgumentParser:
    """The full ``skylane`` parser, including entry-point commands."""
    parser = _Parser(prog="skylane", description="Autonomous navigation for UAV fleets in cities.")
    parser.add_argument("--version", action="version", version=f"skylane {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    _add_terrain(sub)
    _add_mission(sub)
    groups = {"root": sub, "bench": _add_bench(sub)}
    _add_plan(sub, groups["bench"])
    _add_companion(sub)
    _add_demo(sub)
    # plug-ins get the command groups: {"root": top-level subparsers, "bench": bench subparsers}
    for ep in entry_points(group="skylane.commands"):
        ep.load()(groups)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``skylane``; returns the process exit code."""
    try:
        args = build_parser().parse_args(argv)
        if getattr(args, "mission", None) is not None:
            # the one place a mission argument may name a packaged example (``crossing``)
            args.mission = resolve_mission_path(args.mission)
        handler: Callable[[argparse.Namespace], int | None] = args.handler
        return int(handler(args) or 0)
    except UserError as exc:
        print(f"skylane: error: {flag_message(exc, FIELD_FLAGS)}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print("skylane: interrupted", file=sys.stderr)
        return 130


def _version() -> str:
    """The installed distribution's version (``importlib.metadata``)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("skylane")
    except PackageNotFoundError:  # pragma: no cover - imported from a bare checkout
        return "unknown"


def emit(result: dict, as_json: bool, lines: Sequence[str] = ()) -> None:
    """Print human lines, then (with ``--json``) one JSON object as the last line of stdout."""
    for line in lines:
        print(line)
    if as_json:
        print(json.dumps(result, sort_keys=False))


def add_json_flag(p: argparse.ArgumentParser) -> None:
    """The ``--json`` flag every inspecting/benchmarking command has."""
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")


def add_terrain_flag(p: argparse.ArgumentParser, positional: bool = False) -> None:
    """``--terrain PATH`` (or positional PATH) and ``--seed`` for the default city."""
    helptext = "mesh (PLY/OBJ/STL/GLB), OSM (.osm.pbf/.osm) or GeoJSON; default: generated city"
    if positional:
        p.add_argument("terrain", nargs="?", type=Path, default=None, help=helptext)
    else:
        p.add_argument("--terrain", type=Path, default=None, help=helptext)
    p.add_argument("--seed", type=int, default=0, help="seed of the default city (default 0)")


def arg(check: Callable, parse: Callable[[str], object] = float, *bounds) -> Callable:
    """An argparse ``type=`` made of a :mod:`companion.checks` check: the text parsed (``int``
    or ``float``), then ``check(field, value, *bounds)``; a bad value is an
    ``ArgumentTypeError`` with the check's problem (argparse names the flag: exit 2, one
    line)."""

    def convert(text: str):
        try:
            value = parse(text)
        except ValueError:
            what = "an integer" if parse is int else "a number"
            raise argparse.ArgumentTypeError(f"not {what}: {text!r}") from None
        try:
            return check("", value, *bounds)
        except FieldError as exc:
            raise argparse.ArgumentTypeError(exc.problem) from None

    convert.__name__ = getattr(check, "__name__", "value")
    return convert


#: argparse type: an integer >= 1.
positive_int = arg(checks.integer, int, 1)


# -- mission -------------------------------------------------------------------------------------


def _add_mission(sub) -> None:
    mission = sub.add_parser("mission", help="the mission file format")
    msub = mission.add_subparsers(dest="mission_command", required=True, parser_class=_Parser)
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


# -- terrain -------------------------------------------------------------------------------------


def _add_terrain(sub) -> None:
    terrain = sub.add_parser("terrain", help="generate, import and inspect city terrain")
    tsub = terrain.add_subparsers(dest="terrain_command", required=True, parser_class=_Parser)

    gen = tsub.add_parser("generate", help="write the procedural default city as PLY")
    gen.add_argument("--seed", type=int, default=0)
    gen.add_argument("-o", "--output", type=Path, required=True)
    add_json_flag(gen)
    gen.set_defaults(handler=_terrain_generate)

    imp = tsub.add_parser("import", help="extrude OSM buildings (.osm.pbf/.osm/.geojson) to PLY")
    imp.add_argument("input", type=Path)
    imp.add_argument("-o", "--output", type=Path, required=True)
    add_json_flag(imp)
    imp.set_defaults(handler=_terrain_import)

    info = tsub.add_parser("info", help="load, clean and index a terrain; report what was found")
    add_terrain_flag(info, positional=True)
    info.add_argument("--weld-tolerance", type=float, default=None, help="metres (default 1e-3)")
    add_json_flag(info)
    info.set_defaults(handler=_terrain_info)


def _terrain_generate(args: argparse.Namespace) -> None:
    from companion.terrain.citygen import CityConfig, generate_city
    from companion.terrain.io import save_ply

    city = generate_city(CityConfig(seed=args.seed))
    save_ply(args.output, city.mesh)
    result = {"output": str(args.output), "buildings": city.buildings,
              "vertices": len(city.mesh.vertices), "faces": len(city.mesh.faces),
              "injected_defects": city.injected}
    emit(result, args.json, [f"wrote {args.output}: {city.buildings} buildings, "
                             f"{len(city.mesh.faces)} triangles (seed {args.seed})"])


def _terrain_import(args: argparse.Namespace) -> None:
    from companion.terrain.io import save_ply
    from companion.terrain.osm import import_buildings

    imported = import_buildings(args.input)
    save_ply(args.output, imported.mesh)
    result = {"output": str(args.output), "volumes": imported.volumes,
              "vertices": len(imported.mesh.vertices), "faces": len(imported.mesh.faces),
              "frame": imported.mesh.frame.proj}
    emit(result, args.json, [f"wrote {args.output}: {imported.volumes} building volumes, "
                             f"{len(imported.mesh.faces)} triangles",
                             "data © OpenStreetMap contributors (ODbL)"])


def _terrain_info(args: argparse.Namespace) -> None:
    from companion.terrain.clean import WELD_TOLERANCE_M
    from companion.terrain.terrain import load_terrain

    tol = WELD_TOLERANCE_M if args.weld_tolerance is None else args.weld_tolerance
    checks.in_range("weld_tolerance", tol, 0, 1.0, "m")  # vertices closer than it are merged
    terrain = load_terrain(args.terrain, seed=args.seed, weld_tolerance=tol)
    info = terrain.info()
    clean = ", ".join(f"{k}={v}" for k, v in info["cleaning"].items())
    emit(info, args.json, [
        f"{info['source']}: {info['vertices']} vertices, {info['faces']} faces, "
        f"{info['groups']} groups, {info['bvh_nodes']} BVH nodes",
        f"bounds {info['bounds']}",
        f"cleaning: {clean}",
    ])


# -- bench ---------------------------------------------------------------------------------------


def _add_bench(sub):
    bench = sub.add_parser("bench", help="benchmarks (JSON on the last line with --json)")
    bsub = bench.add_subparsers(dest="bench_command", required=True, parser_class=_Parser)
    col = bsub.add_parser("collision", help="moving-sphere vs terrain query throughput")
    add_terrain_flag(col)
    col.add_argument("--queries", type=positive_int, default=1_000_000)
    col.add_argument("--bruteforce", type=positive_int, default=2_000,
                     help="queries checked against the brute-force reference")
    add_json_flag(col)
    col.set_defaults(handler=_bench_collision)
    return bsub


def _bench_collision(args: argparse.Namespace) -> int:
    from companion.terrain.terrain import load_terrain

    terrain = load_terrain(args.terrain, seed=args.seed)
    return _run_collision_bench(terrain, args.queries, args.seed, args.bruteforce, args.json)


def _run_collision_bench(terrain, queries: int, seed: int, brute: int, as_json: bool) -> int:
    from companion.bench import collision_benchmark

    result = collision_benchmark(terrain, queries=queries, seed=seed, brute_samples=brute)
    emit(result, as_json, [
        f"{result['queries']} queries on {result['faces']} triangles: "
        f"{result['queries_per_s']:,} /s (BVH), {result['fcl_queries_per_s']:,} /s (python-fcl), "
        f"{result['naive_queries_per_s']:,} /s (naive)",
        f"exactness: {result['misses_vs_bruteforce']} misses, "
        f"{result['false_hits_vs_bruteforce']} false hits in {result['bruteforce_checked']} "
        "brute-force checks",
    ])
    exact = result["misses_vs_bruteforce"] == 0 and result["false_hits_vs_bruteforce"] == 0
    return 0 if exact else 1


# -- plan ----------------------------------------------------------------------------------------


def _add_plan(sub, bench_sub) -> None:
    plan = sub.add_parser("plan", help="plan validated routes for a mission file's vehicles")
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

    bench = bench_sub.add_parser("planner", help="route planner timing and replan/failure rates")
    add_terrain_flag(bench)
    bench.add_argument("--missions", type=positive_int, default=1000)
    bench.add_argument("--band", type=float, nargs=2, default=(50.0, 60.0), metavar=("LO", "HI"))
    bench.add_argument("--vehicle-class", default="multirotor-delivery")
    bench.add_argument("--speed", type=float, default=10.0)
    bench.add_argument("--radius", type=float, default=2.0)
    add_json_flag(bench)
    bench.set_defaults(handler=_bench_planner)


def _plan(args: argparse.Namespace) -> int:
    from companion.planner.planner import PlannerConfig, rates
    from companion.prepare import prepare_mission

    if args.export_plan is not None and not args.export_plan.is_dir():
        raise UserError(f"--export-plan: {args.export_plan} is not a directory")
    if args.plot is not None:  # checked before planning: no half-written outputs
        if args.plot.suffix.lower() != ".png":
            raise UserError(f"--plot: {args.plot}: expected a .png file")
        if args.plot.is_dir() or not args.plot.resolve().parent.is_dir():
            raise UserError(f"--plot: {args.plot}: expected a .png file in an existing folder")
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
        from companion.mavlink.geo import GeoFrame
        from companion.qgc_plan import export_plan

        geo = GeoFrame.from_frame(terrain.mesh.frame)
        for spec, r in zip(mission.vehicles, results, strict=True):
            if r.waypoints is not None:
                out = export_plan(args.export_plan / f"{spec.id}.plan", r.waypoints, geo,
                                  spec.cruise_speed_mps)
                lines.append(f"wrote {out}")
    if args.plot is not None:
        from companion.planner.plot import plot_maps

        panels: dict = {}
        for spec, r in zip(mission.vehicles, results, strict=True):
            key = planner.map_key(spec.altitude_m, spec.exclusion_radius_m)
            if key not in panels:
                panels[key] = (*planner.maps(spec.altitude_m, spec.exclusion_radius_m), [])
            if r.waypoints is not None:
                panels[key][2].append((spec.id, r.waypoints))
        plot_maps(args.plot, list(panels.values())[:4], title=f"{args.mission} ({args.mode})")
        lines.append(f"wrote {args.plot}")
    emit(summary, args.json, lines)
    return 0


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


# -- companion -----------------------------------------------------------------------------------


def _add_companion(sub) -> None:
    comp = sub.add_parser("companion", help="fly a mission's vehicles over MAVLink "
                                            "(plan, avoid, guided setpoints)")
    comp.add_argument("mission", type=Path)
    comp.add_argument("--connect", action="append", default=None, metavar="URL",
                      help="tcp:H:P | udpin:H:P | udpout:H:P; one per vehicle or one shared "
                           "(default: each vehicle's connect: in the mission file)")
    comp.add_argument("--terrain", type=Path, default=None)
    comp.add_argument("--gcs", action="append", default=None, metavar="udp:HOST:PORT",
                      help="a ground station (QGroundControl, MAVProxy: udpin on that port) "
                           "routed both ways to every vehicle by sysid/compid, as "
                           "mavlink-router; may be given several times (default: the "
                           "mission's companion.gcs)")
    comp.add_argument("--tlog", type=Path, default=None, metavar="PATH",
                      help="write the companion's own .tlog: every frame it sends and "
                           "receives, on the vehicle links and the --gcs endpoints (a frame "
                           "it routes on is logged once, as received)")
    comp.add_argument("--signing-key", type=Path, default=None, metavar="FILE",
                      help="MAVLink 2 signing: 32-byte key file or passphrase (as the vehicles)")
    comp.add_argument("--record", type=Path, default=None, metavar="OUT.rrd",
                      help="save a Rerun recording of the flight (estimates, autonomy)")
    comp.add_argument("--view", action="store_true", help="spawn a Rerun viewer")
    comp.add_argument("--viewer", default=None, metavar="URL",
                      help="stream to a running Rerun viewer (rerun+http://HOST:PORT/proxy)")
    comp.add_argument("--timeout", type=float, default=None,
                      help="wall seconds (default: the mission's companion.timeout_s)")
    comp.add_argument("--frame", choices=("plane", "quadplane", "copter"), default=None,
                      help="plan every vehicle for this firmware (a vehicle whose class flies "
                           "another frame is planned with the frame's shipped class); a "
                           "vehicle that reports another frame is not launched")
    add_progress_flags(comp)
    add_json_flag(comp)
    comp.set_defaults(handler=_companion)


def check_tlog_path(path: Path) -> None:
    """A .tlog path the companion can append to, checked before the planning (UserError):
    opened for append (an existing log is kept), or created and removed again."""
    if path.is_dir():
        raise UserError(f"--tlog: {path} is a directory")
    if not path.parent.is_dir():
        raise UserError(f"--tlog: {path.parent}: no such directory")
    existed = path.exists()
    try:
        with open(path, "ab"):
            pass
    except OSError as exc:
        raise UserError(f"--tlog: {path}: cannot write ({exc.strerror})") from None
    if not existed:
        path.unlink()


def add_progress_flags(p: argparse.ArgumentParser) -> None:
    """``--progress KIND`` and ``--quiet``: live progress on stderr (see companion.progress)."""
    from companion.progress import KINDS

    p.add_argument("--progress", choices=KINDS, default="auto",
                   help="progress on stderr: live panel on a terminal, plain lines otherwise "
                        "(auto), or plain / jsonl (for a parent process) / none")
    p.add_argument("--quiet", action="store_true", help="no progress (same as --progress none)")


def _companion(args: argparse.Namespace) -> int:
    import socket
    import time

    from companion.mavlink.endpoints import check_endpoint, check_gcs, parse_endpoint
    from companion.mavlink.geo import GeoFrame
    from companion.mission import MAX_TIME_S
    from companion.planner.departures import GROUNDING, grounded_plan
    from companion.prepare import prepare_mission, read_mission
    from companion.progress import open_progress
    from companion.runtime import CompanionRuntime
    from companion.vehicles import load_vehicle_classes

    started = time.monotonic()
    classes = load_vehicle_classes()
    mission = read_mission(args.mission, args.frame, classes)
    if args.connect is None:
        missing = [v.id for v in mission.vehicles if v.connect is None]
        if missing:
            raise UserError(f"--connect: required (the mission gives no connect: for "
                            f"{', '.join(missing[:3])}{'...' if len(missing) > 3 else ''})")
        args.connect = [v.connect for v in mission.vehicles]
    for url in args.connect:
        try:
            check_endpoint(url)
        except ValueError as exc:
            raise UserError(f"--connect: {exc}") from None
    if len(args.connect) not in (1, len(mission.vehicles)):
        raise UserError(f"--connect: give one URL per vehicle ({len(mission.vehicles)}) or one "
                        f"shared URL, got {len(args.connect)}")
    gcs = []
    if args.gcs is None:
        args.gcs = [] if mission.companion.gcs is None else [mission.companion.gcs]
    for url in args.gcs:
        try:
            check_gcs(url)
        except ValueError as exc:
            raise UserError(f"--gcs: {exc}") from None
        _, host, port = parse_endpoint(url)
        try:  # resolved once here: the link loop must never wait on a name lookup
            gcs.append((socket.gethostbyname(host), port))
        except OSError:
            raise UserError(f"--gcs: cannot resolve host {host!r} in {url}") from None
    if args.tlog is not None:
        check_tlog_path(args.tlog)
    timeout = args.timeout if args.timeout is not None else mission.companion.timeout_s
    checks.in_range("timeout", timeout, 0, MAX_TIME_S, "s", open_lo=True)
    from companion.mavlink.signing import read_signing_key

    key = read_signing_key(args.signing_key) if args.signing_key is not None else None
    if args.record is not None:
        from companion.telemetry.rerun_view import check_record_path

        check_record_path(args.record)  # before the planning
    progress = open_progress("none" if args.quiet else args.progress)
    terrain_path = args.terrain if args.terrain is not None else \
        mission.resolved_terrain(args.mission)
    progress.stage(f"preparing: terrain {terrain_path or 'default city'}")
    prepared = prepare_mission(args.mission, args.terrain, mission=mission, classes=classes)
    terrain = prepared.terrain
    progress.stage(f"preparing: planning and validating {len(mission.vehicles)} routes "
                   f"({time.monotonic() - started:.1f} s)")
    planner, plans = prepared.plan(from_the_ground=True)
    failed = [(v.id, p.reason) for v, p in zip(mission.vehicles, plans, strict=True)
              if p.failed and not p.reason.startswith(GROUNDING)]
    if failed:
        raise UserError(f"{args.mission}: no flyable route for "
                        f"{', '.join(k for k, _ in failed)} ({failed[0][0]}: {failed[0][1]})")
    # a plane that cannot climb out of its start, or stop at its goal, stays on the ground;
    # the others fly
    grounded = {i: p.reason for i, p in enumerate(plans) if p.failed}
    for i, why in grounded.items():
        progress.stage(f"not launched: {mission.vehicles[i].id}, {why}")
        plans[i] = grounded_plan(mission.vehicles[i])
    routes = prepared.routes(plans)
    progress.stage(f"preparing: {len(routes)} routes validated "
                   f"({time.monotonic() - started:.1f} s); loading or compiling the flight kernels")
    view = None
    try:
        if args.record is not None or args.view or args.viewer is not None:
            from companion.telemetry.static import log_scene
            from companion.telemetry.view_process import ViewProcess

            view = ViewProcess.open(routes.ids, record=args.record, spawn=args.view,
                                  connect=args.viewer)
            log_scene(view, routes, terrain, planner,
                      [(v.altitude_m, v.exclusion_radius_m) for v in mission.vehicles])
        runtime = CompanionRuntime(routes, args.connect,
                                   GeoFrame.from_frame(terrain.mesh.frame), terrain.collider,
                                   mission.avoidance.config(), gcs, mission.sysids,
                                   [classes[v.vehicle_class].frame for v in mission.vehicles],
                                   view, key, progress, started,
                                   tlog=None if args.tlog is None else str(args.tlog),
                                   launch_headings=[p.launch_heading for p in plans],
                                   grounded=grounded)
    except BaseException:
        if view is not None:  # e.g. a vehicle link that cannot be opened: no partial .rrd
            view.abort()
        raise
    import signal

    def _stop(signum, frame):  # run() leaves the vehicles in a safe state on the way out
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, _stop)
    result = runtime.run(timeout, mission.companion.link_timeout_s)
    lines = [f"{result['arrived']}/{result['uavs']} arrived, {result['activations']} "
             f"activations, {result['resolution_failures']} resolution failures; ready in "
             f"{result['ready_s']} s, worst heartbeat gap {result['max_heartbeat_gap_s']} s, "
             f"{result['deadline_misses']} deadline misses"]
    lines += [f"released (no longer commanded): {k}, {why}"
              for k, why in result["released_why"].items()]
    lines += [f"not launched: {k}, {why}" for k, why in result["not_launched_why"].items()]
    if result["stopped_by"]:
        lines.append(f"stopped by {result['stopped_by']}; left in a safe state: " +
                     (", ".join(f"{k} ({v})" for k, v in result["left_safe"].items())
                      or "none airborne"))
    emit({k: v for k, v in result.items() if k != "events"}, args.json, lines)
    if result["stopped_by"] == "SIGINT":
        return 130
    if result["stopped_by"]:
        return 143
    return 0 if result["arrived"] == result["uavs"] else 1


# -- demo ----------------------------------------------------------------------------------------


DEMO_MISSION = data_path("missions", "crossing.yaml")  # packaged, see companion.resources


def _add_demo(sub) -> None:
    demo = sub.add_parser("demo", help="the main job: terrain, collision engine, plan and fly "
                                       "the example mission on the default city")
    add_terrain_flag(demo)
    add_json_flag(demo)
    demo.set_defaults(handler=_demo)


def _demo(args: argparse.Namespace) -> int:
    from companion.terrain.terrain import load_terrain

    terrain = load_terrain(args.terrain, seed=args.seed)
    info = terrain.info()
    print(f"terrain: {info['source']}: {info['faces']} triangles in {info['groups']} groups, "
          f"BVH of {info['bvh_nodes']} nodes")
    print("cleaning: " + ", ".join(f"{k}={v}" for k, v in info["cleaning"].items()))
    code = _run_collision_bench(terrain, 200_000, args.seed, 500, False)
    if args.terrain is None and DEMO_MISSION.is_file():
        # the example mission is written for the default city: plan its routes and fly them
        # (``sim`` comes from the simulator through the entry point, not an import)
        sim = build_parser().parse_args(["sim", str(DEMO_MISSION), *(["--json"] * args.json)])
        print(f"mission {DEMO_MISSION.name}:")
        code |= int(sim.handler(sim) or 0)
    elif args.json:
        print(json.dumps(info))
    return code


if __name__ == "__main__":  # pragma: no cover - exercised through subprocess tests
    sys.exit(main())

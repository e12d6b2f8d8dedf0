"""``skylane companion``: fly a mission's vehicles over MAVLink (plan, avoid, guided setpoints).

Every flag is checked before the (long) planning, in the order its errors are reported; then
the routes are planned and validated, the vehicles' links opened, and the link loop run until
every vehicle arrived, the timeout, or a signal (which leaves the vehicles in a safe state).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

from companion import checks
from companion.cli.common import add_json_flag, add_progress_flags, emit
from companion.errors import UserError


def add_companion_command(root) -> None:
    """``skylane companion``."""
    comp = root.add_parser("companion", help="fly a mission's vehicles over MAVLink "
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


@dataclass
class _Flight:
    """What the planning hands the link loop."""

    terrain: object
    planner: object
    routes: object
    launch_headings: list
    grounded: dict[int, str]  # vehicle index -> why it stays on the ground


def _companion(args: argparse.Namespace) -> int:
    import time

    # Loaded before the clock starts (filterpy and the flight code take seconds): ready_s and
    # the progress lines count from a loaded program, not from the interpreter's start.
    from companion.mavlink.geo import GeoFrame
    from companion.prepare import read_mission
    from companion.progress import open_progress
    from companion.runtime import CompanionRuntime
    from companion.vehicles import load_vehicle_classes

    started = time.monotonic()
    classes = load_vehicle_classes()
    mission = read_mission(args.mission, args.frame, classes)
    gcs, timeout, key = _check_flags(args, mission)
    progress = open_progress("none" if args.quiet else args.progress)
    flight = _plan_flight(args, mission, classes, progress, started)
    view = None
    try:
        if args.record is not None or args.view or args.viewer is not None:
            view = _open_view(args, mission, flight)
        runtime = CompanionRuntime(flight.routes, args.connect,
                                   GeoFrame.from_frame(flight.terrain.mesh.frame),
                                   flight.terrain.collider, mission.avoidance.config(), gcs,
                                   mission.sysids,
                                   [classes[v.vehicle_class].frame for v in mission.vehicles],
                                   view, key, progress, started,
                                   tlog=None if args.tlog is None else str(args.tlog),
                                   launch_headings=flight.launch_headings,
                                   grounded=flight.grounded)
    except BaseException:
        if view is not None:  # e.g. a vehicle link that cannot be opened: no partial .rrd
            view.abort()
        raise
    import signal

    def _stop(signum, frame):  # run() leaves the vehicles in a safe state on the way out
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, _stop)
    result = runtime.run(timeout, mission.companion.link_timeout_s)
    emit({k: v for k, v in result.items() if k != "events"}, args.json, _outcome_lines(result))
    if result["stopped_by"] == "SIGINT":
        return 130
    if result["stopped_by"]:
        return 143
    return 0 if result["arrived"] == result["uavs"] else 1


def _check_flags(args: argparse.Namespace, mission) -> tuple[list, float, bytes | None]:
    """The flags, checked before the planning; returns the resolved ground stations, the
    timeout and the signing key (``args.connect`` and ``args.gcs`` get the mission's
    defaults)."""
    from companion.mavlink.signing import read_signing_key
    from companion.mission import MAX_TIME_S

    _check_vehicle_links(args, mission)
    gcs = _ground_stations(args, mission)
    if args.tlog is not None:
        check_tlog_path(args.tlog)
    timeout = args.timeout if args.timeout is not None else mission.companion.timeout_s
    checks.in_range("timeout", timeout, 0, MAX_TIME_S, "s", open_lo=True)
    key = read_signing_key(args.signing_key) if args.signing_key is not None else None
    if args.record is not None:
        from companion.telemetry.rerun_view import check_record_path

        check_record_path(args.record)  # before the planning
    return gcs, timeout, key


def _check_vehicle_links(args: argparse.Namespace, mission) -> None:
    """--connect: the mission's connect: URLs by default; one URL per vehicle or one shared."""
    from companion.mavlink.endpoints import check_endpoint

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


def _ground_stations(args: argparse.Namespace, mission) -> list[tuple[str, int]]:
    """--gcs (default: the mission's companion.gcs) as (IP address, port) pairs."""
    import socket

    from companion.mavlink.endpoints import check_gcs, parse_endpoint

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
    return gcs


def _plan_flight(args: argparse.Namespace, mission, classes, progress, started: float) -> _Flight:
    """Load the terrain, plan and validate every route from the ground; a vehicle that cannot
    take off or land is grounded (the others fly), any other failure is a UserError."""
    import time

    from companion.planner.departures import GROUNDING, grounded_plan
    from companion.prepare import prepare_mission

    terrain_path = args.terrain if args.terrain is not None else \
        mission.resolved_terrain(args.mission)
    progress.stage(f"preparing: terrain {terrain_path or 'default city'}")
    prepared = prepare_mission(args.mission, args.terrain, mission=mission, classes=classes)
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
    return _Flight(prepared.terrain, planner, routes, [p.launch_heading for p in plans], grounded)


def _open_view(args: argparse.Namespace, mission, flight: _Flight):
    """The Rerun view process (--record, --view, --viewer) with the static scene logged."""
    from companion.telemetry.static import log_scene
    from companion.telemetry.view_process import ViewProcess

    view = ViewProcess.open(flight.routes.ids, record=args.record, spawn=args.view,
                            connect=args.viewer)
    try:
        log_scene(view, flight.routes, flight.terrain, flight.planner,
                  [(v.altitude_m, v.exclusion_radius_m) for v in mission.vehicles])
    except BaseException:
        view.abort()  # as a failure after it opened: no partial .rrd
        raise
    return view


def _outcome_lines(result: dict) -> list[str]:
    """The human summary of a flight: arrivals, avoidance, timing, who was released, who was
    never launched, and what a stop left in a safe state."""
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
    return lines

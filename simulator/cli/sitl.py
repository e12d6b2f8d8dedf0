"""``skylane simulator`` (simulated vehicles that speak ArduPilot-compatible MAVLink) and
``skylane sitl`` (simulator + companion processes flying a mission end to end)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from companion import checks
from companion.cli import add_json_flag, add_progress_flags, emit, positive_int
from companion.errors import UserError
from simulator.environment import (
    SITL_DEFAULT,
    Environment,
    add_environment_flags,
    environment_from_args,
)


def add_sitl_commands(root) -> None:
    """``skylane simulator`` and ``skylane sitl``."""
    _add_simulator_command(root)
    _add_sitl_command(root)


def _endpoint(text: str) -> tuple[str, int]:
    """argparse type: "udp:HOST:PORT"."""
    from companion.mavlink.endpoints import parse_endpoint

    try:
        kind, host, port = parse_endpoint(text)
    except ValueError:
        kind = None
    if kind != "udp":
        raise argparse.ArgumentTypeError(f"expected udp:HOST:PORT (port 1-65535), got {text!r}")
    return host, port


def _check_log_dir(path: Path | None) -> None:
    """``--log-dir`` must be (or be creatable as) a directory: no file in the way."""
    if path is None:
        return
    for p in (path, *path.parents):
        if p.exists():
            if not p.is_dir():
                where = f"{path}" if p == path else f"{path}: {p}"
                raise UserError(f"--log-dir: {where} is not a directory")
            return


def parse_workers(text: str) -> int | str:
    """argparse type: ``auto`` or an integer > 0."""
    return "auto" if text == "auto" else positive_int(text)


WORKERS_HELP = ("simulator processes, vehicles split evenly, one MAVLink network (default auto: "
                "one per core above 60 vehicles, else 1)")


def _add_simulator_command(root) -> None:
    """``skylane simulator``."""
    sim = root.add_parser(
        "simulator", help="simulated vehicles that speak ArduPilot-compatible MAVLink")
    who = sim.add_mutually_exclusive_group()
    who.add_argument("--vehicles", type=positive_int, default=None, help="number of vehicles")
    who.add_argument("--mission", type=Path, default=None,
                     help="spawn the mission file's vehicles at their starts")
    sim.add_argument("--frame", choices=("plane", "quadplane", "copter"), default=None,
                     help="firmware every vehicle runs: ArduPlane, QuadPlane (Q_ENABLE=1) or "
                          "ArduCopter (default: each vehicle class's frame; plane for "
                          "--vehicles)")
    sim.add_argument("--base-port", type=positive_int, default=5760,
                     help="vehicle i on TCP BASE + 10 i (default 5760, as SITL)")
    sim.add_argument("--host", type=_host, default="127.0.0.1")
    sim.add_argument("--gcs", type=_endpoint, default=None, help="udp:HOST:PORT for a GCS")
    sim.add_argument("--companion", type=_endpoint, default=None,
                     help="udp:HOST:PORT, vehicle i sends to PORT + i")
    sim.add_argument("--speedup", type=float, default=1.0)
    sim.add_argument("--signing-key", type=Path, default=None,
                     help="file with a 32-byte key, or a passphrase (key = SHA-256 of it)")
    sim.add_argument("--terrain", type=Path, default=None)
    sim.add_argument("--no-terrain", action="store_true", help="no ground truth terrain")
    sim.add_argument("--log-dir", type=Path, default=None, help="tlogs and ground truth")
    sim.add_argument("--duration", type=float, default=None, help="simulated seconds to run")
    sim.add_argument("--workers", type=parse_workers, default="auto", help=WORKERS_HELP)
    sim.add_argument("--strict", action="store_true",
                     help="conformance: print every command or message the real firmware would "
                          "refuse or ignore to stderr and exit 1 if there was any (they are "
                          "always counted in the summary and logged to LOG_DIR/conformance.jsonl)")
    add_environment_flags(sim, Environment(), "here: SITL's own")
    add_json_flag(sim)
    sim.set_defaults(handler=_simulator)


def _add_sitl_command(root) -> None:
    """``skylane sitl``."""
    run = root.add_parser("sitl", help="simulator + companion processes over MAVLink, "
                                       "flying a mission end to end",
                          description="Exit 0 only if every vehicle arrived and the "
                          "ground truth has no terrain collision and no loss of "
                          "separation (with the fleet or with traffic); else 1.")
    run.add_argument("mission", type=Path)
    run.add_argument("--terrain", type=Path, default=None)
    run.add_argument("--speedup", type=float, default=4.0)
    run.add_argument("--timeout", type=float, default=1800.0,
                     help="wall seconds the companion flies before it gives up and leaves "
                          "the vehicles in a safe state (default 1800)")
    run.add_argument("--frame", choices=("plane", "quadplane", "copter"), default=None,
                     help="every vehicle runs this firmware (default: its class's frame)")
    run.add_argument("--log-dir", type=Path, default=None,
                     help="vehicle_<sysid>.tlog, companion.tlog and ground truth (default: a "
                          "new temporary folder, printed at the end)")
    run.add_argument("--signing-key", type=Path, default=None, metavar="FILE",
                     help="MAVLink 2 signing on every link (32-byte key file or passphrase)")
    run.add_argument("--record", type=Path, default=None, metavar="OUT.rrd",
                     help="Rerun recording of the companion's view of the flight")
    run.add_argument("--workers", type=parse_workers, default="auto",
                     help="the simulator's processes (see skylane simulator --workers)")
    run.add_argument("--gcs", action="append", default=None, metavar="udp:HOST:PORT",
                     help="a ground station routed both ways through the companion "
                          "(skylane companion --gcs); may be given several times")
    run.add_argument("--strict", action="store_true",
                     help="conformance: exit 1 if the companion sent anything the real firmware "
                          "would refuse or ignore, one line per kind on stderr (always in the "
                          "summary's \"conformance\" and LOG_DIR/conformance.jsonl)")
    link = run.add_argument_group("degraded companion-vehicle links (a loopback proxy)")
    link.add_argument("--link-loss", type=float, default=0.0, help="frame loss probability")
    link.add_argument("--link-latency", type=float, default=0.0, help="one-way delay [s]")
    link.add_argument("--link-jitter", type=float, default=0.0, help="extra random delay [s]")
    link.add_argument("--link-duplicate", type=float, default=0.0, help="duplication prob.")
    link.add_argument("--link-reorder", type=float, default=0.0, help="reordering prob.")
    link.add_argument("--link-seed", type=int, default=0)
    add_environment_flags(run, SITL_DEFAULT, "here: moderate, ON")
    add_progress_flags(run)
    add_json_flag(run)
    run.set_defaults(handler=_sitl)


#: Fastest simulated clock, in multiples of real time: beyond it a vehicle's 400 Hz loop and
#: its telemetry no longer fit a second of wall time (and 1e300 would never advance).
MAX_SPEEDUP = 50.0


def _check_speedup(speedup: float) -> None:
    checks.in_range("speedup", speedup, 0, MAX_SPEEDUP, open_lo=True)


def _host(text: str) -> str:
    """argparse type of a listening address: given explicitly, never empty (an empty host
    binds every interface, which must be asked for as 0.0.0.0)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("give an address to listen on: 127.0.0.1 (the "
                                         "default) keeps the simulator on this machine, "
                                         "0.0.0.0 opens it to every interface")
    return text.strip()


def _simulator(args: argparse.Namespace) -> int:
    from companion.mavlink.signing import read_signing_key
    from simulator.mavlink.launch import build_server, summarise_processes

    _check_speedup(args.speedup)
    if args.duration is not None:
        checks.positive("duration", args.duration, "s")
    _check_log_dir(args.log_dir)
    key = read_signing_key(args.signing_key) if args.signing_key else None
    server = build_server(vehicles=args.vehicles, mission=args.mission, host=args.host,
                          base_port=args.base_port, gcs=args.gcs, companion=args.companion,
                          speedup=args.speedup, signing_key=key, terrain=args.terrain,
                          no_terrain=args.no_terrain, log_dir=args.log_dir,
                          workers=args.workers, frame=args.frame, strict=args.strict,
                          environment=environment_from_args(args, Environment()))
    import signal

    def _stop(_sig, _frame):
        raise KeyboardInterrupt  # the loop closes sockets and flushes tlogs on its way out

    signal.signal(signal.SIGTERM, _stop)
    n = server.n if hasattr(server, "pids") else len(server.pilots)
    where = f", {len(server.pids)} worker processes (pids {' '.join(map(str, server.pids))})" \
        if hasattr(server, "pids") else ""
    print(f"simulator: {n} vehicles, sysid 1..{n}, TCP {args.host}:{args.base_port}"
          f"..{args.base_port + 10 * (n - 1)}{where}", flush=True)
    try:
        stats = summarise_processes(server.run(args.duration))
    finally:
        server.close()
    lost = stats.get("worker_errors", [])
    emit(stats, args.json, [f"stopped after {stats['sim_s']} s simulated",
                            *(f"simulator worker lost: {e}" for e in lost)])
    if lost:
        return 1  # a worker died: its vehicles went silent
    return 1 if args.strict and _nonconforming(stats["conformance"]) else 0


def _sitl(args: argparse.Namespace) -> int:
    from companion.progress import open_progress
    from simulator.netem import Impairment
    from simulator.sitl import run_sitl

    _check_speedup(args.speedup)
    if args.record is not None and (args.record.suffix != ".rrd" or
                                    not args.record.resolve().parent.is_dir()):
        raise UserError(f"--record: {args.record}: expected a .rrd file in an existing folder")
    checks.in_range("timeout", args.timeout, 0, 86400.0, "s", open_lo=True)  # a day
    _check_log_dir(args.log_dir)
    from companion.mavlink.endpoints import check_gcs

    for url in args.gcs or ():
        try:
            check_gcs(url)
        except ValueError as exc:
            raise UserError(f"--gcs: {exc}") from None
    impair = Impairment(args.link_loss, args.link_latency, args.link_jitter,
                        args.link_duplicate, args.link_reorder, args.link_seed)
    r = run_sitl(args.mission, terrain=None if args.terrain is None else str(args.terrain),
                 speedup=args.speedup, log_dir=args.log_dir, timeout_s=args.timeout,
                 impair=impair if impair.active else None, record=args.record,
                 signing_key=args.signing_key, workers=args.workers, frame=args.frame,
                 gcs=args.gcs, environment=environment_from_args(args, SITL_DEFAULT),
                 progress=open_progress("none" if args.quiet else args.progress))
    emit(r, args.json, [
        f"{r['arrived']}/{r['uavs']} arrived; avoidance {r['activations']} activations, "
        f"{r['resolution_failures']} failures; ground truth {r['terrain_collisions']} terrain "
        f"collisions, {r['losses_of_separation']} losses of separation; "
        f"{r['conformance']['entries']} commands or messages the firmware would refuse or ignore",
        f"CPU: simulator {r['simulator_cpu_s']} s, companion {r['companion_cpu_s']} s over "
        f"{r['sitl_wall_s']} s; tlogs in {r['log_dir']}"])
    if args.strict and _nonconforming(r["conformance"]):
        return 1
    return 0 if _flown_safely(r) else 1


def _flown_safely(r: dict) -> bool:
    """Every vehicle arrived, and the ground truth saw it done safely: a run that lost
    separation is not a success whatever arrived."""
    return r["arrived"] == r["uavs"] and r["terrain_collisions"] == 0 and \
        r["losses_of_separation"] == 0 and r.get("traffic_losses_of_separation", 0) == 0


def _nonconforming(summary: dict) -> bool:
    """Print one stderr line per kind of conformance entry; True if there was any."""
    for kind, n in summary["by_kind"].items():
        print(f"conformance: {n} x {kind}", file=sys.stderr)
    return summary["entries"] > 0

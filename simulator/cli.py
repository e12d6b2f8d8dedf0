"""The simulator's ``skylane`` subcommands, registered via the ``skylane.commands`` entry point.

``skylane sim MISSION.yaml`` and ``skylane bench sim``: thin shells over :mod:`simulator.fleet`.
"""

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


def register(groups: dict) -> None:
    """Add ``sim`` to the root command group and ``sim`` to ``bench``."""
    sim = groups["root"].add_parser("sim", help="fly a mission file's vehicles in fast sim time")
    sim.add_argument("mission", type=Path, help="mission YAML (see missions/README.md)")
    sim.add_argument("--terrain", type=Path, default=None,
                     help="override the mission's terrain (mesh, OSM or GeoJSON)")
    sim.add_argument("--dt", type=float, default=0.1, help="step [s] (default 0.1)")
    sim.add_argument("--t-max", type=float, default=None, help="stop time [s]")
    sim.add_argument("--no-avoidance", action="store_true",
                     help="fly the routes without collision avoidance (for comparison)")
    sim.add_argument("--record", type=Path, default=None, metavar="OUT.rrd",
                     help="record a Rerun view of the flight (written whole at the end)")
    sim.add_argument("--view", action="store_true",
                     help="spawn the Rerun viewer and watch the flight live")
    sim.add_argument("--viewer", default=None, metavar="URL",
                     help="stream to a running Rerun viewer, e.g. "
                          "rerun+http://127.0.0.1:9876/proxy")
    add_json_flag(sim)
    sim.set_defaults(handler=_sim)

    view = groups["root"].add_parser(
        "view", help="open a Rerun recording (.rrd), or a campaign database's metrics per band, "
                     "in the Rerun viewer")
    view.add_argument("file", type=Path, help="a .rrd recording, or a campaign database "
                                              "(.sqlite, .sqlite3, .db)")
    view.add_argument("--record", type=Path, default=None, metavar="OUT.rrd",
                      help="campaign database: write its recording here instead of viewing")
    add_json_flag(view)
    view.set_defaults(handler=_view)

    bench = groups["bench"].add_parser("sim", help="fleet simulation throughput over a terrain")
    bench.add_argument("--terrain", type=Path, default=None,
                       help="default: the real Manhattan mesh in ../shared/data if present")
    bench.add_argument("--uavs", type=positive_int, default=100)
    bench.add_argument("--sim-seconds", type=float, default=300.0)
    bench.add_argument("--seed", type=int, default=0)
    bench.add_argument("--no-avoidance", action="store_true",
                       help="pure flight: straight routes at 50-160 m, no avoidance")
    bench.add_argument("--hold-departures", action="store_true",
                       help="hold a UAV due to depart while its first t_hor of flight meets "
                            "traffic, as the companion does (default: each takes off at its "
                            "departure time, as in the paper)")
    bench.add_argument("--fallback", default="", metavar="KINDS",
                       help="manoeuvre kinds (comma-separated: vertical, horizontal, speed) "
                            "a cluster the vertical manoeuvres leave with a failure is "
                            "resolved once more with (default: none, as the paper)")
    bench.add_argument("--threads", type=positive_int, default=1,
                       help="threads for the avoidance's fleet-wide prediction and terrain "
                            "checks (AvoidanceConfig.threads; the same flight)")
    bench.add_argument("--record", nargs="?", const=True, default=False, metavar="OUT.rrd",
                       help="also fly it while recording a Rerun view every step and report "
                            "record_overhead (the recording is kept only if OUT.rrd is given)")
    bench.add_argument("--repeats", type=positive_int, default=3,
                       help="with --record: runs with and without recording, alternated")
    bench.add_argument("--record-every", type=float, default=0.0, metavar="S",
                       help="with --record: log the fleet every S simulated seconds "
                            "(default 0: every step)")
    add_json_flag(bench)
    bench.set_defaults(handler=_bench_sim)
    pred = groups["bench"].add_parser(
        "prediction", help="prediction error at t_hor against the simulator's truth, per frame, "
                           "with the class model and with the identified one")
    pred.add_argument("--frames", default="plane,quadplane,copter",
                      help="comma-separated frames (default plane,quadplane,copter)")
    pred.add_argument("--vehicles", type=positive_int, default=4, help="per frame (default 4)")
    pred.add_argument("--seconds", type=float, default=240.0, help="flight time [s]")
    pred.add_argument("--every", type=float, default=5.0, help="prediction period [s]")
    add_environment_flags(pred, SITL_DEFAULT, "as skylane sitl")
    add_json_flag(pred)
    pred.set_defaults(handler=_bench_prediction)
    _register_campaign(groups)
    _register_simulator(groups)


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


def _workers(text: str) -> int | str:
    """argparse type: ``auto`` or an integer > 0."""
    return "auto" if text == "auto" else positive_int(text)


WORKERS_HELP = ("simulator processes, vehicles split evenly, one MAVLink network (default auto: "
                "one per core above 60 vehicles, else 1)")


def _register_simulator(groups: dict) -> None:
    sim = groups["root"].add_parser(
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
    sim.add_argument("--workers", type=_workers, default="auto", help=WORKERS_HELP)
    sim.add_argument("--strict", action="store_true",
                     help="conformance: print every command or message the real firmware would "
                          "refuse or ignore to stderr and exit 1 if there was any (they are "
                          "always counted in the summary and logged to LOG_DIR/conformance.jsonl)")
    add_environment_flags(sim, Environment(), "here: SITL's own")
    add_json_flag(sim)
    sim.set_defaults(handler=_simulator)

    run = groups["root"].add_parser("sitl", help="simulator + companion processes over MAVLink, "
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
    run.add_argument("--workers", type=_workers, default="auto",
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

    bench = groups["bench"].add_parser("sitl", help="simulator process throughput")
    bench.add_argument("--vehicles", type=positive_int, default=100)
    bench.add_argument("--duration", type=float, default=20.0, help="simulated seconds")
    bench.add_argument("--base-port", type=positive_int, default=16760)
    bench.add_argument("--workers", type=_workers, default="auto", help=WORKERS_HELP)
    add_json_flag(bench)
    bench.set_defaults(handler=_bench_sitl)

    cold = groups["bench"].add_parser(
        "cold-start", help="the first run on a fresh machine: sitl with an empty numba cache "
                           "while another process burns a core")
    cold.add_argument("missions", type=Path, nargs="*", default=[Path("crossing.yaml")],
                      help="mission files or packaged example names (default: crossing.yaml)")
    cold.add_argument("--terrain", type=Path, default=None)
    cold.add_argument("--no-burn", action="store_true", help="leave both cores free")
    add_json_flag(cold)
    cold.set_defaults(handler=_bench_cold_start)


def _bench_cold_start(args: argparse.Namespace) -> int:
    from companion.resources import resolve_mission_path
    from simulator.cold_start import cold_start_benchmark

    runs = [cold_start_benchmark(resolve_mission_path(m), args.terrain, burn=not args.no_burn)
            for m in args.missions]
    lines = [f"{r['mission']}: {r['arrived']}/{r['uavs']} arrived, {r['terrain_collisions']} "
             f"terrain collisions, {r['losses_of_separation']} losses of separation; ready in "
             f"{r['ready_s']} s, heartbeat gap <= {r['max_heartbeat_gap_s']} s, setpoint gap "
             f"<= {r['max_setpoint_gap_s']} s, cycle p50/p99 {r['autonomy_cycle_ms_p50']}/"
             f"{r['autonomy_cycle_ms_p99']} ms, {r['deadline_misses']} deadline misses, "
             f"{len(r['kernels_first_used_in_flight'] or [])} kernels first used in flight"
             for r in runs]
    emit({"runs": runs}, args.json, lines)
    clean = all(r["arrived"] == r["uavs"] and r["terrain_collisions"] == 0 and
                r["losses_of_separation"] == 0 for r in runs)
    return 0 if clean else 1


#: Longest flight of a prediction benchmark [s] and largest fleet of a simulation benchmark.
MAX_BENCH_S = 3600.0
MAX_BENCH_UAVS = 10_000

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


def _bench_sitl(args: argparse.Namespace) -> int:
    from simulator.mavlink.launch import sitl_benchmark

    checks.positive("duration", args.duration, "s")
    result = sitl_benchmark(args.vehicles, args.duration, args.base_port, args.workers)
    per = ", ".join(f"{p['process']} {p['cpu_percent']} %" for p in result["cpu_per_process"])
    emit(result, args.json, [f"{result['vehicles']} vehicles on {result['workers']} worker(s): "
                             f"{result['realtime_factor']}x real time, {result['cpu_percent']} % "
                             f"CPU ({per}), {result['messages_per_s']:.0f} messages/s"])
    return 0


def _band(text: str) -> tuple[float, float]:
    """argparse type: "LO-HI" metres."""
    try:
        lo, hi = (float(x) for x in text.split("-"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LO-HI in metres, got {text!r}") from None
    return lo, hi


def _register_campaign(groups: dict) -> None:
    mc = groups["root"].add_parser("montecarlo", help="Monte Carlo campaign (paper Tables 1-2)")
    mc.add_argument("--band", type=_band, action="append", default=None,
                    help="altitude band LO-HI [m], repeatable (default: 50-60 100-110 150-160)")
    mc.add_argument("--sims", type=positive_int, default=20, help="simulations per band and mode")
    mc.add_argument("--uavs", type=positive_int, default=100)
    mc.add_argument("--seed", type=int, default=0)
    mc.add_argument("--workers", type=positive_int, default=1)
    mc.add_argument("--dask", default=None, metavar="ADDRESS", help="Dask scheduler address")
    mc.add_argument("--sim-timeout", type=float, default=None, metavar="S",
                    help="a simulation on a local worker counts as hung once it has used S "
                         "CPU seconds (first-use kernel compilation included) or its worker "
                         "has used under 0.1%% of one CPU over the last S seconds; judged by "
                         "CPU time, not wall time, so a busy machine is no hang. A hung one is "
                         "stopped, retried alone, then given up")
    mc.add_argument("--mode", choices=("paper", "improved", "both"), default="improved")
    mc.add_argument("--alternatives", type=positive_int, default=20,
                    help="candidate routes an attempt may try before it counts as a failure "
                         "(default 20; each is searched only when the one before collided)")
    mc.add_argument("--min-separation", type=float, default=0.0, metavar="M",
                    help="minimum start-goal distance [m] (default 0, as the paper: only "
                         "routes shorter than cruise speed x t_hor are discarded)")
    mc.add_argument("--phi-max", type=float, default=None, metavar="DEG",
                    help="bank limit of every UAV [deg] (default: its class's, 30)")
    mc.add_argument("--sensitivity", action="store_true",
                    help="run the campaign once per bank limit 30/45/60 deg and cruise speed "
                         "10/15 m/s, on the same missions (skylane report adds the "
                         "sensitivity table)")
    mc.add_argument("--manoeuvres", default="vertical",
                    help="comma-separated: vertical,horizontal,speed (default vertical)")
    mc.add_argument("--terrain", type=Path, default=None,
                    help="mesh/OSM/GeoJSON (default: the embedded default city)")
    mc.add_argument("--db", type=Path, required=True, help="SQLite results database")
    mc.add_argument("--resume", action="store_true", help="continue a campaign in --db")
    mc.add_argument("--allow-mixed", action="store_true",
                    help="store a different configuration in the same database")
    add_json_flag(mc)
    mc.set_defaults(handler=_montecarlo)

    rep = groups["root"].add_parser("report", help="Tables 1-2, Figs 18-19 from a campaign db")
    rep.add_argument("db", type=Path)
    rep.add_argument("--out", type=Path, required=True)
    add_json_flag(rep)
    rep.set_defaults(handler=_report)


def _montecarlo(args: argparse.Namespace) -> int:
    from simulator.campaign.execute import run_campaign, sensitivity_variants
    from simulator.campaign.spec import PAPER_BANDS, CampaignConfig

    modes = ("paper", "improved") if args.mode == "both" else (args.mode,)
    config = CampaignConfig(bands=tuple(args.band or PAPER_BANDS), sims=args.sims,
                            uavs=args.uavs, seed=args.seed, modes=modes,
                            manoeuvres=tuple(m.strip() for m in args.manoeuvres.split(",")),
                            alternatives=args.alternatives,
                            min_separation_m=args.min_separation, phi_max_deg=args.phi_max)
    if args.resume and not args.db.is_file():
        raise UserError(f"--resume: {args.db}: no such campaign database (drop --resume to "
                        "start a new campaign)")
    if args.sensitivity and args.phi_max is not None:
        raise UserError("--phi-max: the sensitivity study sets the bank limits itself "
                        "(30/45/60 deg); drop one of --phi-max and --sensitivity")
    result = run_campaign(sensitivity_variants(config) if args.sensitivity else config, args.db,
                          terrain=None if args.terrain is None else str(args.terrain),
                          workers=args.workers, dask_address=args.dask, resume=args.resume,
                          allow_mixed=args.allow_mixed, progress=not args.json,
                          sim_timeout_s=args.sim_timeout)
    lines = [f"{m['variant'] + ' ' if m['variant'] else ''}{m['band']} m [{m['mode']}]: "
             f"{m['sims']} sims, RR_RP {m['replan_rate']:.3g} %, "
             f"FR_RP {m['failure_rate']:.3g} %, FR_CR {m['resolution_failure_rate']:.3g} % "
             f"({m['activations']} activations), {m['losses_of_separation']} losses of "
             f"separation, {m['terrain_collisions']} terrain collisions" for m in result["bands"]]
    lines.append(f"{result['simulations_run']} simulations in {result['wall_s']} s "
                 f"({result['sims_per_s']} sims/s, {result['uav_s_per_wall_s']} UAV-s per s)")
    emit(result, args.json, lines)
    return 0


def _report(args: argparse.Namespace) -> int:
    from simulator.campaign.report import write_report

    result = write_report(args.db, args.out)
    emit(result, args.json, [f"wrote {f}" for f in result["files"]])
    return 0


def _sim(args: argparse.Namespace) -> int:
    from simulator.fleet import SimConfig
    from simulator.run import run_mission_file

    SimConfig(dt=args.dt, t_max=args.t_max)  # --dt, --t-max checked before the planning
    view = None
    if args.record is not None or args.view or args.viewer is not None:
        import functools

        from companion.telemetry.rerun_view import check_connect_url, check_record_path
        from companion.telemetry.view_process import ViewProcess

        if args.record is not None:  # checked before the (long) planning
            check_record_path(args.record)
        if args.viewer is not None:
            check_connect_url(args.viewer, reachable=True)
        view = functools.partial(ViewProcess.open, record=args.record, spawn=args.view,
                                 connect=args.viewer)
    run = run_mission_file(args.mission, terrain_override=args.terrain, dt=args.dt,
                           t_max=args.t_max, avoidance=not args.no_avoidance, view=view)
    summary = run.summary()
    if run.recording is not None:
        summary["recording"] = str(run.recording)
    lines = [f"planned {summary['planned']} routes: {summary['plan_failures']} failed, "
             f"{summary['plan_replans']} replans"]
    lines += [f"  plan failed: {why}" for why in (p.reason for p in run.plans if p.failed)]
    lines.append(f"{summary['uavs']} UAVs, {summary['sim_s']} s simulated in "
                 f"{summary['wall_s']} s ({summary['realtime_factor']}x real time): "
                 f"{summary['arrived']} arrived, {summary['terrain_collisions']} terrain "
                 f"collisions, {summary['losses_of_separation']} losses of separation; "
                 f"avoidance: {summary['activations']} activations, "
                 f"{summary['resolution_failures']} failures")
    if run.flight is not None:
        lines += [f"  terrain collision: t={e['t']} s {e['id']} at {e['position']}"
                  for e in run.flight.terrain_collisions[:20]]
        lines += [f"  conflict: t={e['t']} s {e['ids'][0]}-{e['ids'][1]} d={e['distance']} m"
                  for e in run.flight.uav_conflicts[:20]]
    if run.recording is not None:
        lines.append(f"recording: {run.recording} (skylane view {run.recording})")
    emit(summary, args.json, lines)
    return 0


CAMPAIGN_SUFFIXES = (".sqlite", ".sqlite3", ".db")


def _view(args: argparse.Namespace) -> int:
    path: Path = args.file
    if not path.exists():
        raise UserError(f"{path}: no such file")
    if path.is_dir():
        raise UserError(f"{path}: is a directory, not a .rrd recording or campaign database")
    suffix = path.suffix.lower()
    try:
        with path.open("rb") as fh:
            head = fh.read(16)
    except OSError as exc:
        raise UserError(f"{path}: cannot read ({exc.strerror})") from None
    if suffix == ".rrd":
        if not head.startswith(b"RRF"):
            raise UserError(f"{path}: not a Rerun recording (no RRF header)")
        if args.record is not None:
            raise UserError(f"--record: {path} is already a recording (--record is for "
                            "campaign databases)")
        from companion.telemetry.rerun_view import spawn_viewer

        pid = spawn_viewer(path)
        emit({"file": str(path), "viewer_pid": pid}, args.json,
             [f"opened {path} in the Rerun viewer (pid {pid})"])
        return 0
    if suffix not in CAMPAIGN_SUFFIXES:
        raise UserError(f"{path}: unknown file type {suffix or '(no extension)'}; expected a "
                        f".rrd recording or a campaign database ({', '.join(CAMPAIGN_SUFFIXES)})")
    if not head.startswith(b"SQLite format 3\0"):
        raise UserError(f"{path}: not an SQLite campaign database")
    from simulator.campaign_view import view_campaign

    result = view_campaign(path, record=args.record, spawn=args.record is None)
    where = result["recording"] or "the Rerun viewer"
    emit(result, args.json, [f"{path}: {result['rows']} band/mode rows "
                             f"({', '.join(result['bands'])} m; {', '.join(result['modes'])}), "
                             f"{result['snapshots']} snapshots -> {where}"])
    return 0


def _bench_sim(args: argparse.Namespace) -> int:
    from simulator.bench import sim_benchmark

    checks.positive("sim_seconds", args.sim_seconds, "s")
    checks.check(args.uavs <= MAX_BENCH_UAVS, "uavs",
                 f"at most {MAX_BENCH_UAVS} (a city-size fleet), got {args.uavs}")
    checks.non_negative("record_every", args.record_every, "s")
    if args.record is not False and args.record is not True:
        from companion.telemetry.rerun_view import check_record_path

        check_record_path(args.record)  # before the (long) planning
    from companion.avoidance.config import AvoidanceConfig

    fallback = tuple(k for k in args.fallback.split(",") if k)
    # --fallback, --threads checked before the (long) planning (FIELD_FLAGS names the flags)
    AvoidanceConfig(fallback=fallback, threads=args.threads)
    result = sim_benchmark(args.terrain, uavs=args.uavs, sim_seconds=args.sim_seconds,
                           seed=args.seed, avoidance=not args.no_avoidance, record=args.record,
                           repeats=args.repeats, record_every_s=args.record_every,
                           hold_departures=args.hold_departures, threads=args.threads,
                           fallback=fallback)
    lines = [f"{result['uavs']} UAVs x {result['sim_s']} s on {result['terrain']}: "
             f"{result['realtime_factor']}x real time, {result['uav_steps_per_s']:,} UAV-steps/s"]
    if "record_overhead" in result:
        lines.append(f"recording every step: x{result['record_overhead']} simulation wall time "
                     f"(median x{result['record_overhead_median']}; CPU "
                     f"x{result['record_overhead_cpu']}), {result['record_bytes'] / 1e6:.1f} MB"
                     f"; scene {result['record_static_s']} s, closing "
                     f"{result['record_close_s']} s")
    emit(result, args.json, lines)
    return 0


def _bench_prediction(args: argparse.Namespace) -> int:
    from simulator.prediction_bench import prediction_benchmark

    env = environment_from_args(args, SITL_DEFAULT)
    for name in ("seconds", "every"):
        checks.in_range(name, getattr(args, name), 0, MAX_BENCH_S, "s", open_lo=True)
    frames = tuple(f.strip() for f in args.frames.split(",") if f.strip())
    r = prediction_benchmark(frames, args.vehicles, args.seconds, args.every,
                             env.seed, env)
    lines = [f"t_hor {r['t_hor_s']:g} s, wind {env.wind_spd:g} m/s from {env.wind_dir:g} deg, "
             f"turbulence {env.wind_turb:g}, mismatch {env.mismatch:g}; position error at t_hor "
             "[m] mean / p95 / max:"]
    for f, v in r["frames"].items():
        c, i = v["class_model"], v["identified"]
        lines.append(f"  {f:9s} ({v['samples']} predictions) class model {c['mean_m']} / "
                     f"{c['p95_m']} / {c['max_m']}; identified {i['mean_m']} / {i['p95_m']} / "
                     f"{i['max_m']}")
    emit(r, args.json, lines)
    return 0

"""``skylane bench sim | prediction | sitl | cold-start``: the simulator's benchmarks."""

from __future__ import annotations

import argparse
from pathlib import Path

from companion import checks
from companion.cli import add_json_flag, emit, positive_int
from simulator.cli.sitl import WORKERS_HELP, parse_workers
from simulator.environment import SITL_DEFAULT, add_environment_flags, environment_from_args

#: Longest flight of a prediction benchmark [s] and largest fleet of a simulation benchmark.
MAX_BENCH_S = 3600.0
MAX_BENCH_UAVS = 10_000


def add_bench_commands(bench) -> None:
    """The simulator's ``skylane bench`` subcommands."""
    _add_fleet_benches(bench)
    _add_mavlink_benches(bench)


def _add_fleet_benches(bench) -> None:
    """``bench sim`` and ``bench prediction``: the fleet flown in this process."""
    sim = bench.add_parser("sim", help="fleet simulation throughput over a terrain")
    sim.add_argument("--terrain", type=Path, default=None,
                     help="default: the real Manhattan mesh in ../shared/data if present")
    sim.add_argument("--uavs", type=positive_int, default=100)
    sim.add_argument("--sim-seconds", type=float, default=300.0)
    sim.add_argument("--seed", type=int, default=0)
    sim.add_argument("--no-avoidance", action="store_true",
                     help="pure flight: straight routes at 50-160 m, no avoidance")
    sim.add_argument("--hold-departures", action="store_true",
                     help="hold a UAV due to depart while its first t_hor of flight meets "
                          "traffic, as the companion does (default: each takes off at its "
                          "departure time, as in the paper)")
    sim.add_argument("--fallback", default="", metavar="KINDS",
                     help="manoeuvre kinds (comma-separated: vertical, horizontal, speed) "
                          "a cluster the vertical manoeuvres leave with a failure is "
                          "resolved once more with (default: none, as the paper)")
    sim.add_argument("--threads", type=positive_int, default=1,
                     help="threads for the avoidance's fleet-wide prediction and terrain "
                          "checks (AvoidanceConfig.threads; the same flight)")
    sim.add_argument("--record", nargs="?", const=True, default=False, metavar="OUT.rrd",
                     help="also fly it while recording a Rerun view every step and report "
                          "record_overhead (the recording is kept only if OUT.rrd is given)")
    sim.add_argument("--repeats", type=positive_int, default=3,
                     help="with --record: runs with and without recording, alternated")
    sim.add_argument("--record-every", type=float, default=0.0, metavar="S",
                     help="with --record: log the fleet every S simulated seconds "
                          "(default 0: every step)")
    add_json_flag(sim)
    sim.set_defaults(handler=_bench_sim)
    pred = bench.add_parser(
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


def _add_mavlink_benches(bench) -> None:
    """``bench sitl`` and ``bench cold-start``: simulator (and companion) processes."""
    sitl = bench.add_parser("sitl", help="simulator process throughput")
    sitl.add_argument("--vehicles", type=positive_int, default=100)
    sitl.add_argument("--duration", type=float, default=20.0, help="simulated seconds")
    sitl.add_argument("--base-port", type=positive_int, default=16760)
    sitl.add_argument("--workers", type=parse_workers, default="auto", help=WORKERS_HELP)
    add_json_flag(sitl)
    sitl.set_defaults(handler=_bench_sitl)

    cold = bench.add_parser(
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


def _bench_sitl(args: argparse.Namespace) -> int:
    from simulator.mavlink.launch import sitl_benchmark

    checks.positive("duration", args.duration, "s")
    result = sitl_benchmark(args.vehicles, args.duration, args.base_port, args.workers)
    per = ", ".join(f"{p['process']} {p['cpu_percent']} %" for p in result["cpu_per_process"])
    emit(result, args.json, [f"{result['vehicles']} vehicles on {result['workers']} worker(s): "
                             f"{result['realtime_factor']}x real time, {result['cpu_percent']} % "
                             f"CPU ({per}), {result['messages_per_s']:.0f} messages/s"])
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

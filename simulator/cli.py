"""The simulator's ``skylane`` subcommands, registered via the ``skylane.commands`` entry point.

``skylane sim MISSION.yaml`` and ``skylane bench sim``: thin shells over :mod:`simulator.fleet`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from companion.cli import add_json_flag, emit, positive_int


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
    add_json_flag(sim)
    sim.set_defaults(handler=_sim)

    bench = groups["bench"].add_parser("sim", help="fleet simulation throughput over a terrain")
    bench.add_argument("--terrain", type=Path, default=None,
                       help="default: the real Manhattan mesh in ../shared/data if present")
    bench.add_argument("--uavs", type=positive_int, default=100)
    bench.add_argument("--sim-seconds", type=float, default=300.0)
    bench.add_argument("--seed", type=int, default=0)
    bench.add_argument("--no-avoidance", action="store_true",
                       help="pure flight: straight routes at 50-160 m, no avoidance")
    add_json_flag(bench)
    bench.set_defaults(handler=_bench_sim)


def _sim(args: argparse.Namespace) -> int:
    from simulator.run import run_mission_file

    run = run_mission_file(args.mission, terrain_override=args.terrain, dt=args.dt,
                           t_max=args.t_max, avoidance=not args.no_avoidance)
    summary = run.summary()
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
    emit(summary, args.json, lines)
    return 0


def _bench_sim(args: argparse.Namespace) -> int:
    from simulator.bench import sim_benchmark

    result = sim_benchmark(args.terrain, uavs=args.uavs, sim_seconds=args.sim_seconds,
                           seed=args.seed, avoidance=not args.no_avoidance)
    emit(result, args.json, [
        f"{result['uavs']} UAVs x {result['sim_s']} s on {result['terrain']}: "
        f"{result['realtime_factor']}x real time, {result['uav_steps_per_s']:,} UAV-steps/s"])
    return 0

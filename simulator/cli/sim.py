"""``skylane sim`` (a mission file's vehicles in fast sim time, :mod:`simulator.fleet`) and
``skylane view`` (a recording, or a campaign database's metrics, in the Rerun viewer)."""

from __future__ import annotations

import argparse
from pathlib import Path

from companion.cli import add_json_flag, emit
from companion.errors import UserError


def add_sim_commands(root) -> None:
    """``skylane sim`` and ``skylane view``."""
    sim = root.add_parser("sim", help="fly a mission file's vehicles in fast sim time")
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

    view = root.add_parser(
        "view", help="open a Rerun recording (.rrd), or a campaign database's metrics per band, "
                     "in the Rerun viewer")
    view.add_argument("file", type=Path, help="a .rrd recording, or a campaign database "
                                              "(.sqlite, .sqlite3, .db)")
    view.add_argument("--record", type=Path, default=None, metavar="OUT.rrd",
                      help="campaign database: write its recording here instead of viewing")
    add_json_flag(view)
    view.set_defaults(handler=_view)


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

"""``skylane montecarlo`` and ``skylane report``: Monte Carlo campaigns (paper Tables 1-2)."""

from __future__ import annotations

import argparse
from pathlib import Path

from companion.cli import add_json_flag, emit, positive_int
from companion.errors import UserError


def _band(text: str) -> tuple[float, float]:
    """argparse type: "LO-HI" metres."""
    try:
        lo, hi = (float(x) for x in text.split("-"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LO-HI in metres, got {text!r}") from None
    return lo, hi


def add_campaign_commands(root) -> None:
    """``skylane montecarlo`` and ``skylane report``."""
    mc = root.add_parser("montecarlo", help="Monte Carlo campaign (paper Tables 1-2)")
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

    rep = root.add_parser("report", help="Tables 1-2, Figs 18-19 from a campaign db")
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

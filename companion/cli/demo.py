"""``skylane demo``: terrain, collision engine, then plan and fly the example mission."""

from __future__ import annotations

import argparse
import json

from companion.cli.common import add_json_flag, add_terrain_flag
from companion.cli.terrain import run_collision_bench
from companion.resources import data_path

DEMO_MISSION = data_path("missions", "crossing.yaml")  # packaged, see companion.resources


def add_demo_command(root) -> None:
    """``skylane demo``."""
    demo = root.add_parser("demo", help="the main job: terrain, collision engine, plan and fly "
                                        "the example mission on the default city")
    add_terrain_flag(demo)
    add_json_flag(demo)
    demo.set_defaults(handler=_demo)


def _demo(args: argparse.Namespace) -> int:
    from companion.cli import build_parser
    from companion.terrain.terrain import load_terrain

    terrain = load_terrain(args.terrain, seed=args.seed)
    info = terrain.info()
    print(f"terrain: {info['source']}: {info['faces']} triangles in {info['groups']} groups, "
          f"BVH of {info['bvh_nodes']} nodes")
    print("cleaning: " + ", ".join(f"{k}={v}" for k, v in info["cleaning"].items()))
    code = run_collision_bench(terrain, 200_000, args.seed, 500, False)
    if args.terrain is None and DEMO_MISSION.is_file():
        # the example mission is written for the default city: plan its routes and fly them
        # (``sim`` comes from the simulator through the entry point, not an import)
        sim = build_parser().parse_args(["sim", str(DEMO_MISSION), *(["--json"] * args.json)])
        print(f"mission {DEMO_MISSION.name}:")
        code |= int(sim.handler(sim) or 0)
    elif args.json:
        print(json.dumps(info))
    return code

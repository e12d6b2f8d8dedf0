"""``skylane terrain generate | import | info`` and ``skylane bench collision``."""

from __future__ import annotations

import argparse
from pathlib import Path

from companion import checks
from companion.cli.common import Parser, add_json_flag, add_terrain_flag, emit, positive_int


def add_terrain_commands(root) -> None:
    """``skylane terrain`` and its subcommands."""
    terrain = root.add_parser("terrain", help="generate, import and inspect city terrain")
    tsub = terrain.add_subparsers(dest="terrain_command", required=True, parser_class=Parser)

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


def add_collision_bench(bench) -> None:
    """``skylane bench collision``."""
    col = bench.add_parser("collision", help="moving-sphere vs terrain query throughput")
    add_terrain_flag(col)
    col.add_argument("--queries", type=positive_int, default=1_000_000)
    col.add_argument("--bruteforce", type=positive_int, default=2_000,
                     help="queries checked against the brute-force reference")
    add_json_flag(col)
    col.set_defaults(handler=_bench_collision)


def _bench_collision(args: argparse.Namespace) -> int:
    from companion.terrain.terrain import load_terrain

    terrain = load_terrain(args.terrain, seed=args.seed)
    return run_collision_bench(terrain, args.queries, args.seed, args.bruteforce, args.json)


def run_collision_bench(terrain, queries: int, seed: int, brute: int, as_json: bool) -> int:
    """Run and print the collision benchmark (``skylane demo`` runs a short one); 1 if the BVH
    disagreed with the brute-force reference."""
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

"""Write a campaign-like mission: N UAVs between random free points of a terrain.

Starts and goals are pads drawn uniformly from the free points of the terrain's footprint (inset
by a margin): points whose vertical column up to the band's top is clear of buildings by
``--clearance`` metres (so a VTOL can climb and land there), on a 5 m grid jittered within its
cell. Every pad is at least ``--pad-spacing`` metres from every other (a start and a goal are
never shared, as no two vehicles can stand on one pad), and a vehicle's start and goal are at
least ``--min-distance`` apart; altitudes are uniform in the band, departures uniform in
[0, --spread] s. Each pair is kept
only if the long-term planner finds a route for it and, for each frame of ``--frames``, a
take-off from its start as the companion flies it from the ground (a plane's climb-out, in the
design wind, and the way out at its goal included), so the file flies as written on each.

Usage:
  python tools/make_random_mission.py OUT.yaml --n 100 --band 100 110 [--terrain PLY]
      [--terrain-field PATH] [--seed 0] [--spread 60] [--clearance 8] [--pad-spacing 40]
      [--frames plane,quadplane,copter]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from companion.arrival import column_clear
from companion.mission import as_frame, parse_mission
from companion.planner.planner import PlannerConfig, RoutePlanner, plan_mission
from companion.terrain.terrain import load_terrain
from companion.vehicles import load_vehicle_classes

CLASS = "multirotor-delivery"


#: Grid step of the free points [m]; a pad is jittered within its cell.
GRID_STEP_M = 5.0


def main() -> None:
    args = _parse_args()
    rng = np.random.default_rng(args.seed)
    # the mission's seed is also its default city's (companion.mission: seed), so the points
    # are drawn in the city the mission will be flown in
    terrain = load_terrain(args.terrain, seed=args.seed)
    classes = load_vehicle_classes()
    planner = RoutePlanner(terrain, PlannerConfig())
    pads = _Pads(terrain, args, rng)
    vehicles: list[dict] = []
    tries = 0
    while len(vehicles) < args.n:
        a = pads.free_point()
        b = None if a is None else pads.free_point(away_from=a)
        tries += 1
        if a is None or (b is None and tries > 50 * args.n):
            raise SystemExit(f"make_random_mission: only {len(vehicles)} of {args.n} vehicles "
                             f"fit at --pad-spacing {args.pad_spacing:g} m")
        if b is None:
            continue
        v = {"id": f"uav{len(vehicles) + 1:03d}", "start": a, "goal": b,
             "altitude_m": round(float(rng.uniform(*args.band)), 1),
             "departure_s": round(float(rng.uniform(0.0, args.spread)), 1)}
        if not _flies(v, planner, classes, args.frames):
            continue
        vehicles.append(v)
        pads.taken.extend(np.array(p) for p in (a, b))
    args.out.write_text("\n".join(_mission_lines(args, vehicles)) + "\n")
    print(f"wrote {args.out} ({len(vehicles)} vehicles)")


def _parse_args() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--band", type=float, nargs=2, default=(100.0, 110.0))
    ap.add_argument("--terrain", type=Path, default=None, help="mesh (default city if omitted)")
    ap.add_argument("--terrain-field", default=None,
                    help="terrain: value written into the mission (relative to OUT's folder)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--spread", type=float, default=60.0, help="departure window [s]")
    ap.add_argument("--clearance", type=float, default=8.0, help="column clearance [m]")
    ap.add_argument("--pad-spacing", type=float, default=40.0,
                    help="least distance between any two pads (starts and goals) [m]")
    ap.add_argument("--min-distance", type=float, default=400.0)
    ap.add_argument("--margin", type=float, default=60.0)
    ap.add_argument("--frames", default="plane,quadplane,copter",
                    help="frames every vehicle must be able to take off as (comma-separated; "
                         "'' for none)")
    return ap.parse_args()


class _Pads:
    """The terrain's free points and the pads already taken from them."""

    def __init__(self, terrain, args: argparse.Namespace, rng: np.random.Generator) -> None:
        self.terrain, self.args, self.rng = terrain, args, rng
        self.top = args.band[1]
        self.taken: list[np.ndarray] = []
        lo, hi = terrain.mesh.vertices[:, :2].min(0), terrain.mesh.vertices[:, :2].max(0)
        lo, hi = lo + args.margin, hi - args.margin
        # the free points, found at once on a grid: drawing them by rejection over a city with
        # little open ground took minutes, and clustered the pads in its few open squares
        # (seed 3: 21 pads within 30 m, 63 pairs closer than two exclusion radii)
        step = GRID_STEP_M
        gx, gy = np.meshgrid(np.arange(lo[0], hi[0], step), np.arange(lo[1], hi[1], step))
        grid = np.column_stack([gx.ravel(), gy.ravel()])
        radius = np.full(len(grid), args.clearance)
        blocked = terrain.collider.sweep_hits(
            np.column_stack([grid, np.full(len(grid), self.top + 5.0)]),
            np.column_stack([grid, radius]), radius)
        self.free = grid[~blocked]

    def free_point(self, away_from: list[float] | None = None) -> list[float] | None:
        """A free point ``--pad-spacing`` from every pad (and ``--min-distance`` from
        ``away_from``), or None when none is left."""
        free, args, step = self.free, self.args, GRID_STEP_M
        ok = np.ones(len(free), dtype=bool)
        for q in self.taken:
            ok &= np.hypot(*(free - q).T) >= args.pad_spacing + 1.5 * step  # the jitter
        if away_from is not None:
            ok &= np.hypot(*(free - away_from).T) >= args.min_distance
        while ok.any():
            k = self.rng.choice(np.flatnonzero(ok))
            p = free[k] + self.rng.uniform(-step / 2, step / 2, 2)
            if column_clear(self.terrain.collider, p, self.top + 5.0, 0.0, args.clearance):
                return [round(float(p[0]), 1), round(float(p[1]), 1)]
            ok[k] = False
        return None


def _flies(v: dict, planner: RoutePlanner, classes, frames: str) -> bool:
    """The long-term planner finds a route for ``v`` and, for each of ``frames``, a take-off
    from its start as the companion flies it from the ground."""
    doc = {"version": 1, "defaults": {"vehicle_class": CLASS, "cruise_speed_mps": 10.0,
                                      "exclusion_radius_m": 3.0}, "vehicles": [v]}
    drawn = parse_mission(doc, "draw", classes)
    return not (plan_mission(planner, drawn, classes)[0].failed or any(
        plan_mission(planner, as_frame(drawn, f, "draw", classes), classes,
                     from_the_ground=True)[0].failed
        for f in filter(None, frames.split(","))))


def _mission_lines(args: argparse.Namespace, vehicles: list[dict]) -> list[str]:
    """The mission file: a header saying how it was drawn, then one line per vehicle."""
    where = f"the embedded default city (seed {args.seed})" if args.terrain is None else \
        args.terrain.name
    lines = [
        f"# Generated by tools/make_random_mission.py: {args.n} UAVs between random free points",
        f"# of {where} ({args.clearance:g} m clear up to the band, pads "
        f"{args.pad_spacing:g} m apart), {args.band[0]:g}-{args.band[1]:g} m, departures within "
        f"{args.spread:g} s (seed {args.seed}); every route was planned when drawn"
        + (f", and every take-off as {args.frames.replace(',', ', ')}." if args.frames else "."),
        "version: 1", f"name: {args.out.stem}", f"seed: {args.seed}",
        f"terrain: {args.terrain_field if args.terrain_field else 'null'}", "defaults:",
        f"  vehicle_class: {CLASS}", "  cruise_speed_mps: 10", "  exclusion_radius_m: 3",
        "vehicles:"]
    for v in vehicles:
        lines.append(f"  - {{id: {v['id']}, start: {v['start']}, goal: {v['goal']}, "
                     f"altitude_m: {v['altitude_m']}, departure_s: {v['departure_s']}}}")
    return lines


if __name__ == "__main__":
    main()

"""``skylane bench sim``: fleet simulation throughput with ground-truth terrain checks."""

from __future__ import annotations

import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.avoidance.config import AvoidanceConfig
from companion.errors import UserError
from companion.planner.planner import PlannerConfig
from companion.routes import Routes, straight_routes
from companion.terrain.terrain import Terrain, load_terrain
from companion.vehicles import load_vehicle_classes
from simulator.fleet import SimConfig, SimResult, simulate

MANHATTAN = Path(__file__).resolve().parents[2] / "shared" / "data" / "manhattan_midtown_lod1.ply"


def sim_benchmark(
    terrain_path: str | os.PathLike | None = None,
    uavs: int = 100,
    sim_seconds: float = 300.0,
    seed: int = 0,
    avoidance: bool = True,
    record: str | os.PathLike | bool = False,
    repeats: int = 3,
    record_every_s: float = 0.0,
    hold_departures: bool = False,
    threads: int = 1,
    fallback: tuple[str, ...] = (),
) -> dict:
    """Time the fleet simulation over a terrain.

    With avoidance (default): ``uavs`` multirotors on planned, validated, crossing routes at
    50-60 m, departing within 30 s, cooperative avoidance (vertical manoeuvres) on; reports the
    avoidance counters and the share of time spent in prediction, detection and resolution.
    Without: the pure-flight figure: straight routes at 50-160 m; vehicles keep flying through
    terrain contacts (``stop_on_collision=False``) so the load stays at ``uavs``.

    With ``record`` (True: temporary files, or a ``.rrd`` path to keep) the same simulation is
    also flown, alternately, without and while recording a Rerun view every step
    (:mod:`companion.telemetry.rerun_view`): ``record_overhead`` = fastest recorded / fastest
    unrecorded wall time of the simulation loop (see :func:`_record_overhead`).
    ``threads``: avoidance threads (``AvoidanceConfig.threads``; the flight is the same).
    ``fallback``: manoeuvre kinds a failed cluster is resolved once more with
    (``AvoidanceConfig.fallback``).
    ``hold_departures`` (with avoidance): a UAV due to depart is held while its first t_hor
    of flight meets the traffic (``SimConfig.hold_departures``), as the companion holds it;
    False starts each at its departure time, as the paper does.
    """
    if not (np.isfinite(sim_seconds) and sim_seconds > 0):
        raise UserError(f"sim_seconds: must be > 0, got {sim_seconds}")
    path = terrain_path if terrain_path is not None else (MANHATTAN if MANHATTAN.is_file()
                                                          else None)
    terrain = load_terrain(path)
    rng = np.random.default_rng(seed)
    if avoidance:
        routes = planned_routes(terrain, uavs, rng)
        config = SimConfig(t_max=sim_seconds, seed=seed,
                           avoidance=AvoidanceConfig(threads=threads, fallback=fallback),
                           hold_departures=hold_departures)
    else:
        routes = bench_routes(terrain, uavs, rng)
        config = SimConfig(t_max=sim_seconds, stop_on_collision=False, seed=seed)
    warm = SimConfig(t_max=2.0, stop_on_collision=False, avoidance=config.avoidance)
    simulate(routes, terrain, warm)  # compile / warm caches outside the timing
    result = simulate(routes, terrain, config, profile=avoidance)
    out = {"benchmark": "sim", "terrain": terrain.mesh.source}
    out.update(result.summary())
    out["dt"] = config.dt
    out["threads"] = threads if avoidance else 1
    if avoidance:
        out["fallback"] = list(fallback)
        out["hold_departures"] = hold_departures
    if record is not False:
        out.update(_record_overhead(routes, terrain, config, result, record, avoidance,
                                    repeats=repeats, every_s=record_every_s))
    return out


def _record_overhead(routes: Routes, terrain: Terrain, config: SimConfig, base, record,
                     profile: bool, repeats: int = 3, every_s: float = 0.0) -> dict:
    """Fly ``config`` ``repeats`` times without and with a recording, alternating, and compare
    the fastest of each (the machine may be shared: the minimum is the least disturbed).
    ``every_s``: the view's tick period (0 = every step).

    The view runs in a child process (:class:`ViewProcess`): also compared are this
    process's CPU time (the main thread plus the view's sender thread) and the main thread's
    own; the child's CPU time (Arrow building, Rerun's encoding and writing, on the other core)
    is reported per recorded run. The static scene (terrain mesh, routes) and closing the file
    are timed apart.
    """
    from companion.telemetry.rerun_view import check_record_path

    keep = check_record_path(record) if record is not True else None
    plain: list[tuple[float, float, float]] = []
    runs: list[_RecordedRun] = []
    with tempfile.TemporaryDirectory(prefix="skylane-bench-") as tmp:
        for k in range(repeats):
            plain.append(_timed(lambda: simulate(routes, terrain, config, profile=profile))[1])
            path = keep if keep is not None and k == repeats - 1 else Path(tmp) / f"{k}.rrd"
            runs.append(_recorded_flight(routes, terrain, config, profile, path, every_s))
    p, r = np.array(plain), np.array([run.times for run in runs])
    best_p, best_r = p.min(axis=0), r.min(axis=0)
    return {"record_overhead": round(float(best_r[0] / best_p[0]), 4),
            "record_overhead_median": round(float(np.median(r[:, 0] / p[:, 0])), 4),
            "record_overhead_cpu": round(float(best_r[1] / best_p[1]), 4),
            "record_overhead_main_thread": round(float(best_r[2] / best_p[2]), 4),
            "recorded_wall_s": np.round(r[:, 0], 4).tolist(),
            "unrecorded_wall_s": np.round(p[:, 0], 4).tolist(),
            "record_view_process_cpu_s": np.round([run.child_cpu_s for run in runs],
                                                  3).tolist(),
            "record_static_s": round(max(run.static_s for run in runs), 4),
            "record_close_s": round(max(run.close_s for run in runs), 4),
            "record_every_s": every_s, "record_bytes": runs[-1].size if runs else 0,
            "record_path": None if keep is None else str(keep),
            "record_same_flight": all(_same_flight(run.result, base) for run in runs)}


@dataclass(frozen=True)
class _RecordedRun:
    """One flight recorded by :func:`_recorded_flight`."""

    result: SimResult
    times: tuple[float, float, float]  # as :func:`_timed`
    static_s: float  # opening the view and writing the static scene [s]
    close_s: float  # closing the view (the file written whole) [s]
    child_cpu_s: float  # the view process's CPU time [s]
    size: int  # the recording's bytes


def _recorded_flight(routes: Routes, terrain: Terrain, config: SimConfig, profile: bool,
                     path: Path, every_s: float) -> _RecordedRun:
    """Fly ``config`` while a view process records it to ``path``, the static scene written
    before the timed flight."""
    from companion.telemetry.static import log_scene
    from companion.telemetry.view_process import ViewProcess

    t0 = time.perf_counter()
    child0 = _children_cpu()
    view = ViewProcess.open(routes.ids, record=path, every_s=every_s)
    try:
        log_scene(view, routes, terrain)
        view.flush()  # the static scene written before the timed flight
        t1 = time.perf_counter()
        result, times = _timed(lambda: simulate(routes, terrain, config, profile=profile,
                                                view=view))
        t2 = time.perf_counter()
    except BaseException:
        view.abort()
        raise
    view.close()
    child_cpu_s = _children_cpu() - child0
    return _RecordedRun(result, times, t1 - t0, time.perf_counter() - t2, child_cpu_s,
                        path.stat().st_size)


def _same_flight(result: SimResult, base: SimResult) -> bool:
    """Whether a recorded flight flew as the unrecorded one: arrivals, activations and
    losses of separation."""
    return bool((result.arrived == base.arrived).all()
                and result.avoidance.activations == base.avoidance.activations
                and len(result.uav_conflicts) == len(base.uav_conflicts))


def _children_cpu() -> float:
    """CPU time [s] of this process's finished (waited-for) child processes."""
    import resource

    use = resource.getrusage(resource.RUSAGE_CHILDREN)
    return use.ru_utime + use.ru_stime


def _timed(run):
    """(result, (wall [s] of the simulation loop, process CPU [s], main-thread CPU [s]))."""
    c0, m0 = time.process_time(), time.thread_time()
    result = run()
    return result, (result.wall_s, time.process_time() - c0, time.thread_time() - m0)


def planned_routes(terrain: Terrain, n: int, rng: np.random.Generator,
                   band: tuple[float, float] = (50.0, 60.0)) -> Routes:
    """Crossing missions at altitudes in ``band`` (2.5 m steps) with improved-mode routes.

    Starts and goals are free points at least 1 km apart; departures spread over 30 s.
    Missions whose planning fails are redrawn.
    """
    from companion.bench import sample_missions
    from companion.model import ModelParams
    from companion.planner.planner import RoutePlanner, Vehicle

    cls = load_vehicle_classes()["multirotor-delivery"]
    params = ModelParams.from_classes([cls]).array[0]
    planner = RoutePlanner(terrain, PlannerConfig(altitude_step_m=2.5))
    waypoints: list[np.ndarray] = []
    speeds: list[float] = []
    while len(waypoints) < n:
        m = n - len(waypoints)
        starts, goals, alts = sample_missions(planner, m, band, 2.0, rng, min_distance=1000.0)
        speed = rng.uniform(8.0, 12.0, m)
        vehicles = [Vehicle(float(v), 2.0, params) for v in speed]
        for res, v in zip(planner.plan_many(starts, goals, alts, vehicles), speed, strict=True):
            if not res.failed:
                waypoints.append(res.waypoints)
                speeds.append(float(v))
    width = max(len(w) for w in waypoints)
    wp = np.stack([np.vstack([w, np.repeat(w[-1:], width - len(w), axis=0)])
                   for w in waypoints])
    return Routes(
        ids=tuple(f"uav{i}" for i in range(n)),
        waypoints=np.ascontiguousarray(wp),
        n_waypoints=np.array([len(w) for w in waypoints], dtype=np.int64),
        altitude=wp[:, 0, 2].copy(),
        cruise_speed=np.array(speeds),
        radius=np.full(n, 2.0),
        departure=rng.uniform(0.0, 30.0, n),
        params=np.tile(params, (n, 1)),
    )


def bench_routes(terrain: Terrain, n: int, rng: np.random.Generator) -> Routes:
    """Straight start->goal routes across the terrain at 50-160 m, long enough to last."""
    lo, hi = terrain.mesh.bounds()
    classes = load_vehicle_classes()
    cls = classes["fixed-wing-small"]
    speed = rng.uniform(12.0, 18.0, n)
    alt = rng.uniform(50.0, 160.0, n)
    start = np.column_stack([rng.uniform(lo[0], hi[0], n), rng.uniform(lo[1], hi[1], n), alt])
    # aim through the middle so routes are km-long, then extend far beyond (no arrivals)
    centre = 0.5 * (lo + hi)
    direction = centre[:2] - start[:, :2] + rng.normal(0, 300, (n, 2))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    goal = start.copy()
    goal[:, :2] += direction * 1e5
    return straight_routes(start, goal, speed, np.full(n, 3.0), [cls] * n)

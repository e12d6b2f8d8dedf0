"""Assembling the simulator process from CLI options, and its benchmark."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from companion.errors import FieldError, UserError
from companion.vehicles import FRAME_CLASSES
from simulator.mavlink.server import ServerConfig, SimulatorServer, VehicleSpec
from simulator.traffic import Intruders

#: Spacing of default homes along the street axis [m].
HOME_SPACING_M = 15.0




def default_specs(n: int, terrain, frame: str | None = None) -> list[VehicleSpec]:
    """Homes in a row along the default city's avenue through the origin (a free corridor),
    noses along the avenue; without a generated city, along +y. ``frame`` picks the shipped
    class of that frame (default: a plane)."""
    axis = np.array([0.0, 1.0])
    if terrain is not None and terrain.mesh.source.startswith("default city"):
        from companion.terrain.citygen import CityConfig, grid_axes

        axis = np.asarray(grid_axes(CityConfig()))[1]
    heading = math.atan2(axis[0], axis[1])
    side = np.array([axis[1], -axis[0]])
    specs = []
    for i in range(n):
        row, col = divmod(i, 2)
        xy = (row - n / 4) * HOME_SPACING_M * axis + (col - 0.5) * 6.0 * side
        specs.append(VehicleSpec((float(xy[0]), float(xy[1]), 0.0), heading,
                                 FRAME_CLASSES[frame or "plane"], frame=frame))
    return specs


def mission_specs(path, frame: str | None = None, terrain=None
                  ) -> tuple[list[VehicleSpec], Intruders | None]:
    """Vehicles of a mission file flown on ``frame`` (None: each class's frame; another
    frame's class is swapped as the companion does, :func:`companion.mission.as_frame`), on
    the ground below their starts, and its uncontrolled traffic.

    A copter faces its goal. A plane or QuadPlane faces its planned departure: the operator
    points a plane along the climb its flight plan gives (``skylane plan`` prints it;
    :mod:`companion.departure`), so the simulator plans the mission as the companion will.
    """
    from companion.prepare import read_mission

    mission = read_mission(path, frame)
    headings = _launch_headings(mission, terrain)
    specs = []
    for v, sysid, heading in zip(mission.vehicles, mission.sysids, headings, strict=True):
        start = np.array(v.start, float)
        if not math.isfinite(heading):
            d = np.array(v.route[1], float) - start
            heading = math.atan2(d[0], d[1])
        specs.append(VehicleSpec((float(start[0]), float(start[1]), 0.0), heading,
                                 v.vehicle_class, v.exclusion_radius_m, v.cruise_speed_mps,
                                 sysid, frame=frame))
    return specs, Intruders.from_mission(mission.traffic)


def _launch_headings(mission, terrain) -> list[float]:
    """Each vehicle's planned launch heading [rad, compass] (NaN: copters, failed plans, or
    no terrain to plan on)."""
    from companion.planner.planner import RoutePlanner, plan_mission
    from companion.vehicles import load_vehicle_classes

    classes = load_vehicle_classes()
    nan = [math.nan] * len(mission.vehicles)
    if terrain is None or all(classes[v.vehicle_class].frame == "copter"
                              for v in mission.vehicles):
        return nan
    plans = plan_mission(RoutePlanner(terrain), mission, classes, from_the_ground=True)
    return [p.launch_heading for p in plans]


#: Vehicles one simulator serves: MAVLink system ids 1-254 (255 is the ground station's).
MAX_VEHICLES = 254


def build_server(*, vehicles=None, mission=None, host="127.0.0.1", base_port=5760, gcs=None,
                 companion=None, speedup=1.0, signing_key=None, terrain=None, no_terrain=False,
                 log_dir=None, workers: int | str = 1, prepare=None, frame=None,
                 environment=None, strict: bool = False):
    """The simulator for the CLI's options (vehicles default to 1; ``frame`` overrides every
    vehicle's firmware; ``environment`` the SITL disturbances; ``strict`` prints every
    conformance entry to stderr): a :class:`SimulatorServer`,
    or with ``workers`` > 1 (``"auto"``: see :func:`~simulator.mavlink.workers.auto_workers`) a
    :class:`~simulator.mavlink.workers.WorkerFleet` with the same ``run``/``close``.
    ``prepare(server)`` runs on each server (in its worker) before the clock starts."""
    from companion.terrain.terrain import load_terrain

    terrain_path = None if terrain is None else str(terrain)
    traffic, seed = None, 0
    if mission is not None:
        from companion.mission import load_mission

        loaded = load_mission(mission)
        if len(loaded.vehicles) > MAX_VEHICLES:  # before the terrain is loaded
            raise UserError(f"{mission}: vehicles: {len(loaded.vehicles)} vehicles, the "
                            f"simulator serves at most {MAX_VEHICLES} (one MAVLink sysid each)")
        mission_terrain = loaded.resolved_terrain(mission)
        terrain_path = terrain_path or (None if mission_terrain is None else str(mission_terrain))
        seed = loaded.seed
    world = None if no_terrain else load_terrain(terrain_path, seed=seed)
    if mission is not None:
        specs, traffic = mission_specs(mission, frame, world)
    else:
        specs = default_specs(vehicles or 1, world, frame)
    if base_port + 10 * (len(specs) - 1) > 65535:
        raise FieldError("base_port", f"{len(specs)} vehicles need ports up to "
                        f"{base_port + 10 * (len(specs) - 1)} (> 65535)")
    config = ServerConfig(host=host, base_port=base_port, gcs=gcs, companion=companion,
                          speedup=speedup, signing_key=signing_key,
                          log_dir=None if log_dir is None else Path(log_dir),
                          environment=environment, traffic=traffic, strict=strict)
    from simulator.mavlink.workers import WorkerFleet, auto_workers

    k = auto_workers(len(specs)) if workers == "auto" else int(workers)
    if k > 1:
        return WorkerFleet(specs, config, world, k, prepare)
    server = SimulatorServer(specs, config, world)
    if prepare is not None:
        prepare(server)
    return server


def airborne(server: SimulatorServer) -> None:
    """Everyone armed and climbing to 450 m, above every roof of the default city (no
    crashes): physics and telemetry at full load."""
    for p in server.pilots:
        p.armed = True
        p.params["TKOFF_ALT"].value = 450.0
        p.start_takeoff()  # TAKEOFF mode's climb (ModeTakeoff), here from the ground


def summarise_processes(stats: dict) -> dict:
    """Add ``workers`` and ``cpu_per_process`` to a one-process server's statistics (a
    :class:`WorkerFleet` reports both itself)."""
    if "cpu_per_process" not in stats:
        import os

        stats["workers"] = 1
        stats["cpu_per_process"] = [{"process": "simulator", "pid": os.getpid(),
                                     "cpu_percent": stats["cpu_percent"]}]
    return stats


def sitl_benchmark(vehicles: int, duration: float, base_port: int,
                   workers: int | str = "auto") -> dict:
    """Run N airborne vehicles in real time, each streaming its default telemetry over UDP,
    on ``workers`` processes; report whether the simulator keeps real time and what it costs
    (CPU per process)."""
    import socket

    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 16)
    try:
        server = build_server(vehicles=vehicles, base_port=base_port, no_terrain=False,
                              gcs=("127.0.0.1", sink.getsockname()[1]), workers=workers,
                              prepare=airborne)
        try:
            stats = summarise_processes(server.run(duration))
        finally:
            server.close()
    finally:
        sink.close()
    stats["benchmark"] = "sitl"
    return stats

"""Assembling the simulator process from CLI options, and its benchmark."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from companion.errors import UserError
from simulator.mavlink.server import ServerConfig, SimulatorServer, VehicleSpec
from simulator.traffic import Intruders

#: Spacing of default homes along the street axis [m].
HOME_SPACING_M = 15.0


#: The shipped vehicle class of each frame, for ``--vehicles N --frame F``.
FRAME_CLASSES = {"plane": "fixed-wing-small", "quadplane": "quadplane-small",
                 "copter": "multirotor-delivery"}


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


def mission_specs(path) -> tuple[list[VehicleSpec], str | None, Intruders | None]:
    """Vehicles of a mission file, on the ground below their starts, facing their goals;
    its terrain file and its uncontrolled traffic."""
    from companion.mission import load_mission

    mission = load_mission(path)
    specs = []
    for v, sysid in zip(mission.vehicles, mission.sysids, strict=True):
        goal = np.array(v.route[1], float)
        start = np.array(v.start, float)
        d = goal - start
        specs.append(VehicleSpec((float(start[0]), float(start[1]), 0.0),
                                 math.atan2(d[0], d[1]), v.vehicle_class,
                                 v.exclusion_radius_m, v.cruise_speed_mps, sysid))
    terrain = mission.resolved_terrain(path)
    return specs, None if terrain is None else str(terrain), Intruders.from_mission(
        mission.traffic)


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
    traffic = None
    if mission is not None:
        specs, mission_terrain, traffic = mission_specs(mission)
        terrain_path = terrain_path or mission_terrain
        if frame is not None:
            specs = [dataclasses.replace(s, frame=frame) for s in specs]
    world = None if no_terrain else load_terrain(terrain_path)
    if mission is None:
        specs = default_specs(vehicles or 1, world, frame)
    if base_port + 10 * (len(specs) - 1) > 65535:
        raise UserError(f"--base-port: {len(specs)} vehicles need ports up to "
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

"""Screenshot of the Rerun fleet view over the real Manhattan mesh (docs/rerun-manhattan.png).

Builds a recording (planned crossing routes at 50-60 m over Midtown, cooperative avoidance
on, the obstacle map and Voronoi roadmap at 55 m), opens it in a *headless* native Rerun
viewer (no display needed: ``rerun --headless``, rendering on the CPU with Mesa's lavapipe
Vulkan driver), moves the time cursor and saves the viewer's screenshot.

Needs, besides the project: Debian's ``mesa-vulkan-drivers`` (the software Vulkan adapter;
without it the viewer stops with "No graphics adapter was found")::

    apt-get install -y mesa-vulkan-drivers
    python tools/screenshot_view.py                       # -> docs/rerun-manhattan.png
    python tools/screenshot_view.py --rrd some.rrd --time 30 --out shot.png

Software rendering is slow: keep the window modest (default 1280x720); a screenshot that
takes too long to render times out in the viewer (larger sizes did at 1920x1080 here).
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
MANHATTAN = REPO.parent / "shared" / "data" / "manhattan_midtown_lod1.ply"


def build_recording(out: Path, terrain_path: Path, uavs: int, sim_seconds: float,
                    seed: int) -> float:
    """Record ``uavs`` UAVs flying ``sim_seconds`` over the terrain; returns the end time [s]."""
    from companion.avoidance.config import AvoidanceConfig
    from companion.planner.planner import RoutePlanner
    from companion.telemetry.rerun_view import FleetView
    from companion.telemetry.static import log_scene
    from companion.terrain.terrain import load_terrain
    from simulator.bench import planned_routes
    from simulator.fleet import SimConfig, simulate

    terrain = load_terrain(terrain_path)
    routes = planned_routes(terrain, uavs, np.random.default_rng(seed))
    with FleetView.open(routes.ids, record=out) as view:
        log_scene(view, routes, terrain, RoutePlanner(terrain), [(55.0, 2.0)])
        result = simulate(routes, terrain,
                          SimConfig(t_max=sim_seconds, seed=seed, avoidance=AvoidanceConfig()),
                          view=view)
    print(f"recorded {uavs} UAVs x {result.sim_s:.0f} s: {result.avoidance.activations} "
          f"activations -> {out}", flush=True)
    return result.sim_s


def screenshot(rrd: Path, png: Path, at_s: float, size: str, port: int,
               eye: tuple[float, float, float], look_at: tuple[float, float, float]) -> None:
    """Open ``rrd`` in a headless viewer, point the 3D camera from ``eye`` at ``look_at`` [m],
    set the time to ``at_s`` and save ``png``."""
    from rerun.experimental import ViewerClient

    log = tempfile.TemporaryFile()
    # its own process group: ``rerun`` may be a launcher script in front of the binary
    viewer = subprocess.Popen(["rerun", "--headless", "--window-size", size, "--port",
                               str(port), "--hide-welcome-screen"],
                              stdout=subprocess.DEVNULL, stderr=log, start_new_session=True)
    try:
        client = None
        for _ in range(100):  # wait for the gRPC server
            if viewer.poll() is not None:
                break
            try:
                client = ViewerClient.connect(f"rerun+http://127.0.0.1:{port}/proxy")
                client.get_state()
                break
            except Exception:
                client = None
                time.sleep(0.2)
        if client is None:
            log.seek(0)
            tail = log.read().decode(errors="replace").strip().splitlines()[-3:]
            sys.exit("the headless viewer did not start: " + " | ".join(tail))
        client.open(str(rrd.resolve()))
        time.sleep(5.0)  # loading a large static mesh
        layout = client.get_blueprint().blueprint  # the recording's layout, as JSON
        view = next(k for k, v in layout.items()
                    if v.get("ViewBlueprint", {}).get("class_identifier") == "3D")
        layout[f"{view}/EyeControls3D"] = {"EyeControls3D": {
            "position": list(eye), "look_target": list(look_at), "eye_up": [0.0, 0.0, 1.0]}}
        client.set_blueprint(layout, of="recording")
        time.sleep(1.0)
        client.set_time("sim_time", duration=at_s, play_state="paused")
        time.sleep(3.0)
        png.parent.mkdir(parents=True, exist_ok=True)
        client.save_screenshot(str(png.resolve()))
        print(f"wrote {png}")
    finally:
        _stop(viewer)


def _stop(proc: subprocess.Popen) -> None:
    """End the viewer we started: its whole process group (launcher and binary)."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(10)
            return
        except subprocess.TimeoutExpired:
            continue


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rrd", type=Path, default=None, help="an existing recording to shoot")
    p.add_argument("--terrain", type=Path, default=MANHATTAN)
    p.add_argument("--uavs", type=int, default=60)
    p.add_argument("--sim-seconds", type=float, default=60.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--time", type=float, default=None, help="sim time shown [s] (default: end)")
    p.add_argument("--size", default="1280x720", help="viewer size in points")
    p.add_argument("--port", type=int, default=9897)
    p.add_argument("--eye", type=_xyz, default=(-420.0, -760.0, 330.0),
                   help="camera position x,y,z [m] (default: south-west of Midtown)")
    p.add_argument("--look-at", type=_xyz, default=(80.0, 0.0, 40.0), help="x,y,z [m]")
    p.add_argument("--keep", type=Path, default=None, help="also keep the built recording")
    p.add_argument("--out", type=Path, default=REPO / "docs" / "rerun-manhattan.png")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="skylane-shot-") as tmp:
        rrd = args.rrd
        end = args.time
        if rrd is None:
            rrd = Path(tmp) / "manhattan.rrd"
            end = build_recording(rrd, args.terrain, args.uavs, args.sim_seconds, args.seed)
            end = args.time if args.time is not None else end
            if args.keep is not None:
                shutil.copyfile(rrd, args.keep)
        screenshot(rrd, args.out, end if end is not None else 0.0, args.size, args.port,
                   args.eye, args.look_at)
    return 0


def _xyz(text: str) -> tuple[float, float, float]:
    try:
        x, y, z = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected x,y,z in metres, got {text!r}") from None
    return x, y, z


if __name__ == "__main__":
    raise SystemExit(main())

"""Fly example missions on every frame with ``skylane sitl --strict --json``, one at a time, and
print one JSON table: mission, frame, arrived/total, conformance entries (and their kinds),
terrain collisions, losses of separation, wall time.

    python tools/conformance_matrix.py missions/head-on.yaml missions/crossing.yaml \\
        --terrain manhattan-midtown-8=../shared/data/manhattan_midtown_lod1.ply

Each row is also printed to stderr as soon as its run ends (a long matrix shows progress and a
killed one keeps what it had). Runs are sequential: a sitl run is two processes already.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

FRAMES = ("plane", "quadplane", "copter")


def run_one(mission: Path, frame: str, terrain: str | None, timeout_s: float,
            keep: Path | None = None) -> dict:
    """One ``skylane sitl`` run; its row of the table (its logs kept in ``keep`` if given)."""
    row = {"mission": mission.stem, "frame": frame}
    if keep is not None:
        keep.mkdir(parents=True, exist_ok=True)
        row["logs"] = tempfile.mkdtemp(prefix=f"{mission.stem}-{frame}-", dir=keep)
    with tempfile.TemporaryDirectory(prefix="skylane-conformance-") as scratch:
        logs = row.get("logs", scratch)
        cmd = [sys.executable, "-m", "companion.cli", "sitl", str(mission), "--frame", frame,
               "--strict", "--json", "--quiet", "--log-dir", logs]
        if terrain:
            cmd += ["--terrain", terrain]
        t0 = time.monotonic()
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
        except subprocess.TimeoutExpired:
            return {**row, "error": f"timed out after {timeout_s} s"}
        row["wall_s"] = round(time.monotonic() - t0, 1)
        try:
            r = json.loads(proc.stdout.strip().splitlines()[-1])
        except (ValueError, IndexError):
            return {**row, "exit": proc.returncode, "error": proc.stderr.strip()[-300:]}
    c = r["conformance"]
    return {**row, "exit": proc.returncode, "arrived": f"{r['arrived']}/{r['uavs']}",
            "conformance": c["entries"], "kinds": c["by_kind"],
            "collisions": r["terrain_collisions"], "los": r["losses_of_separation"],
            "wall_s": row["wall_s"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("missions", type=Path, nargs="*",
                    default=sorted(Path("missions").glob("*.yaml")))
    ap.add_argument("--frames", default=",".join(FRAMES), help="comma-separated")
    ap.add_argument("--terrain", action="append", default=[], metavar="MISSION=PATH",
                    help="the terrain for the mission of that file stem")
    ap.add_argument("--timeout", type=float, default=1800.0, help="per run [s]")
    ap.add_argument("--keep-logs", type=Path, default=None, metavar="DIR",
                    help="keep each run's tlogs and conformance.jsonl under DIR")
    args = ap.parse_args(argv)
    terrains = dict(t.split("=", 1) for t in args.terrain)
    rows = []
    for mission in args.missions:
        for frame in args.frames.split(","):
            row = run_one(mission, frame, terrains.get(mission.stem), args.timeout,
                          args.keep_logs)
            if "Address already in use" in row.get("error", ""):  # another run took the port
                row = run_one(mission, frame, terrains.get(mission.stem), args.timeout,
                              args.keep_logs)
            print(json.dumps(row), file=sys.stderr, flush=True)
            rows.append(row)
    print(json.dumps(rows, indent=1))
    clean = all(r.get("conformance") == 0 and r.get("collisions") == 0 and r.get("los") == 0
                and r["arrived"].split("/")[0] == r["arrived"].split("/")[1]
                for r in rows if "error" not in r)
    return 0 if clean and not any("error" in r for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())

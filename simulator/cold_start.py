"""``skylane bench cold-start``: the first run on a fresh machine, measured.

Runs ``skylane sitl MISSION --json`` in a fresh interpreter with an empty numba cache (a new
temporary ``NUMBA_CACHE_DIR``, so every kernel compiles from scratch) while a second process
burns one core the whole time, and reports the companion's real-time figures (``ready_s``,
``max_heartbeat_gap_s``, ``max_setpoint_gap_s``, autonomy cycle p50/p99, deadline misses,
kernels first used in flight) next to the ground truth (arrivals, terrain collisions, losses
of separation). A companion that compiled in flight, or whose link loop stalled past the
vehicles' failsafe, shows up here on the vehicle clock and in the wall-clock gaps.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path

from companion.errors import UserError

#: A pure-Python busy loop: one core's worth of CPU, no memory, no I/O.
BURN = "while True:\n    pass\n"


@contextmanager
def burning_core(enabled: bool = True):
    """A child process spinning on one core for the duration of the block."""
    if not enabled:
        yield None
        return
    proc = subprocess.Popen([sys.executable, "-c", BURN])
    try:
        yield proc
    finally:
        proc.kill()
        proc.wait()


def cold_start_benchmark(mission: str | os.PathLike, terrain: str | os.PathLike | None = None,
                         burn: bool = True, timeout_s: float = 3600.0) -> dict:
    """Fly ``mission`` with ``skylane sitl`` from an empty numba cache (and one core busy
    when ``burn``); returns the sitl summary (no events) plus ``cold_cache`` and
    ``core_burned``."""
    with tempfile.TemporaryDirectory(prefix="skylane-numba-") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        cmd = [sys.executable, "-m", "companion.cli", "sitl", str(mission), "--json",
               "--quiet"]
        if terrain is not None:
            cmd += ["--terrain", str(terrain)]
        with burning_core(burn):
            try:
                proc = subprocess.run(cmd, env=env, capture_output=True, text=True,
                                      timeout=timeout_s)
            except subprocess.TimeoutExpired:
                raise UserError(f"cold-start: {mission} did not finish in {timeout_s} s") \
                    from None
    try:
        result = json.loads(proc.stdout.strip().splitlines()[-1])
    except (ValueError, IndexError):
        tail = proc.stderr.strip().splitlines()[-1:] or ["no output"]
        raise UserError(f"cold-start: skylane sitl {mission} failed: {tail[0]}") from None
    keep = ("uavs", "arrived", "terrain_collisions", "losses_of_separation", "ready_s",
            "max_heartbeat_gap_s", "max_setpoint_gap_s", "autonomy_cycle_ms_p50",
            "autonomy_cycle_ms_p99", "autonomy_cycles", "deadline_misses",
            "kernels_first_used_in_flight", "activations", "resolution_failures",
            "links_lost", "vehicles_lost", "wall_s", "sitl_wall_s", "companion_cpu_s",
            "simulator_cpu_s")
    out = {"mission": Path(mission).name, "cold_cache": True, "core_burned": burn,
           "exit_code": proc.returncode}
    out.update({k: result.get(k) for k in keep})
    return out


__all__ = ["burning_core", "cold_start_benchmark"]

"""``skylane bench prediction``: the companion's prediction error at t_hor against the
simulator's truth (ArduPilot-like L1/TECS and position controller, `AP_L1_Control`, `AP_TECS`,
`AC_PosControl`, through SITL's wind/turbulence/mismatch, `SIM_Aircraft.cpp`), per frame,
with the class model and with identification (`companion.identification`)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

from simulator.prediction_bench import prediction_benchmark


def test_bench_prediction_json_and_identification_does_not_worsen_p95():
    """A small run of the CLI: the last line is JSON with per-frame mean/p95/max errors for
    plane, QuadPlane and copter, all finite; with identification the p95 error is no worse
    than the class model's in any frame; the same seed gives the same numbers in-process."""
    cmd = [sys.executable, "-m", "companion.cli", "bench", "prediction", "--vehicles", "1",
           "--seconds", "90", "--seed", "3", "--json"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=os.environ)
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["t_hor_s"] == 20.0 and r["seed"] == 3
    assert set(r["frames"]) == {"plane", "quadplane", "copter"}
    for f, v in r["frames"].items():
        assert v["samples"] > 5, f
        for key in ("class_model", "identified"):
            for stat in ("mean_m", "p95_m", "max_m"):
                assert math.isfinite(v[key][stat]), (f, key, stat)
        assert v["identified"]["p95_m"] <= v["class_model"]["p95_m"], f
    again = prediction_benchmark(vehicles=1, seconds=90.0, seed=3)
    assert json.loads(json.dumps(again))["frames"] == r["frames"]


def test_bench_prediction_bad_frame_exits_2():
    """An unknown frame is bad user input: exit code 2 naming --frames."""
    out = subprocess.run([sys.executable, "-m", "companion.cli", "bench", "prediction",
                          "--frames", "blimp"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "--frames" in out.stderr

"""Seeded MAVLink fuzzer for the simulator's vehicle endpoints (issue 10, hardening): the command
line, and the names the tests and ``tools/fuzz_sequences.py`` use. The fuzzer itself is the
package ``tools/fuzz/`` (its docstring describes the categories, phases and runners).

Usage::

    python tools/fuzz_mavlink.py --frames 1000000 --seed 1     # long run: 90 s on 2 cores
    python tools/fuzz_mavlink.py --frames 50000 --in-process
    python tools/fuzz_mavlink.py --frames 200000 --signing-key key.txt

Progress goes to stderr; the last line of stdout is a JSON summary (frames sent, per-category
frame counts, crashes, hangs, state_changes, max probe latency, ...). Exit status 1 when
anything failed.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the package tools/fuzz/
from fuzz.cli import main
from fuzz.endpoints import run_endpoints
from fuzz.gcs import Client, read_param, set_mode, snapshot, upload_mission
from fuzz.in_process import (
    FINGERPRINT,
    _advance,
    _finite_problems,
    fingerprint,
    run_in_process,
    scenario,
)
from fuzz.messages import MESSAGES, MODES, TARGETED, build, extremify, nonfinite, plausible
from fuzz.sockets import Abort, FuzzSocket
from fuzz.stream import HOSTILE, INVALID, SIGNED_INVALID, SILENT, WEIGHTS, Stream, draw_category
from fuzz.wire import GCS_COMPID, GCS_SYSID, Encoder, now_signing, parser

from companion.mavlink.geo import DEFAULT_LAT, DEFAULT_LON

__all__ = ["DEFAULT_LAT", "DEFAULT_LON", "FINGERPRINT", "GCS_COMPID", "GCS_SYSID", "HOSTILE",
           "INVALID", "MESSAGES", "MODES", "SIGNED_INVALID", "SILENT", "TARGETED", "WEIGHTS",
           "Abort", "Client", "Encoder", "FuzzSocket", "Stream", "_advance", "_finite_problems",
           "build", "draw_category", "extremify", "fingerprint", "main", "nonfinite",
           "now_signing", "parser", "plausible", "read_param", "run_endpoints", "run_in_process",
           "scenario", "set_mode", "snapshot", "upload_mission"]

if __name__ == "__main__":
    sys.exit(main())

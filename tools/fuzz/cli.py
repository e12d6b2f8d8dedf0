"""The fuzzer's command line (``python tools/fuzz_mavlink.py --help``)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from . import __doc__ as overview
from .endpoints import run_endpoints
from .in_process import run_in_process


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=overview.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=50_000, help="frames to send (default 50000)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--vehicles", type=int, default=None,
                    help="vehicles (default 2 on endpoints, 3 in-process)")
    ap.add_argument("--in-process", action="store_true",
                    help="fuzz a server object with full state checks instead of a process")
    ap.add_argument("--speedup", type=float, default=4.0)
    ap.add_argument("--no-udp", action="store_true", help="no UDP GCS link to fuzz")
    ap.add_argument("--signing-key", type=Path, default=None,
                    help="key file (as the simulator's --signing-key): fuzz with signing on")
    ap.add_argument("--hang-timeout", type=float, default=5.0, help="seconds (default 5)")
    args = ap.parse_args(argv)
    key = None
    if args.signing_key is not None:
        from companion.mavlink.signing import read_signing_key

        key = read_signing_key(args.signing_key)

    def progress(text: str) -> None:
        print(f"fuzz_mavlink: {text}", file=sys.stderr, flush=True)

    if args.in_process:
        s = run_in_process(args.frames, args.seed, args.vehicles or 3, key, progress=progress)
    else:
        s = run_endpoints(args.frames, args.seed, args.vehicles or 2, args.speedup,
                          not args.no_udp, key, args.hang_timeout, progress=progress)
    print(json.dumps(s, default=str))
    return 0 if s["ok"] else 1


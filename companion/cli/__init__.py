"""The ``skylane`` command line: parse -> config -> call a library function -> print.

Every subcommand is a thin shell. User errors (:class:`~companion.errors.UserError`, bad flags)
print one line on stderr and exit 2. Commands from other packages (the simulator) join through
the ``skylane.commands`` entry-point group, so ``companion`` never imports ``simulator``.

Here: the parser, :func:`main` and the field → flag mapping. The commands, by group:
:mod:`.terrain` (``terrain``, ``bench collision``), :mod:`.plan` (``mission``, ``plan``,
``bench planner``), :mod:`.fly` (``companion``), :mod:`.demo`; what they share (flags, argparse
types, :func:`emit`) is in :mod:`.common` and re-exported here for the simulator's commands.
Each handler imports its library code when it runs, so ``skylane --help`` starts fast.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from importlib.metadata import entry_points

from companion.cli.common import (
    Parser,
    add_json_flag,
    add_progress_flags,
    add_terrain_flag,
    arg,
    emit,
    positive_int,
)
from companion.cli.demo import add_demo_command
from companion.cli.fly import add_companion_command, check_tlog_path
from companion.cli.plan import add_mission_commands, add_plan_commands
from companion.cli.terrain import add_collision_bench, add_terrain_commands
from companion.errors import UserError, flag_message
from companion.resources import resolve_mission_path

__all__ = ["EXIT_USER_ERROR", "FIELD_FLAGS", "add_json_flag", "add_progress_flags",
           "add_terrain_flag", "arg", "build_parser", "check_tlog_path", "emit", "main",
           "positive_int"]

EXIT_USER_ERROR = 2

#: The one place configuration fields meet flags of other names: a command that hands a flag's
#: value to a configuration reports that configuration's :class:`~companion.errors.FieldError`
#: as the flag (``skylane bench sim --threads 1000`` → ``--threads: ...``). Any other plain
#: field is its own flag (``min_separation`` → ``--min-separation``); a dotted configuration
#: path not listed here is set by no flag and printed as it is (``avoidance.horizon_s: ...``).
FIELD_FLAGS = {
    "avoidance.fallback": "fallback",  # skylane bench sim
    "avoidance.threads": "threads",  # skylane bench sim
    "city.seed": "seed",  # the default city's --seed
    "sim.dt": "dt",  # skylane sim
    "sim.t_max": "t_max",  # skylane sim
}


def build_parser() -> argparse.ArgumentParser:
    """The full ``skylane`` parser, including entry-point commands."""
    parser = Parser(prog="skylane", description="Autonomous navigation for UAV fleets in cities.")
    parser.add_argument("--version", action="version", version=f"skylane {_version()}")
    root = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    # the order commands are added in is the order --help lists them
    add_terrain_commands(root)
    add_mission_commands(root)
    bench = root.add_parser("bench", help="benchmarks (JSON on the last line with --json)")
    bench_sub = bench.add_subparsers(dest="bench_command", required=True, parser_class=Parser)
    add_collision_bench(bench_sub)
    add_plan_commands(root, bench_sub)
    add_companion_command(root)
    add_demo_command(root)
    # plug-ins get the command groups: {"root": top-level subparsers, "bench": bench subparsers}
    groups = {"root": root, "bench": bench_sub}
    for ep in entry_points(group="skylane.commands"):
        ep.load()(groups)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``skylane``; returns the process exit code."""
    try:
        args = build_parser().parse_args(argv)
        if getattr(args, "mission", None) is not None:
            # the one place a mission argument may name a packaged example (``crossing``)
            args.mission = resolve_mission_path(args.mission)
        handler: Callable[[argparse.Namespace], int | None] = args.handler
        return int(handler(args) or 0)
    except UserError as exc:
        print(f"skylane: error: {flag_message(exc, FIELD_FLAGS)}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print("skylane: interrupted", file=sys.stderr)
        return 130


def _version() -> str:
    """The installed distribution's version (``importlib.metadata``)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("skylane")
    except PackageNotFoundError:  # pragma: no cover - imported from a bare checkout
        return "unknown"

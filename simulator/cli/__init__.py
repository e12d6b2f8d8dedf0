"""The simulator's ``skylane`` subcommands, registered via the ``skylane.commands`` entry point.

Thin shells over the simulator, by group: :mod:`.sim` (``sim``, ``view``), :mod:`.campaign`
(``montecarlo``, ``report``), :mod:`.sitl` (``simulator``, ``sitl``) and :mod:`.bench` (``bench
sim``, ``prediction``, ``sitl``, ``cold-start``). Each handler imports its library code when it
runs, so ``skylane --help`` starts fast.
"""

from __future__ import annotations

from simulator.cli.bench import add_bench_commands
from simulator.cli.campaign import add_campaign_commands
from simulator.cli.sim import add_sim_commands
from simulator.cli.sitl import add_sitl_commands


def register(groups: dict) -> None:
    """Add the simulator's commands to the root command group and its benchmarks to ``bench``."""
    # the order commands are added in is the order --help lists them
    add_sim_commands(groups["root"])
    add_campaign_commands(groups["root"])
    add_sitl_commands(groups["root"])
    add_bench_commands(groups["bench"])

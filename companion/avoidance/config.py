"""Avoidance settings and the manoeuvre table."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from companion import checks

MANOEUVRE_KINDS = ("vertical", "horizontal", "speed")
#: At most this many avoidance threads [-].
MAX_THREADS = 64


@dataclass(frozen=True)
class AvoidanceConfig:
    """Collision avoidance settings.

    Attributes
    ----------
    enabled : bool
    cycle_s : float
        Time between prediction/detection cycles [s].
    horizon_s : float
        Prediction horizon t_hor [s]: two successive manoeuvres (``segments`` = 2) fit in it.
    dt_s : float
        Prediction sample step [s]: conflicts are checked between samples this far apart
        (the terrain on the swept chord, widened by the arc's sagitta: see
        :func:`companion.avoidance.conflicts.chord_margin`).
    control_dt_s : float
        Step the predicted controllers and model run at [s], a divisor of ``dt_s``: the
        vehicles' own guidance period (0.1 s, the in-process simulation's step), so the
        prediction flies the closed loop the vehicle flies. The route follower is a
        sampled-data loop: run at 0.25 s it flies turns and climbs metres off the 0.1 s loop
        (measured: up to 6.6 m within t_hor), and a manoeuvre found clear of the terrain at
        0.25 s was flown into it.
    manoeuvres : tuple of str
        Allowed kinds: "vertical" (temporary reference-altitude increments, climb before
        descend), "horizontal" (lateral offsets of the route, right before left), "speed".
        The paper's Monte Carlo uses vertical only.
    climb_m, lateral_m, speed_mps : float
        Manoeuvre increments [m], [m], [m/s].
    separation_margin_m : float
        Extra predicted distance required beyond the sum of the exclusion radii [m] (covers
        prediction error from disturbances).
    segments : int
        Manoeuvres per sequence (search-tree depth); each holds for horizon / segments.
    mode : "decoupled" or "reorder"
        Decoupled: the paper's fixed priority order. Reorder: when the decoupled pass fails,
        try other priority orders within the cluster (bounded by ``max_orders``).
    max_orders : int
        Orders tried per activation in reorder mode (including the original).
    fallback : tuple of str
        Manoeuvre kinds added for a cluster that ``manoeuvres`` (and reordering) leave with
        a vehicle without a conflict-free sequence: the cluster is resolved once more with
        the wider table (its rows after the configured ones) and that outcome kept when it
        leaves fewer failures. Empty (default): none, as the paper.
    threads : int
        Threads the fleet-wide prediction and terrain checks run on (1: the caller's alone);
        their rows are split between them, the outcome is the same. Resolution stays on
        the caller's thread: it is mostly Python, and a second thread only waits for the
        GIL (measured: no gain).
    """

    enabled: bool = True
    cycle_s: float = 1.0
    horizon_s: float = 20.0
    dt_s: float = 0.2
    control_dt_s: float = 0.1
    manoeuvres: tuple[str, ...] = ("vertical",)
    climb_m: float = 15.0
    lateral_m: float = 20.0
    speed_mps: float = 3.0
    separation_margin_m: float = 1.0
    segments: int = 2
    mode: Literal["decoupled", "reorder"] = "reorder"
    max_orders: int = 24
    fallback: tuple[str, ...] = ()
    threads: int = 1

    def __post_init__(self) -> None:
        for name in ("cycle_s", "horizon_s", "dt_s", "control_dt_s", "climb_m", "lateral_m",
                     "speed_mps"):
            checks.positive(f"avoidance.{name}", getattr(self, name))
        checks.non_negative("avoidance.separation_margin_m", self.separation_margin_m)
        checks.check(self.dt_s <= self.horizon_s, "avoidance.dt_s",
                     f"must not exceed horizon_s ({self.horizon_s:g} s), got {self.dt_s:g}")
        checks.check(abs(self.dt_s / self.control_dt_s - self.substeps) <= 1e-6 * self.substeps,
                     "avoidance.control_dt_s", f"must divide dt_s ({self.dt_s:g} s) into whole "
                                               f"steps, got {self.control_dt_s:g}")
        checks.some_of("avoidance.manoeuvres", self.manoeuvres, MANOEUVRE_KINDS)
        checks.some_of("avoidance.fallback", self.fallback, MANOEUVRE_KINDS, empty=True)
        checks.one_of("avoidance.mode", self.mode, ("decoupled", "reorder"))
        checks.integer("avoidance.segments", self.segments, 1, 4)
        checks.integer("avoidance.max_orders", self.max_orders, 1)
        checks.integer("avoidance.threads", self.threads, 1, MAX_THREADS)

        object.__setattr__(self, "_table", self._action_table())  # derived, not a field

    @property
    def steps(self) -> int:
        """Prediction steps to the horizon."""
        return round(self.horizon_s / self.dt_s)

    @property
    def substeps(self) -> int:
        """Controller steps per prediction sample (``dt_s`` / ``control_dt_s``, at least 1)."""
        return max(1, round(self.dt_s / self.control_dt_s))

    def actions(self) -> np.ndarray:
        """(A, 3) manoeuvre table: altitude offset [m], lateral offset [m], speed change [m/s]
        (read-only: built once per configuration).

        Row 0 is "keep the route". Order is the tie-break order of equal-cost sequences:
        climb before descend (descending is likelier to meet terrain, paper 3.1.2).
        """
        return self._table

    def widened(self) -> AvoidanceConfig:
        """This configuration with its ``fallback`` kinds allowed too, and none further: its
        table is this one's, then the fallback's rows, so an action index means the same in
        both (the table an autonomy applies choices with: :meth:`applied_actions`)."""
        extra = tuple(k for k in self.fallback if k not in self.manoeuvres)
        wide = replace(self, manoeuvres=(*self.manoeuvres, *extra), fallback=())
        object.__setattr__(wide, "_table", self._action_table(extra, base=self._table))
        return wide

    def applied_actions(self) -> np.ndarray:
        """The table that action indices of a resolution refer to: :meth:`actions`, with
        the fallback's rows after them when there is a fallback."""
        return self.widened().actions() if self.fallback else self.actions()

    def _action_table(self, kinds: tuple[str, ...] | None = None,
                      base: np.ndarray | None = None) -> np.ndarray:
        """Rows of ``kinds`` (default: the manoeuvres, after "keep the route"), appended
        to ``base``."""
        kinds = self.manoeuvres if kinds is None else kinds
        rows = [(0.0, 0.0, 0.0)] if base is None else [tuple(r) for r in base]
        if "vertical" in kinds:
            rows += [(self.climb_m, 0.0, 0.0), (-self.climb_m, 0.0, 0.0)]
        if "horizontal" in kinds:
            rows += [(0.0, self.lateral_m, 0.0), (0.0, -self.lateral_m, 0.0)]
        if "speed" in kinds:
            rows += [(0.0, 0.0, -self.speed_mps), (0.0, 0.0, self.speed_mps)]
        table = np.array(rows)
        table.flags.writeable = False
        return table

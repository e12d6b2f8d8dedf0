"""The one pipeline from a mission file to routes: read it (on a frame), load and check its
terrain, plan, and turn the plans into :class:`~companion.routes.Routes`.

``skylane plan``, ``sim``, ``companion`` and ``sitl`` all go through it, so a mission means
the same thing to each of them.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from companion.mission import Mission, as_frame, check_against_terrain, load_mission
from companion.planner.planner import PlannerConfig, PlanResult, RoutePlanner, plan_mission
from companion.routes import Routes, routes_from_mission
from companion.terrain.terrain import Terrain, load_terrain
from companion.vehicles import VehicleClass, load_vehicle_classes


@dataclass(frozen=True)
class Prepared:
    """A mission read (on its frame) with its terrain loaded and its starts and goals checked
    against it: ready to plan."""

    source: str  # the mission file as given (error messages name it)
    mission: Mission
    classes: dict[str, VehicleClass]
    terrain: Terrain

    def plan(self, config: PlannerConfig | None = None, *, from_the_ground: bool = False
             ) -> tuple[RoutePlanner, list[PlanResult]]:
        """Plan every vehicle (mission order); ``from_the_ground``: with the take-off each
        frame flies over a real autopilot (:func:`companion.planner.planner.plan_mission`)."""
        planner = RoutePlanner(self.terrain, config or PlannerConfig())
        return planner, plan_mission(planner, self.mission, self.classes,
                                     from_the_ground=from_the_ground)

    def routes(self, plans: list[PlanResult] | None = None) -> Routes:
        """The routes to fly: the planned ones (failed plans left out), or without ``plans``
        the mission's own."""
        return routes_from_mission(self.mission, self.classes, plans)


def read_mission(path: str | os.PathLike, frame: str | None = None,
                 classes: dict[str, VehicleClass] | None = None) -> Mission:
    """The mission file at ``path``, flown on ``frame`` (None: each vehicle's class's own;
    :func:`companion.mission.as_frame`). Raises UserError for a bad file."""
    known = load_vehicle_classes() if classes is None else classes
    return as_frame(load_mission(path, known), frame, str(path), known)


def prepare_mission(path: str | os.PathLike, terrain: str | os.PathLike | None = None, *,
                    frame: str | None = None, mission: Mission | None = None,
                    classes: dict[str, VehicleClass] | None = None) -> Prepared:
    """Read the mission at ``path`` (or take ``mission``, read from it already), load its
    terrain (``terrain`` overrides the file's; neither: the default city of its seed) and
    check its starts and goals against it.

    Raises
    ------
    UserError
        Bad mission file, unreadable terrain, or a start/goal inside or too close to a
        building.
    """
    known = load_vehicle_classes() if classes is None else classes
    m = read_mission(path, frame, known) if mission is None else mission
    where = Path(terrain) if terrain is not None else m.resolved_terrain(path)
    world = load_terrain(where, seed=m.seed)
    check_against_terrain(m, world, str(path))
    return Prepared(str(path), m, known, world)


__all__ = ["Prepared", "prepare_mission", "read_mission"]

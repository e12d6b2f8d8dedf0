"""The static scene of a fleet view (terrain, planner maps, routes), for any process that
has a view object (:class:`companion.telemetry.rerun_view.FleetView` or one with its methods).
No viewer import here."""

from __future__ import annotations

from collections.abc import Iterable

from companion.routes import Routes
from companion.telemetry import scene
from companion.terrain.terrain import Terrain


def log_scene(view, routes: Routes, terrain: Terrain | None = None, planner=None,
              maps: Iterable[tuple[float, float]] = ()) -> None:
    """Static scene: terrain mesh, each route, and the planner's obstacle map and roadmap at
    each (altitude [m], exclusion radius [m]) of ``maps`` (from ``planner``'s cache)."""
    if terrain is not None:
        view.log_terrain(terrain.mesh.vertices, terrain.mesh.faces)
    if planner is not None:
        done = set()
        for altitude, radius in maps:
            key = planner.map_key(float(altitude), float(radius))
            if key in done:
                continue
            done.add(key)
            omap, roadmap = planner.maps(float(altitude), float(radius))
            view.log_planner_map(key[0], scene.polygon_rings(omap.obstacles),
                                 scene.roadmap_segments(roadmap.vertices, roadmap.edges),
                                 footprints=scene.polygon_rings(omap.footprints))
    if len(routes):
        view.log_routes(routes.waypoints, routes.n_waypoints)


__all__ = ["log_scene"]

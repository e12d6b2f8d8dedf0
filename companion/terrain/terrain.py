"""The terrain a mission flies over: cleaned mesh + collision engine, from any supported source."""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from companion.terrain.clean import WELD_TOLERANCE_M, CleaningReport, clean_mesh
from companion.terrain.collision import TerrainCollider
from companion.terrain.mesh import Mesh

#: Inputs that are building footprints (extruded on load) rather than meshes.
OSM_SUFFIXES = (".pbf", ".osm", ".osm.gz", ".osm.bz2", ".geojson", ".json")


@dataclass(frozen=True)
class Terrain:
    """A cleaned city mesh with its BVH collider.

    Attributes
    ----------
    mesh : Mesh
        Cleaned mesh (unique vertices, no degenerate/duplicate faces).
    raw_vertices, raw_faces : int
        Sizes before cleaning.
    cleaning : CleaningReport
        What cleaning found and fixed.
    collider : TerrainCollider
        Exact moving-sphere and clearance queries.
    """

    mesh: Mesh
    raw_vertices: int
    raw_faces: int
    cleaning: CleaningReport
    collider: TerrainCollider

    @classmethod
    def from_mesh(cls, raw: Mesh, weld_tolerance: float = WELD_TOLERANCE_M) -> Terrain:
        """Clean ``raw`` and build its collider."""
        mesh, report = clean_mesh(raw, weld_tolerance)
        return cls(mesh, len(raw.vertices), len(raw.faces), report, TerrainCollider.from_mesh(mesh))

    @cached_property
    def slab_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(triangles (F, 3, 3), zmin (F,), zmax (F,), vertical (F,) bool), computed once.

        What slab clipping for obstacle maps needs per altitude; building it per map cost a
        tenth of a second on Manhattan.
        """
        tri = self.mesh.triangles
        normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        vertical = np.abs(normal[:, 2]) <= 1e-9 * np.linalg.norm(normal, axis=1)
        return tri, tri[:, :, 2].min(axis=1), tri[:, :, 2].max(axis=1), vertical

    def info(self) -> dict:
        """Summary for ``skylane terrain info`` (JSON-serialisable)."""
        frame = self.mesh.frame
        return {
            "source": self.mesh.source,
            "vertices": len(self.mesh.vertices),
            "faces": len(self.mesh.faces),
            "raw_vertices": self.raw_vertices,
            "raw_faces": self.raw_faces,
            "groups": self.collider.n_groups,
            "bvh_nodes": self.collider.bvh.n_nodes,
            "bvh_group_nodes": self.collider.bvh.group_nodes,
            "bounds": np.round(self.mesh.bounds(), 4).tolist(),
            "cleaning": self.cleaning.as_dict(),
            "frame": {"proj": frame.proj, "lon0": _num(frame.lon0), "lat0": _num(frame.lat0)},
        }


def load_terrain(
    path: str | os.PathLike | None = None,
    *,
    seed: int = 0,
    weld_tolerance: float = WELD_TOLERANCE_M,
) -> Terrain:
    """Load, clean and index a terrain.

    Parameters
    ----------
    path : path-like or None
        A mesh file (PLY, OBJ, STL, GLB, ...), OSM buildings (``.osm.pbf``, ``.osm``) or
        GeoJSON footprints; None for the embedded default city.
    seed : int
        Seed of the default city (ignored when ``path`` is given).
    weld_tolerance : float
        Vertex welding tolerance [m].
    """
    return Terrain.from_mesh(load_raw_mesh(path, seed=seed), weld_tolerance)


def load_raw_mesh(path: str | os.PathLike | None = None, *, seed: int = 0) -> Mesh:
    """The uncleaned mesh behind :func:`load_terrain`."""
    if path is None:
        from companion.terrain.citygen import CityConfig, generate_city

        return generate_city(CityConfig(seed=seed)).mesh
    if Path(path).name.lower().endswith(OSM_SUFFIXES):
        from companion.terrain.osm import import_buildings

        return import_buildings(path).mesh
    from companion.terrain.io import load_mesh

    return load_mesh(path)


def _num(x: float) -> float | None:
    return None if np.isnan(x) else float(x)

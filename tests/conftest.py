"""Shared fixtures: the real Manhattan data (read from ../shared/data) and the default city."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# helpers shared by several test modules: their asserts explain failures as the tests' do
pytest.register_assert_rewrite("tests.fixtures")

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"
MANHATTAN_PLY = SHARED_DATA / "manhattan_midtown_lod1.ply"


def shared_file(name: str) -> Path:
    """Path of a shared data file; skip (or fail in CI, where it must exist) when absent."""
    path = SHARED_DATA / name
    if not path.is_file():
        if os.environ.get("SKYLANE_REQUIRE_SHARED") == "1":
            pytest.fail(f"shared data missing: {path}")
        pytest.skip(f"shared data not available: {path}")
    return path


@pytest.fixture(scope="session")
def manhattan():
    """The real Midtown Manhattan terrain, cleaned and indexed (session-wide, built once)."""
    from companion.terrain.terrain import load_terrain

    return load_terrain(shared_file(MANHATTAN_PLY.name))


@pytest.fixture(scope="session")
def default_city():
    """The embedded default city (seed 0), cleaned and indexed."""
    from companion.terrain.terrain import load_terrain

    return load_terrain(None, seed=0)


def boxes_terrain(boxes):
    """Terrain from axis-aligned boxes (xmin, ymin, xmax, ymax, top[, bottom = 0])."""
    import trimesh

    from companion.terrain.mesh import make_mesh
    from companion.terrain.terrain import Terrain

    parts = []
    for x0, y0, x1, y1, top, *bottom in boxes:
        z0 = bottom[0] if bottom else 0.0
        b = trimesh.creation.box(extents=(x1 - x0, y1 - y0, top - z0))
        b.apply_translation(((x0 + x1) / 2, (y0 + y1) / 2, (top + z0) / 2))
        parts.append(b)
    m = trimesh.util.concatenate(parts)
    return Terrain.from_mesh(make_mesh(m.vertices, m.faces, source="boxes"))

"""Tests for the embedded procedural default city (companion.terrain.citygen)."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest
import shapely
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from companion.errors import UserError
from companion.terrain.citygen import CityConfig, GeneratedCity, generate_city, grid_axes
from companion.terrain.clean import CleaningReport, clean_mesh

NO_DEFECTS = dict(
    duplicate_vertices=0, near_vertices=0, repeated_corner_faces=0, collinear_faces=0,
    duplicate_faces=0,
)  # fmt: skip


@pytest.fixture(scope="module")
def city() -> GeneratedCity:
    return generate_city()


def _report_counts(city: GeneratedCity) -> dict[str, int]:
    report = clean_mesh(city.mesh)[1].as_dict()
    report.pop("weld_tolerance_m")
    return report


def _prism_volumes(city: GeneratedCity) -> np.ndarray:
    """(P,) prism volumes [m^3] from the footprint description (shoelace area x height)."""
    x, y = city.footprints[..., 0], city.footprints[..., 1]
    area = 0.5 * (x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y).sum(axis=1)
    return area * (city.z_range[:, 1] - city.z_range[:, 0])


def _to_grid(city: GeneratedCity, xy: np.ndarray) -> np.ndarray:
    return xy @ grid_axes(city.config).T


def test_default_city_size_and_source(city: GeneratedCity) -> None:
    cfg = city.config
    assert city.mesh.source == "default city (seed=0)"
    assert 300 <= city.buildings <= 1500
    assert 10_000 <= len(city.mesh.faces) <= 40_000
    assert len(city.heights) == city.buildings
    assert city.prism_building.max() == city.buildings - 1
    lo, hi = city.mesh.bounds()
    assert lo[2] >= 0.0  # ground plane, even for the near-coincident copies
    assert np.all(np.abs(lo[:2]) <= [cfg.extent_x / 2, cfg.extent_y / 2])
    assert np.all(np.abs(hi[:2]) <= [cfg.extent_x / 2, cfg.extent_y / 2])
    assert np.all(city.z_range[city.z_range[:, 0] == 0, 0] == 0)
    assert set(city.injected) == {f.name for f in dataclasses.fields(CleaningReport)} - {
        "weld_tolerance_m"
    }


def test_generation_is_fast() -> None:
    generate_city()
    t0 = time.perf_counter()
    generate_city()
    assert time.perf_counter() - t0 < 1.0


def test_same_seed_is_byte_identical_other_seed_differs(city: GeneratedCity) -> None:
    again = generate_city(CityConfig(seed=0))
    assert again.mesh.vertices.tobytes() == city.mesh.vertices.tobytes()
    assert again.mesh.faces.tobytes() == city.mesh.faces.tobytes()
    assert again.injected == city.injected
    other = generate_city(CityConfig(seed=1))
    assert other.mesh.source == "default city (seed=1)"
    assert not np.array_equal(other.mesh.vertices, city.mesh.vertices)  # False on shape too


def test_base_mesh_is_clean_and_defects_only_add(city: GeneratedCity) -> None:
    base = generate_city(CityConfig(**NO_DEFECTS))
    assert all(n == 0 for n in _report_counts(base).values())
    assert base.injected == dict.fromkeys(city.injected, 0)
    # no two vertices even within 2 mm, so welding can never merge distinct corners
    assert len(cKDTree(base.mesh.vertices).query_pairs(2e-3)) == 0
    # the defect stream is separate: geometry is the same with or without defects
    n = len(base.mesh.vertices)
    assert np.array_equal(city.mesh.vertices[:n], base.mesh.vertices)
    assert np.array_equal(city.footprints, base.footprints)


def test_report_equals_injected_default(city: GeneratedCity) -> None:
    assert all(n > 0 for n in city.injected.values())
    assert _report_counts(city) == city.injected


@settings(max_examples=8, deadline=None)
@given(
    seed=st.integers(0, 2**32),
    counts=st.tuples(*[st.integers(0, 25) for _ in range(5)]),
)
def test_report_equals_injected_any_seed(seed: int, counts: tuple[int, ...]) -> None:
    city = generate_city(CityConfig(seed=seed, **dict(zip(NO_DEFECTS, counts, strict=True))))
    assert _report_counts(city) == city.injected


def test_cleaned_mesh_is_watertight_with_prism_volume(city: GeneratedCity) -> None:
    cleaned, _ = clean_mesh(city.mesh)
    tm = trimesh.Trimesh(cleaned.vertices, cleaned.faces, process=False)
    assert tm.is_watertight
    assert tm.is_winding_consistent
    # an inverted prism would subtract its volume twice, so equality also checks outward normals
    assert tm.volume > 0
    assert tm.volume == pytest.approx(_prism_volumes(city).sum(), rel=1e-6)
    assert np.all(_prism_volumes(city) > 0)


def _corridor_points(city: GeneratedCity, spacing: float, width: float, axis: int) -> np.ndarray:
    """(N, 2) xy points on and near (0.25 m inside the edge) every corridor in the extent."""
    cfg = city.config
    r = np.hypot(cfg.extent_x, cfg.extent_y) / 2
    along = np.arange(-r, r, 5.0)
    lines = np.arange(-np.ceil(r / spacing), np.ceil(r / spacing) + 1) * spacing
    offsets = np.array([0.0, width / 2 - 0.25, -(width / 2 - 0.25)])
    across = (lines[:, None] + offsets).ravel()
    grid = np.zeros((len(across), len(along), 2))
    grid[..., axis] = across[:, None]
    grid[..., 1 - axis] = along
    xy = grid.reshape(-1, 2) @ grid_axes(cfg)
    return xy[(np.abs(xy) <= [cfg.extent_x / 2, cfg.extent_y / 2]).all(axis=1)]


def test_street_and_avenue_corridors_are_free(city: GeneratedCity) -> None:
    cfg = city.config
    pts = np.vstack([
        _corridor_points(city, cfg.avenue_spacing, cfg.avenue_width, axis=0),
        _corridor_points(city, cfg.street_spacing, cfg.street_width, axis=1),
    ])  # fmt: skip
    assert len(pts) > 1000
    # 1. against the prism description, at 5 m altitude
    fp = city.footprints[city.z_range[:, 0] <= 5.0]
    edge = np.roll(fp, -1, axis=1) - fp
    rel = pts[:, None, None, :] - fp[None]
    inside = (edge[None, ..., 0] * rel[..., 1] - edge[None, ..., 1] * rel[..., 0] >= 0).all(-1)
    assert not inside.any()
    # 2. against the mesh itself: no roof or floor triangle covers a corridor point
    cleaned, _ = clean_mesh(city.mesh)
    tri = cleaned.triangles
    flat = np.ptp(tri[:, :, 2], axis=1) < 1e-2
    polys = shapely.polygons(tri[flat][:, [0, 1, 2, 0], :2])
    hits = shapely.STRtree(polys).query(shapely.points(pts), predicate="intersects")
    assert hits.size == 0


def test_height_distribution(city: GeneratedCity) -> None:
    h = city.heights
    assert 15.0 <= np.median(h) <= 45.0
    assert h.max() <= 400.0
    assert h.min() >= 4.0
    assert (h > 200.0).any()
    assert np.percentile(h, 90) < 120.0  # towers stay rare, the city is mostly mid-rise
    assert city.mesh.vertices[:, 2].max() <= 400.0 + 1e-3


def test_setback_tiers_stack_inside_each_other(city: GeneratedCity) -> None:
    tiers = np.bincount(city.prism_building)
    assert set(tiers) == {1, 2, 3}
    upper = np.flatnonzero(np.diff(city.prism_building) == 0) + 1  # tier above prism upper-1
    assert np.array_equal(city.z_range[upper, 0], city.z_range[upper - 1, 1])
    top = _to_grid(city, city.footprints[upper])
    below = _to_grid(city, city.footprints[upper - 1])
    inset = city.config.setback_inset
    assert np.allclose(top[:, 0] - below[:, 0], [inset, inset])  # corner 0 moves inwards
    assert np.allclose(top[:, 2] - below[:, 2], [-inset, -inset])


@pytest.mark.parametrize(
    "cfg",
    [
        CityConfig(),
        CityConfig(seed=3, grid_rotation_deg=0.0, avenue_spacing=200.0, avenue_width=20.0,
                   street_spacing=60.0, street_width=12.0),
        CityConfig(seed=5, grid_rotation_deg=-45.0, extent_x=900.0, extent_y=1600.0),
    ],
)  # fmt: skip
def test_grid_has_configured_spacing_and_rotation(cfg: CityConfig) -> None:
    city = generate_city(cfg)
    ab = _to_grid(city, city.footprints)  # (P, 4, 2)
    # footprint edges are parallel to the rotated grid axes
    edge = np.roll(ab, -1, axis=1) - ab
    assert np.allclose(np.min(np.abs(edge), axis=2), 0.0, atol=1e-9)
    for axis, period, width, first_gap in [
        (0, cfg.avenue_spacing, cfg.avenue_width, cfg.lot_gap / 2),
        (1, cfg.street_spacing, cfg.street_width, 0.0),
    ]:
        coord = ab[..., axis]
        # nothing in the corridor band around a centreline (multiples of the period)
        phase = np.mod(coord, period)
        assert phase.min() >= width / 2 - 1e-6
        assert phase.max() <= period - width / 2 + 1e-6
        # lots cluster into blocks (interval sweep: a gap wider than width/2 starts a new one)
        lo, hi = coord.min(axis=1), coord.max(axis=1)
        order = np.argsort(lo)
        new_block = lo[order][1:] > np.maximum.accumulate(hi[order])[:-1] + width / 2
        label = np.empty(len(lo), dtype=np.int64)
        label[order] = np.concatenate([[0], np.cumsum(new_block)])
        starts = np.full(label.max() + 1, np.inf)
        np.minimum.at(starts, label, lo)
        starts = starts[1:-1]  # the outer blocks are cut by the extent
        assert len(starts) >= 3
        # ... whose near edges sit exactly on the configured period, block after block
        k = (starts - width / 2 - first_gap) / period
        assert np.allclose(k, np.round(k), atol=1e-6)
        assert np.array_equal(np.diff(np.round(k)), np.ones(len(k) - 1))


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("seed", -1), ("seed", 1.5), ("seed", "0"), ("seed", True),
        ("extent_x", -10.0), ("extent_y", float("nan")), ("avenue_spacing", 0.0),
        ("street_width", -5.0), ("street_width", 75.0), ("avenue_width", 270.0),
        ("lot_gap", 0.1), ("lot_max_width", 10.0), ("lot_min_width", 3.0),
        ("vacant_fraction", 1.0), ("tower_prob", 1.5), ("height_median", -1.0),
        ("height_sigma", -0.1), ("max_height", 2.0), ("tower_min_height", 500.0),
        ("setback_inset", 0.0), ("grid_rotation_deg", float("inf")),
        ("duplicate_faces", -1), ("near_vertices", 2.5), ("collinear_faces", None),
    ],
)  # fmt: skip
def test_bad_config_names_the_field(field: str, value: object) -> None:
    with pytest.raises(UserError, match=field):
        CityConfig(**{field: value})


def test_impossible_cities_raise_user_error() -> None:
    with pytest.raises(UserError, match="extent_x"):
        generate_city(CityConfig(extent_x=20.0, extent_y=20.0))
    with pytest.raises(UserError, match="duplicate_vertices"):
        generate_city(CityConfig(extent_x=300.0, extent_y=200.0, duplicate_faces=500))
    with pytest.raises(UserError, match="config"):
        generate_city({"seed": 0})  # type: ignore[arg-type]

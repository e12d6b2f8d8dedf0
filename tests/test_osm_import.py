"""Building importer: extrusion geometry, OSM/GeoJSON reading, height rules, input errors."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import osmium
import pyproj
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from osmium.osm.mutable import Node, Way
from shapely.geometry import LineString, Polygon, box

from companion.errors import UserError
from companion.terrain.clean import clean_mesh
from companion.terrain.extrude import extrude_polygons
from companion.terrain.io import load_mesh
from companion.terrain.osm import ImportResult, import_buildings, parse_length

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
PBF = DATA / "manhattan_midtown_osm_20250125.osm.pbf"
GEOJSON = DATA / "manhattan_midtown_buildings.geojson"
PLY = DATA / "manhattan_midtown_lod1.ply"
# a frame for crafted files, so footprints can be written in metres and checked exactly
FRAME = "+proj=tmerc +lat_0=40.7475 +lon_0=-73.9885 +k=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m"


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Divergence-theorem volume [m^3]; positive only if triangles face outwards."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


# ---------------------------------------------------------------- extrude_polygons


def test_extrude_box_is_closed_outward_prism() -> None:
    v, f = extrude_polygons([box(0, 0, 10, 20)], 0.0, 30.0)
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert signed_volume(v, f) == pytest.approx(6000.0, rel=1e-12)
    assert len(v) == 8 and len(f) == 12  # corners stored once, 4 walls x 2 + roof 2 + floor 2


def test_extrude_hole_and_repeated_points() -> None:
    ring = [(0, 0), (0, 0), (20, 0), (20, 20), (20, 20), (0, 20), (0, 0)]
    hole = [(5, 5), (5, 15), (15, 15), (15, 5)]
    v, f = extrude_polygons([Polygon(ring, [hole])], [2.0], [12.0])
    assert trimesh.Trimesh(v, f, process=False).is_watertight
    assert signed_volume(v, f) == pytest.approx((400 - 100) * 10.0, rel=1e-12)
    assert len(np.unique(v, axis=0)) == len(v) == 16  # no duplicated corner inside the prism


def test_extrude_skips_degenerate_and_repairs_invalid() -> None:
    bow_tie = Polygon([(0, 0), (1, 1), (1, 0), (0, 1)])  # self-intersecting: two triangles
    flat = Polygon([(0, 0), (1, 0), (2, 0)])
    v, f = extrude_polygons([Polygon(), flat, bow_tie, LineString([(0, 0), (1, 1)])], 0, 2)
    assert signed_volume(v, f) == pytest.approx(0.5 * 2, rel=1e-12)
    v, f = extrude_polygons([flat], 0, 1)
    assert v.shape == (0, 3) and f.shape == (0, 3)
    with pytest.raises(ValueError, match="z_top"):
        extrude_polygons([box(0, 0, 1, 1)], 5.0, 5.0)


@st.composite
def footprints(draw: st.DrawFn) -> Polygon:
    """A rectangle (optionally with a rectangular hole) or a regular n-gon, in metres."""
    cx = draw(st.floats(-5000, 5000))
    cy = draw(st.floats(-5000, 5000))
    if draw(st.booleans()):
        w, h = draw(st.floats(1, 300)), draw(st.floats(1, 300))
        outer = box(cx, cy, cx + w, cy + h)
        if not draw(st.booleans()):
            return outer
        f = draw(st.floats(0.1, 0.8))
        return Polygon(outer.exterior.coords, [box(cx + w * 0.1, cy + h * 0.1, cx + w * f,
                                                   cy + h * f).exterior.coords])
    n = draw(st.integers(3, 24))
    r = draw(st.floats(1, 200))
    phase = draw(st.floats(0, 2 * math.pi))
    ang = phase + np.arange(n) * 2 * math.pi / n
    if draw(st.booleans()):
        ang = ang[::-1]  # clockwise input must come out outward-facing too
    return Polygon(np.column_stack([cx + r * np.cos(ang), cy + r * np.sin(ang)]))


@settings(max_examples=150, deadline=None)
@given(
    polys=st.lists(footprints(), min_size=1, max_size=4),
    z0=st.floats(-50, 200),
    dz=st.lists(st.floats(0.1, 500), min_size=4, max_size=4),
)
def test_extrude_property_watertight_and_exact_volume(
    polys: list[Polygon], z0: float, dz: list[float]
) -> None:
    tops = z0 + np.array(dz[: len(polys)])
    v, f = extrude_polygons(polys, z0, tops)
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    expected = sum(p.area * d for p, d in zip(polys, dz, strict=False))
    assert signed_volume(v, f) == pytest.approx(expected, rel=1e-6)


# ---------------------------------------------------------------- height parsing


@pytest.mark.parametrize(
    ("raw", "metres"),
    [
        ("35", 35.0), ("35 m", 35.0), ("35.5m", 35.5), (" 7.25 metres ", 7.25),
        ("120'", 120 * 0.3048), ("120 ft", 120 * 0.3048), ("120 feet", 120 * 0.3048),
        ("12'6\"", 12.5 * 0.3048), ("12;15", 12.0), ("12,5", 12.5), (42, 42.0), (3.5, 3.5),
        ("garbage", None), ("", None), ("m", None), ("12 storeys", None), (None, None),
        (float("nan"), None), (True, None),
    ],
)
def test_parse_length(raw: object, metres: float | None) -> None:
    got = parse_length(raw)
    assert got == (None if metres is None else pytest.approx(metres, rel=1e-12))


# ---------------------------------------------------------------- crafted GeoJSON


def write_geojson(path: Path, features: list[tuple[Polygon, dict]], frame: bool = True) -> Path:
    """Write footprints given in local metres as a WGS84 GeoJSON FeatureCollection."""
    inv = pyproj.Transformer.from_crs(FRAME, "EPSG:4326", always_xy=True)

    def lonlat(coords: object) -> list[list[float]]:
        x, y = np.asarray(coords).T
        return np.column_stack(inv.transform(x, y)).tolist()

    doc: dict = {"type": "FeatureCollection", "features": []}
    if frame:
        doc["local_frame"] = {"proj4": FRAME, "lon0": -73.9885, "lat0": 40.7475}
    for poly, props in features:
        rings = [lonlat(poly.exterior.coords)] + [lonlat(r.coords) for r in poly.interiors]
        geometry = {"type": "Polygon", "coordinates": rings}
        doc["features"].append({"type": "Feature", "geometry": geometry, "properties": props})
    path.write_text(json.dumps(doc))
    return path


def mesh_volume(result: ImportResult) -> float:
    return signed_volume(result.mesh.vertices, result.mesh.faces)


def test_geojson_box_volume_exact(tmp_path: Path) -> None:
    p = write_geojson(tmp_path / "box.geojson", [(box(0, 0, 10, 20), {"height_m": 30})])
    res = import_buildings(p)
    assert (res.volumes, res.outlines, res.parts) == (1, 1, 0)
    assert mesh_volume(res) == pytest.approx(6000.0, rel=1e-6)
    assert res.mesh.frame.proj == FRAME and res.mesh.frame.lon0 == -73.9885


def test_geojson_hole_reduces_volume(tmp_path: Path) -> None:
    holed = Polygon(box(0, 0, 20, 20).exterior.coords, [box(5, 5, 15, 15).exterior.coords])
    res = import_buildings(write_geojson(tmp_path / "hole.geojson", [(holed, {"height": "10"})]))
    assert mesh_volume(res) == pytest.approx((400 - 100) * 10.0, rel=1e-6)


def test_geojson_outline_replaced_by_parts(tmp_path: Path) -> None:
    feats = [
        (box(0, 0, 20, 20), {"building": "yes", "height": "50"}),
        (box(0, 0, 10, 20), {"building:part": "yes", "height": "30"}),
        (box(10, 0, 20, 20), {"building:part": "yes", "min_height": "10", "height": "40 m"}),
        (box(100, 0, 110, 10), {"building": "yes", "building:levels": "4"}),  # no parts
    ]
    res = import_buildings(write_geojson(tmp_path / "parts.geojson", feats))
    assert (res.outlines, res.parts, res.replaced, res.volumes) == (2, 2, 1, 3)
    assert mesh_volume(res) == pytest.approx(200 * 30 + 200 * 30 + 100 * 12, rel=1e-6)
    v = res.mesh.vertices
    right_part = (v[:, 0] > 15) & (v[:, 0] < 50)
    assert v[right_part, 2].min() == pytest.approx(10.0)  # the floating part keeps its floor
    assert v[:, 2].max() == pytest.approx(40.0)  # the 50 m outline itself is gone


def test_geojson_height_fallbacks(tmp_path: Path) -> None:
    feats = [
        (box(0, 0, 10, 10), {}),  # no building key in a user's file: still a building
        (box(20, 0, 30, 10), {"height": "tall"}),  # garbage, counted, default 10 m
        (box(40, 0, 50, 10), {"height": "98.4251968 ft"}),  # 30 m
        (box(60, 0, 70, 10), {"building": "yes"}),  # outline without height ...
        (box(60, 0, 65, 10), {"building:part": "yes", "height": 25}),  # ... gets its parts' max
        (box(80, 0, 90, 10), {"location": "underground", "height": "5"}),
        (box(90, 0, 95, 10), {"building": "no", "height": "5"}),
        (box(100, 0, 110, 10), {"min_height": "-3", "height": "6"}),  # floor clamped to 0
    ]
    res = import_buildings(write_geojson(tmp_path / "user.geojson", feats, frame=False))
    assert res.bad_tags == 1 and res.skipped == 2 and res.replaced == 1
    assert res.height_sources == {"default": 2, "height": 3, "parts_max": 1}
    assert mesh_volume(res) == pytest.approx(100 * (10 + 10 + 30 + 6) + 50 * 25, rel=1e-4)
    # no local_frame: the origin is the centre of the data, rounded to 1e-6 deg
    lon_c = 0.5 * sum(pyproj.Transformer.from_crs(FRAME, "EPSG:4326", always_xy=True).transform(
        [0, 110], [0, 10])[0])
    assert res.mesh.frame.lon0 == pytest.approx(lon_c, abs=1e-6)


# ---------------------------------------------------------------- OSM files and errors


def write_osm(path: Path, building: bool) -> Path:
    """A 4-node square (about 84 x 111 m) as a closed way, tagged as a building or a road."""
    writer = osmium.SimpleWriter(str(path))
    corners = [(-73.9890, 40.7470), (-73.9880, 40.7470), (-73.9880, 40.7480), (-73.9890, 40.7480)]
    for i, lonlat in enumerate(corners, 1):
        writer.add_node(Node(id=i, location=lonlat, tags={}))
    tags = {"building": "yes", "height": "20"} if building else {"highway": "residential"}
    writer.add_way(Way(id=1, nodes=[1, 2, 3, 4, 1], tags=tags))
    writer.close()
    return path


@pytest.mark.parametrize("suffix", [".osm.pbf", ".osm"])
def test_osm_building_imported(tmp_path: Path, suffix: str) -> None:
    res = import_buildings(write_osm(tmp_path / f"one{suffix}", building=True))
    assert res.volumes == 1 and res.height_sources == {"height": 1}
    assert res.mesh.frame.lon0 == pytest.approx(-73.9885, abs=1e-9)
    assert res.mesh.frame.lat0 == pytest.approx(40.7475, abs=1e-9)
    lo, hi = res.mesh.bounds()
    assert signed_volume(res.mesh.vertices, res.mesh.faces) == pytest.approx(
        (hi[0] - lo[0]) * (hi[1] - lo[1]) * 20.0, rel=1e-4)


def test_osm_without_buildings(tmp_path: Path) -> None:
    p = write_osm(tmp_path / "roads.osm.pbf", building=False)
    with pytest.raises(UserError, match="no buildings"):
        import_buildings(p)


@pytest.mark.parametrize(
    ("name", "content", "message"),
    [
        ("garbage.osm.pbf", b"\x00\x01 this is not a protobuf blob" * 50, "not a readable OSM"),
        ("broken.osm", b"<osm version='0.6'><node id='1' lat='1' lon='1'/>", "not a readable"),
        ("text.geojson", b"{not json", "not valid JSON"),
        ("latin1.geojson", b"{\"a\": \"\xe9\"}", "UTF-8"),
        ("list.json", b"[1, 2, 3]", "not a GeoJSON FeatureCollection"),
        ("nofeat.geojson", b'{"type": "FeatureCollection"}', "'features'"),
        ("points.geojson", b'{"type": "FeatureCollection", "features": [{"type": "Feature",'
         b' "geometry": {"type": "Point", "coordinates": [0, 0]}, "properties": {}}]}',
         "no buildings"),
        ("bad.geojson", b'{"type": "FeatureCollection", "features": [{"type": "Feature",'
         b' "geometry": {"type": "Polygon", "coordinates": [[1, 2]]}, "properties": {}}]}',
         "malformed Polygon"),
        ("metres.geojson", b'{"type": "FeatureCollection", "features": [{"type": "Feature",'
         b' "geometry": {"type": "Polygon", "coordinates": [[[0, 0], [500, 0], [500, 500],'
         b' [0, 0]]]}, "properties": {}}]}', "not WGS84"),
        ("city.shp", b"whatever", "unsupported file type"),
    ],
)
def test_bad_input_is_one_line_user_error(
    tmp_path: Path, name: str, content: bytes, message: str
) -> None:
    p = tmp_path / name
    p.write_bytes(content)
    with pytest.raises(UserError, match=message) as err:
        import_buildings(p)
    assert name in str(err.value) and "\n" not in str(err.value)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="no such file"):
        import_buildings(tmp_path / "nowhere.osm.pbf")


# ---------------------------------------------------------------- real Manhattan data


@pytest.fixture(scope="module")
def reference_bounds() -> np.ndarray:
    if not PLY.is_file():
        pytest.skip(f"Manhattan reference mesh not found at {PLY}")
    return load_mesh(PLY).bounds()


@pytest.mark.manhattan
@pytest.mark.parametrize("source", [PBF, GEOJSON], ids=["pbf", "geojson"])
def test_manhattan_import_matches_reference(source: Path, reference_bounds: np.ndarray) -> None:
    if not source.is_file():
        pytest.skip(f"Manhattan data not found at {source}")
    res = import_buildings(source)
    mesh = res.mesh
    assert res.volumes >= 12_000
    assert res.replaced == 548  # outlines with parts, as in the reference's in_lod1_mesh
    assert mesh.vertices[:, 2].max() == pytest.approx(443.2, abs=0.01)
    assert mesh.frame.lon0 == pytest.approx(-73.9885, abs=1e-6)
    assert mesh.frame.lat0 == pytest.approx(40.7475, abs=1e-6)
    np.testing.assert_allclose(mesh.bounds(), reference_bounds, atol=3.0)
    volume = signed_volume(mesh.vertices, mesh.faces)
    assert volume > 0 and volume == pytest.approx(2.18e8, rel=0.05)
    cleaned, report = clean_mesh(mesh)
    assert len(cleaned.faces) > 300_000 and report.duplicate_vertices > 0


def test_absurd_heights_are_bad_tags_not_towers(tmp_path: Path) -> None:
    """A height of 1e308 m (or 50 km of levels) is a bad tag: counted, and the building
    falls back to the default height, never a tower that overflows the planner's sums."""
    feats = [
        (box(0, 0, 10, 10), {"building": "yes", "height": 1e308}),
        (box(20, 0, 30, 10), {"building": "yes", "height": "2000 m"}),
        (box(40, 0, 50, 10), {"building": "yes", "building:levels": 20000}),
        (box(60, 0, 70, 10), {"building": "yes", "height": 828}),  # the tallest tower stands
    ]
    res = import_buildings(write_geojson(tmp_path / "absurd.geojson", feats, frame=False))
    assert res.bad_tags == 3
    assert res.mesh.vertices[:, 2].max() == pytest.approx(828.0)
    assert res.height_sources == {"default": 3, "height": 1}

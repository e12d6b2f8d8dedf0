"""Building importer: OpenStreetMap (.osm.pbf, .osm) or GeoJSON footprints to an LoD1 mesh.

Volumes follow the OSM "Simple 3D Buildings" convention, the rule the shared Manhattan mesh
was made with: an outline (``building=*``) that contains ``building:part`` areas is replaced by
its parts, each extruded from ``min_height`` to ``height``; every other outline is extruded from
0 to ``height``. Heights come from the ``height`` tag, else the tallest part inside the outline,
else ``building:levels`` x 3 m, else 10 m. Underground features are left out.

Coordinates are projected to a local Transverse Mercator frame centred on the data, so x/y are
east/north metres with negligible distortion over a city.
"""

from __future__ import annotations

import math
import re
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import osmium
import pyproj
import shapely
from osmium.filter import EntityFilter, KeyFilter

from companion.errors import UserError
from companion.terrain.extrude import extrude_polygons, polygon_pieces
from companion.terrain.geojson import read_geojson
from companion.terrain.mesh import Frame, Mesh, make_mesh

#: Storey height used to turn ``building:levels`` / ``building:min_level`` into metres [m].
LEVEL_HEIGHT_M = 3.0
#: Height assumed for a building with no height information at all [m].
DEFAULT_HEIGHT_M = 10.0
#: Thickness given to a volume whose roof is not above its floor (bad tags) [m].
MIN_THICKNESS_M = 0.5

_OSM_SUFFIXES = (".osm.pbf", ".pbf", ".osm", ".osm.gz", ".osm.bz2")
_GEOJSON_SUFFIXES = (".geojson", ".json")
_TMERC = "+proj=tmerc +lat_0={lat0!r} +lon_0={lon0!r} +k=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m"
_FEET_M = 0.3048
_LENGTH_RE = re.compile(
    r"(?P<num>[+-]?(?:\d+(?:\.\d*)?|\.\d+))\s*"
    r"(?P<unit>m|metres?|meters?|ft|feet|foot|'|)",
    re.IGNORECASE,
)
_FEET_INCHES_RE = re.compile(r"(?P<ft>\d+(?:\.\d*)?)\s*'\s*(?P<inch>\d+(?:\.\d*)?)\s*(?:\"|'')")


@dataclass(frozen=True)
class ImportResult:
    """What :func:`import_buildings` produced.

    Attributes
    ----------
    mesh : Mesh
        Closed prisms (not welded, not cleaned) in the local frame, ``mesh.frame`` filled in.
    volumes : int
        Prisms extruded (a multipolygon feature gives one prism per polygon).
    outlines : int
        Building outlines read (above-ground ``building=*`` features).
    parts : int
        Building parts read (above-ground ``building:part=*`` features).
    replaced : int
        Outlines not extruded because they contain parts (the parts stand in for them).
    skipped : int
        Features read but not extruded: underground, unassemblable or zero-area geometry,
        non-polygonal GeoJSON features, ``building=no``.
    bad_tags : int
        Height/min_height/levels values that could not be parsed (a fallback was used).
    height_sources : dict of str to int
        How the roof height of each outline and part was found: ``height`` (tag), ``height_m``
        (precomputed GeoJSON property), ``parts_max``, ``levels``, ``default``, with a
        ``+fixed`` suffix where the roof had to be lifted above the floor.
    """

    mesh: Mesh
    volumes: int
    outlines: int
    parts: int
    replaced: int
    skipped: int
    bad_tags: int = 0
    height_sources: dict[str, int] = field(default_factory=dict)


def import_buildings(path: str | Path) -> ImportResult:
    """Import building footprints and extrude them into an LoD1 city mesh.

    Parameters
    ----------
    path : path-like
        ``.osm.pbf``/``.pbf``/``.osm`` (optionally ``.gz``/``.bz2``) OpenStreetMap data, or a
        ``.geojson``/``.json`` FeatureCollection in WGS84 lon/lat with either ``height_m`` /
        ``min_height_m`` properties or OSM-style ``height``, ``min_height``,
        ``building:levels``, ``building:part`` properties.

    Returns
    -------
    ImportResult
        The mesh in a Transverse Mercator frame centred on the OSM header box (else on the
        data), or on the GeoJSON's ``local_frame``, plus counts of what was read.

    Raises
    ------
    UserError
        Missing file, unsupported extension, unreadable/corrupt file, invalid GeoJSON, or no
        buildings in the file.
    """
    p = Path(path)
    if not p.is_file():
        raise UserError(f"{p}: " + ("not a file" if p.exists() else "no such file"))
    name = p.name.lower()
    if name.endswith(_GEOJSON_SUFFIXES):
        data = read_geojson(p)
        records = list(zip(data.geometries, data.properties, strict=True))
        proj, lon0, lat0 = data.proj, data.lon0, data.lat0
        unusable, default_kind, box = data.unusable, "building", None
    elif name.endswith(_OSM_SUFFIXES):
        records, unusable, box = _read_osm(p)
        proj, default_kind = None, None
    else:
        raise UserError(f"{p}: unsupported file type (expected one of "
                        f"{', '.join(_OSM_SUFFIXES + _GEOJSON_SUFFIXES)})")
    if not records:
        what = "polygon features" if default_kind else "building or building:part areas"
        raise UserError(f"{p}: no buildings found (no {what})")
    if proj is None:
        if box is None:
            box = shapely.total_bounds([g for g, _ in records])
        lon0, lat0 = _centre(box)
        proj = _TMERC.format(lat0=lat0, lon0=lon0)
    try:
        to_local = pyproj.Transformer.from_crs("EPSG:4326", proj, always_xy=True)
    except pyproj.exceptions.CRSError as exc:
        raise UserError(f"{p}: local_frame is not a valid PROJ string ({_short(exc)})") from None
    return _extrude_records(p, records, to_local, Frame(proj, lon0, lat0), unusable,
                            default_kind)


def parse_length(value: Any) -> float | None:
    """Parse an OSM length value (``height``, ``min_height``) into metres.

    Accepts numbers, ``"35"``, ``"35 m"``, ``"35.5m"``, ``"120'"``, ``"120 ft"``, ``"12'6\\""``
    and lists such as ``"12;15"`` (the first value counts). A single comma is read as a
    decimal comma (``"12,5"``).

    Parameters
    ----------
    value : str, int, float or None
        Raw tag or property value.

    Returns
    -------
    float or None
        Length [m], or None if absent, unparseable or not finite.
    """
    if value is None or isinstance(value, bool):
        return None
    if isinstance(value, int | float):
        return float(value) if math.isfinite(value) else None
    if not isinstance(value, str):
        return None
    text = value.split(";", 1)[0].strip()
    if text.count(",") == 1 and "." not in text:
        text = text.replace(",", ".")
    if match := _FEET_INCHES_RE.fullmatch(text):
        return (float(match["ft"]) + float(match["inch"]) / 12.0) * _FEET_M
    if match := _LENGTH_RE.fullmatch(text):
        number = float(match["num"])
        return number * _FEET_M if match["unit"].lower() in ("ft", "feet", "foot", "'") else number
    return None


def _read_osm(p: Path) -> tuple[list[tuple[Any, dict[str, str]]], int, np.ndarray | None]:
    """Assemble building and building:part areas (closed ways and multipolygon relations).

    Returns the (lon/lat geometry, tags) records, the number of areas whose geometry could not
    be built, and the header bounding box (minx, miny, maxx, maxy) if the file has one.
    """
    keys = ("building", "building:part")
    wkb = osmium.geom.WKBFactory()
    blobs: list[str] = []
    tags: list[dict[str, str]] = []
    broken = 0
    try:
        processor = osmium.FileProcessor(str(p))
        header_box = processor.header.box()
        areas = (
            processor.with_areas(KeyFilter(*keys))
            .with_filter(EntityFilter(osmium.osm.AREA))
            .with_filter(KeyFilter(*keys))
        )
        for area in areas:
            try:
                blobs.append(wkb.create_multipolygon(area))
            except RuntimeError:  # missing node locations (cut at the extract edge), bad rings
                broken += 1
                continue
            tags.append(dict(area.tags))
    except Exception as exc:  # libosmium reports corrupt input as RuntimeError (sometimes others)
        raise UserError(f"{p}: not a readable OSM file ({_short(exc)})") from None
    # one vectorised WKB decode is much faster than building shapely objects per area
    records = list(zip(shapely.from_wkb(blobs), tags, strict=True)) if blobs else []
    box = None
    if header_box.valid():
        bl, tr = header_box.bottom_left, header_box.top_right
        box = np.array([bl.lon, bl.lat, tr.lon, tr.lat])
    return records, broken, box


def _centre(bounds: np.ndarray) -> tuple[float, float]:
    """Centre (lon, lat) of a bounding box, rounded to 1e-6 deg (about 0.1 m).

    OSM stores coordinates as 1e-7 deg integers, so a box edge of -74.014 reads back as
    -74.0139999; rounding gives the clean origin a person would write (-73.9885, 40.7475).
    """
    lon = round(0.5 * (float(bounds[0]) + float(bounds[2])), 6)
    lat = round(0.5 * (float(bounds[1]) + float(bounds[3])), 6)
    return lon + 0.0, lat + 0.0  # + 0.0 turns a rounded -0.0 into 0.0


@dataclass
class _Volume:
    """One outline or part on its way to being extruded (local metres)."""

    kind: str  # "building" or "part"
    geom: Any
    bottom: float
    top: float | None  # None until the parts_max / levels / default fallbacks are applied
    levels_top: float | None
    source: str
    replaced: bool = False  # an outline that contains parts, which stand in for it


def _extrude_records(
    p: Path,
    records: list[tuple[Any, Mapping[str, Any]]],
    to_local: pyproj.Transformer,
    frame: Frame,
    skipped: int,
    default_kind: str | None,
) -> ImportResult:
    """Project, classify, apply the Simple-3D-Buildings rule and extrude."""

    def project(xy: np.ndarray) -> np.ndarray:
        return np.column_stack(to_local.transform(xy[:, 0], xy[:, 1]))

    local = shapely.transform(np.asarray([g for g, _ in records], dtype=object), project)
    bad = Counter()
    volumes: list[_Volume] = []
    for geom, (_, props) in zip(local, records, strict=True):
        vol = _volume(props, geom, default_kind, bad)
        if vol is None:
            skipped += 1
        else:
            volumes.append(vol)

    outlines = [v for v in volumes if v.kind == "building"]
    parts = [v for v in volumes if v.kind == "part"]
    has_parts = _apply_parts(outlines, parts)
    polys, z0, z1, unusable = _prisms(v for v in volumes if not v.replaced)
    skipped += unusable
    if not polys:
        raise UserError(f"{p}: no buildings found ({skipped} features had no usable footprint)")
    vertices, faces = extrude_polygons(polys, np.array(z0), np.array(z1))
    return ImportResult(
        mesh=make_mesh(vertices, faces, frame=frame, source=str(p)),
        volumes=len(polys),
        outlines=len(outlines),
        parts=len(parts),
        replaced=int(has_parts.sum()),
        skipped=skipped,
        bad_tags=sum(bad.values()),
        height_sources=dict(Counter(v.source for v in volumes)),
    )


def _apply_parts(outlines: list[_Volume], parts: list[_Volume]) -> np.ndarray:
    """Finish every height; an outline that contains parts is marked replaced by them, and
    without a height of its own takes the tallest part's. Returns which outlines had parts."""
    for v in parts:
        _finish_height(v, None)
    has_parts = np.zeros(len(outlines), dtype=bool)
    parts_max = np.full(len(outlines), -np.inf)
    if outlines and parts:
        # a part belongs to every outline its representative point lies in
        tree = shapely.STRtree([v.geom for v in outlines])
        points = shapely.point_on_surface([v.geom for v in parts])
        part_idx, outline_idx = tree.query(points, predicate="within")
        has_parts[outline_idx] = True
        part_tops = np.array([v.top for v in parts])
        np.maximum.at(parts_max, outline_idx, part_tops[part_idx])
    for v, pmax, hp in zip(outlines, parts_max, has_parts, strict=True):
        _finish_height(v, pmax if np.isfinite(pmax) else None)
        v.replaced = bool(hp)
    return has_parts


def _prisms(volumes) -> tuple[list, list[float], list[float], int]:
    """The polygons to extrude with their floors and roofs, and how many volumes had no
    usable footprint."""
    polys, z0, z1, unusable = [], [], [], 0
    for v in volumes:
        pieces = polygon_pieces(v.geom)
        if not pieces:
            unusable += 1
        polys.extend(pieces)
        z0.extend([v.bottom] * len(pieces))
        z1.extend([v.top] * len(pieces))
    return polys, z0, z1, unusable


#: Tallest building height read from a tag [m] (the tallest tower stands 828 m): taller is a
#: bad tag, which falls back like an unparseable one.
MAX_HEIGHT_M = 1000.0


def _volume(props: Mapping[str, Any], geom: Any, default_kind: str | None,
            bad: Counter) -> _Volume | None:
    """Classify a feature and read its own heights; None if it is not an above-ground building."""
    kind = _kind(props, default_kind)
    if kind is None or geom is None or _underground(props):
        return None

    levels = _tag(props, "building:levels", bad, _parse_count)
    if levels is None:
        levels = _tag(props, "levels", bad, _parse_count)
    levels_top = levels * LEVEL_HEIGHT_M if levels is not None else None
    top = _tag(props, "height_m", bad, parse_length)
    if top is not None:  # a precomputed height (Skylane GeoJSON) wins over raw tags
        source, bottom = "height_m", _tag(props, "min_height_m", bad, parse_length)
    else:
        top = _tag(props, "height", bad, parse_length)
        source, bottom = "height", _tag(props, "min_height", bad, parse_length)
        if bottom is None:
            min_level = _tag(props, "building:min_level", bad, _parse_count)
            bottom = min_level * LEVEL_HEIGHT_M if min_level is not None else None
    if top is not None and not 0 <= top <= MAX_HEIGHT_M:  # parseable but meaningless:
        bad["height"] += 1                                  # fall back like garbage
        top = None
    if bottom is not None and bottom > MAX_HEIGHT_M:  # (a negative floor is clamped to 0)
        bad["min_height"] += 1
        bottom = None
    if levels_top is not None and levels_top > MAX_HEIGHT_M:
        bad["building:levels"] += 1
        levels_top = None
    if top is None:
        source = ""
    return _Volume(kind, geom, max(bottom or 0.0, 0.0), top, levels_top, source)


def _finish_height(v: _Volume, parts_max: float | None) -> None:
    """Apply the height fallbacks (parts, levels, default) and keep the roof above the floor."""
    if v.top is None:
        if parts_max is not None:
            v.top, v.source = parts_max, "parts_max"
        elif v.levels_top is not None and v.levels_top > 0:
            v.top, v.source = v.levels_top, "levels"
        else:
            # a floating part with no height gets one storey rather than a 0.5 m sliver
            v.top, v.source = max(DEFAULT_HEIGHT_M, v.bottom + LEVEL_HEIGHT_M), "default"
    if v.top <= v.bottom:
        v.top, v.source = v.bottom + MIN_THICKNESS_M, v.source.removesuffix("+fixed") + "+fixed"


def _tag(props: Mapping[str, Any], key: str, bad: Counter, parse: Any) -> float | None:
    """Parse ``props[key]``; an unparseable value counts as a bad tag and reads as absent."""
    raw = props.get(key)
    if raw is None or raw == "":
        return None
    value = parse(raw)
    if value is None:
        bad[key] += 1
    return value


def _parse_count(value: Any) -> float | None:
    """A storey count such as ``"12"``, ``"12.5"`` or ``"12;14"`` (no units); None if not."""
    if isinstance(value, str):
        value = value.split(";", 1)[0].strip()
        if not re.fullmatch(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)", value):
            return None
    return parse_length(value)


def _kind(props: Mapping[str, Any], default_kind: str | None) -> str | None:
    """Classify a feature as ``"part"``, ``"building"`` or None (not a building).

    ``kind`` is the Skylane GeoJSON property; otherwise OSM tags decide, a part tag winning
    (``building=yes`` + ``building:part=yes`` is a part, as in the reference data). A feature
    with no building tag at all is ``default_kind``.
    """
    if props.get("kind") in ("building", "part"):
        return props["kind"]
    if _yes(props.get("building:part")):
        return "part"
    if props.get("building") is None:
        return default_kind
    return "building" if _yes(props["building"]) else None


def _yes(value: Any) -> bool:
    return value not in (None, "", "no", False)


def _underground(props: Mapping[str, Any]) -> bool:
    """``location=underground``, or a negative ``layer`` without a height (a tunnel or
    underground station footprint that would otherwise become a 10 m block on the street)."""
    if props.get("location") == "underground":
        return True
    layer = _parse_count(props.get("layer"))
    has_height = props.get("height") is not None or props.get("height_m") is not None
    return layer is not None and layer < 0 and not has_height


def _short(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return (text[0] if text else type(exc).__name__)[:160]

"""Reading building footprints from GeoJSON (WGS84 longitude/latitude).

Only the file format lives here: parsing, structural validation and the optional top-level
``local_frame`` member written by the Skylane data pipeline. What the properties mean (heights,
building parts) is decided by :mod:`companion.terrain.osm`, the same way for GeoJSON and OSM.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.geometry import shape
from shapely.geometry.base import BaseGeometry

from companion.documents import MAX_FOOTPRINT_BYTES, load_json
from companion.errors import UserError

_POLYGONAL = ("Polygon", "MultiPolygon")


@dataclass(frozen=True)
class GeoJSONFootprints:
    """Polygonal features of a GeoJSON file, still in lon/lat.

    Attributes
    ----------
    geometries : list of shapely geometry
        Polygon/MultiPolygon of each usable feature [deg lon, deg lat].
    properties : list of dict
        The matching features' ``properties`` (empty dict when absent or null).
    proj : str or None
        PROJ string from the top-level ``local_frame`` member, if the file has one.
    lon0, lat0 : float
        Frame origin from ``local_frame`` [deg], or parsed from ``proj``; NaN if unknown.
    unusable : int
        Features without a polygonal geometry (null, points, lines), which are ignored.
    """

    geometries: list[BaseGeometry]
    properties: list[dict[str, Any]]
    proj: str | None
    lon0: float
    lat0: float
    unusable: int


def read_geojson(path: Path) -> GeoJSONFootprints:
    """Parse a GeoJSON FeatureCollection (or single Feature) of building footprints.

    Parameters
    ----------
    path : Path
        An existing ``.geojson``/``.json`` file, coordinates in WGS84 lon/lat (RFC 7946).

    Returns
    -------
    GeoJSONFootprints
        Usable features in file order, and the local frame the file declares.

    Raises
    ------
    UserError
        Not UTF-8 JSON, not a FeatureCollection/Feature, a malformed feature or geometry, or
        coordinates outside the lon/lat range (a projected file).
    """
    doc = load_json(path, MAX_FOOTPRINT_BYTES)

    features = _features(path, doc)
    geometries: list[BaseGeometry] = []
    properties: list[dict[str, Any]] = []
    unusable = 0
    for i, feat in enumerate(features):
        if not isinstance(feat, dict) or feat.get("type") != "Feature":
            raise UserError(f"{path}: features[{i}] is not a GeoJSON Feature object")
        geom = feat.get("geometry")
        if not isinstance(geom, dict) or geom.get("type") not in _POLYGONAL:
            unusable += 1
            continue
        try:
            geometries.append(shape(geom))
        except Exception as exc:  # shapely raises several types for malformed coordinates
            raise UserError(f"{path}: features[{i}] has a malformed {geom['type']} "
                            f"({_short(exc)})") from None
        props = feat.get("properties")
        properties.append(props if isinstance(props, dict) else {})

    _check_lonlat(path, geometries)
    proj, lon0, lat0 = _local_frame(path, doc.get("local_frame"))
    return GeoJSONFootprints(geometries, properties, proj, lon0, lat0, unusable)


def _features(path: Path, doc: Any) -> list[Any]:
    """The feature list of a FeatureCollection, or a one-element list for a lone Feature."""
    kind = doc.get("type") if isinstance(doc, dict) else None
    if kind == "Feature":
        return [doc]
    if kind != "FeatureCollection":
        found = f"type {kind!r}" if kind else f"a JSON {type(doc).__name__}"
        raise UserError(f"{path}: not a GeoJSON FeatureCollection (found {found})")
    features = doc.get("features")
    if not isinstance(features, list):
        raise UserError(f"{path}: FeatureCollection has no 'features' list")
    return features


def _check_lonlat(path: Path, geometries: list[BaseGeometry]) -> None:
    """Reject projected coordinates early: they would silently become a nonsense mesh."""
    if not geometries:
        return
    xy = shapely.get_coordinates(np.asarray(geometries, dtype=object))
    if not np.isfinite(xy).all():
        raise UserError(f"{path}: coordinates contain NaN/inf")
    if xy.size and (np.abs(xy[:, 0]).max() > 180 or np.abs(xy[:, 1]).max() > 90):
        raise UserError(
            f"{path}: coordinates are not WGS84 longitude/latitude (GeoJSON must be EPSG:4326, "
            f"found x up to {np.abs(xy[:, 0]).max():.6g}, y up to {np.abs(xy[:, 1]).max():.6g})"
        )


def _local_frame(path: Path, member: Any) -> tuple[str | None, float, float]:
    """Decode ``local_frame``: a PROJ string, or an object with ``proj4``/``proj``, ``lon0``,
    ``lat0``. The origin falls back to the string's ``+lon_0``/``+lat_0``."""
    if member is None:
        return None, math.nan, math.nan
    if isinstance(member, str):
        proj, lon0, lat0 = member, None, None
    elif isinstance(member, dict):
        proj = member.get("proj4", member.get("proj"))
        lon0, lat0 = member.get("lon0"), member.get("lat0")
    else:
        raise UserError(f"{path}: 'local_frame' must be a PROJ string or an object")
    if not isinstance(proj, str) or not proj.strip():
        raise UserError(f"{path}: 'local_frame' has no PROJ string ('proj4')")
    return proj.strip(), _origin(lon0, proj, "lon_0"), _origin(lat0, proj, "lat_0")


def _origin(value: Any, proj: str, key: str) -> float:
    if isinstance(value, int | float) and math.isfinite(value):
        return float(value)
    match = re.search(rf"\+{key}=([-+0-9.eE]+)", proj)
    try:
        return float(match.group(1)) if match else math.nan
    except ValueError:
        return math.nan


def _short(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return (text[0] if text else type(exc).__name__)[:160]

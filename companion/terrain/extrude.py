"""Extrusion of 2-D footprints into closed LoD1 prisms (flat roof, vertical walls, floor).

Pure geometry: polygons in local metres in, indexed triangles out. Every prism is closed and
wound counter-clockwise seen from outside, so its signed volume is positive and equals
``area * (z_top - z_bottom)``. Prisms never share vertices with each other (welding neighbours
is :func:`companion.terrain.clean.clean_mesh`'s job); inside one prism every corner is stored
once, so a prism on its own is watertight.
"""

from __future__ import annotations

from collections.abc import Sequence

import mapbox_earcut
import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry

#: Footprints (or holes) at or below this area are dropped as degenerate [m^2].
MIN_AREA_M2 = 1e-6


def polygon_pieces(geometry: BaseGeometry | None) -> list[Polygon]:
    """Split a footprint into the valid, non-degenerate polygons that can be extruded.

    Parameters
    ----------
    geometry : shapely geometry or None
        Polygon, MultiPolygon or anything ``make_valid`` can turn into polygons; other geometry
        types (points, lines) yield nothing.

    Returns
    -------
    list of Polygon
        Valid polygons with area above :data:`MIN_AREA_M2`, exterior counter-clockwise and holes
        clockwise. Empty if nothing extrudable is left.
    """
    if geometry is None or geometry.is_empty:
        return []
    if not geometry.is_valid:
        # make_valid keeps every part of a self-touching or bow-tie outline, where buffer(0)
        # can silently drop lobes; the lines/points it may add are filtered out below.
        geometry = shapely.make_valid(geometry)
    if isinstance(geometry, Polygon):
        candidates = [geometry]
    elif isinstance(geometry, MultiPolygon):
        candidates = list(geometry.geoms)
    elif hasattr(geometry, "geoms"):  # GeometryCollection from make_valid
        candidates = []
        for g in geometry.geoms:
            candidates.extend(polygon_pieces(g))
    else:
        return []
    return [
        shapely.orient_polygons(p)
        for p in candidates
        if isinstance(p, Polygon) and not p.is_empty and p.area > MIN_AREA_M2
    ]


def extrude_polygons(
    polygons: Sequence[BaseGeometry],
    z_bottom: float | np.ndarray,
    z_top: float | np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Extrude footprints into closed prisms.

    Parameters
    ----------
    polygons : sequence of shapely Polygon or MultiPolygon, length P
        Footprints in local x/y [m]; holes allowed. Invalid geometries are repaired with
        ``make_valid``; empty and zero-area ones are skipped (they add no faces). A MultiPolygon
        becomes one prism per member polygon, all with that entry's heights.
    z_bottom, z_top : float or (P,) array_like of float
        Floor and roof height of each footprint [m]; ``z_top > z_bottom`` everywhere.

    Returns
    -------
    vertices : (V, 3) float64
        Prism corners [m]; each prism's corners are contiguous, floor ring(s) then roof ring(s).
    faces : (F, 3) int64
        Triangles into ``vertices``: two per wall segment (exterior rings and holes), plus the
        earcut triangulation of roof and floor. Counter-clockwise seen from outside.

    Raises
    ------
    ValueError
        If the height arrays do not match ``polygons`` or a roof is not above its floor.
    """
    n_in = len(polygons)
    zb = np.broadcast_to(np.asarray(z_bottom, dtype=np.float64), (n_in,))
    zt = np.broadcast_to(np.asarray(z_top, dtype=np.float64), (n_in,))
    if not (np.isfinite(zb).all() and np.isfinite(zt).all()):
        raise ValueError("extrude_polygons: heights must be finite")
    if (zt <= zb).any():
        bad = int(np.flatnonzero(zt <= zb)[0])
        raise ValueError(
            f"extrude_polygons: z_top must exceed z_bottom (entry {bad}: {zt[bad]} <= {zb[bad]})"
        )

    xy_blocks: list[np.ndarray] = []  # ring vertices of each prism, (n_p, 2)
    next_blocks: list[np.ndarray] = []  # local index of the following vertex on its ring
    cap_blocks: list[np.ndarray] = []  # earcut triangles, local indices, (t_p, 3)
    heights: list[tuple[float, float]] = []
    for i, geom in enumerate(polygons):
        for poly in polygon_pieces(geom):
            rings = _rings(poly)
            if rings is None:
                continue
            xy, nxt, caps = _prism_plan(rings)
            if len(caps) == 0:
                continue
            xy_blocks.append(xy)
            next_blocks.append(nxt)
            cap_blocks.append(caps)
            heights.append((zb[i], zt[i]))
    if not xy_blocks:
        return np.empty((0, 3), dtype=np.float64), np.empty((0, 3), dtype=np.int64)
    return _assemble(xy_blocks, next_blocks, cap_blocks, np.asarray(heights))


def _rings(poly: Polygon) -> list[np.ndarray] | None:
    """Open rings (no closing point, no consecutive duplicates) of an oriented polygon.

    Returns None when the exterior collapses; degenerate holes are dropped (they enclose no
    area, so the prism's volume is unaffected).
    """
    out = []
    for k, ring in enumerate([poly.exterior, *poly.interiors]):
        xy = np.asarray(ring.coords, dtype=np.float64)[:, :2]
        # the closing point and any repeated point would give zero-length walls and make
        # earcut emit degenerate triangles; drop them, including across the wrap-around
        keep = np.any(xy != np.roll(xy, 1, axis=0), axis=1)
        xy = xy[keep]
        if len(xy) < 3 or abs(_ring_area(xy)) <= MIN_AREA_M2:
            if k == 0:
                return None
            continue
        out.append(xy)
    return out


def _ring_area(xy: np.ndarray) -> float:
    """Signed shoelace area of an open ring [m^2]; positive when counter-clockwise."""
    x, y = xy[:, 0], xy[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _prism_plan(rings: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Concatenate rings, link each vertex to its successor and triangulate the cap.

    Returns
    -------
    xy : (n, 2) float64
        All ring vertices, exterior first.
    nxt : (n,) int64
        Index of the next vertex along the same ring (wrapping at the ring end).
    caps : (t, 3) int64
        Cap triangles, counter-clockwise seen from above (+z).
    """
    sizes = np.array([len(r) for r in rings], dtype=np.int64)
    ends = np.cumsum(sizes)
    xy = np.concatenate(rings)
    nxt = np.arange(1, len(xy) + 1, dtype=np.int64)
    nxt[ends - 1] = ends - sizes  # last vertex of each ring closes back to its first
    tri = mapbox_earcut.triangulate_float64(xy, ends.astype(np.uint32))
    caps = tri.astype(np.int64).reshape(-1, 3)
    # earcut's output winding is not part of its contract: enforce CCW seen from +z
    a, b, c = xy[caps[:, 0]], xy[caps[:, 1]], xy[caps[:, 2]]
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    flip = cross < 0
    caps[flip] = caps[flip][:, ::-1]
    return xy, nxt, caps


def _assemble(
    xy_blocks: list[np.ndarray],
    next_blocks: list[np.ndarray],
    cap_blocks: list[np.ndarray],
    heights: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Build all prisms' vertices and faces at once (walls vectorised over every edge).

    Prism p owns vertices ``[2*o_p, 2*o_p + 2*n_p)``: its n_p floor corners, then its n_p roof
    corners, where o_p is the number of ring vertices of the prisms before it.
    """
    n = np.array([len(b) for b in xy_blocks], dtype=np.int64)
    offset = np.concatenate([[0], np.cumsum(n)[:-1]])
    prism = np.repeat(np.arange(len(n)), n)  # prism of each ring vertex
    xy = np.concatenate(xy_blocks)
    n_total = len(xy)

    floor_idx = np.arange(n_total, dtype=np.int64) + offset[prism]
    roof_idx = floor_idx + n[prism]
    vertices = np.empty((2 * n_total, 3), dtype=np.float64)
    vertices[floor_idx, :2] = xy
    vertices[floor_idx, 2] = heights[prism, 0]
    vertices[roof_idx, :2] = xy
    vertices[roof_idx, 2] = heights[prism, 1]

    # walls: with the exterior CCW and holes CW (seen from above), the solid lies to the left
    # of every edge i -> j, so (b_i, b_j, t_j) and (b_i, t_j, t_i) face outwards
    j = np.concatenate(next_blocks) + offset[prism]  # global ring index of the successor
    b_i, b_j = floor_idx, floor_idx[j]
    t_i, t_j = roof_idx, roof_idx[j]
    walls = np.concatenate([np.stack([b_i, b_j, t_j], 1), np.stack([b_i, t_j, t_i], 1)])

    n_caps = np.array([len(c) for c in cap_blocks], dtype=np.int64)
    cap_prism = np.repeat(np.arange(len(n)), n_caps)
    caps_local = np.concatenate(cap_blocks)
    floor_base = (2 * offset)[cap_prism, None]
    roofs = caps_local + floor_base + n[cap_prism, None]
    floors = (caps_local + floor_base)[:, ::-1]  # reversed: seen from below it is CCW
    faces = np.concatenate([walls, roofs, floors]).astype(np.int64)
    return vertices, faces

"""2D obstacle map at a mission altitude: the terrain clipped to a horizontal slab.

Paper section 2.4 / Fig. 12: the mesh is intersected with the slab [h - tol, h + tol] by polygon
clipping, projected onto the ground plane and unioned. Projected triangles with area (roofs,
sloped faces) are polygons directly. Vertical walls project to segments; those are noded and
polygonised (shapely) into faces, and a face is an obstacle when its interior is inside a
building at some level of the slab (vertical ray test on the mesh, so courtyards stay free).
The union is inflated by the exclusion radius plus a margin.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely
from numba import njit

from companion.errors import UserError
from companion.terrain.terrain import Terrain

#: Slab half-thickness beyond the exclusion radius [m]: altitude-hold error allowance.
SLAB_MARGIN_M = 2.0
#: Extra inflation beyond the exclusion radius [m].
INFLATE_MARGIN_M = 1.0


@dataclass(frozen=True)
class ObstacleMap:
    """Obstacles at one altitude, in the local x/y plane.

    Attributes
    ----------
    altitude : float
        Mission altitude h [m].
    half_thickness : float
        Slab half-thickness tol [m]: triangles within [h - tol, h + tol] count.
    inflation : float
        Buffer applied to the footprints [m] (exclusion radius + margin).
    footprints : shapely geometry
        Uninflated projection of the clipped terrain (may be empty).
    obstacles : shapely geometry
        ``footprints`` buffered by ``inflation`` and clipped to ``bounds`` (prepared).
    free : shapely geometry
        ``bounds`` minus ``obstacles`` (prepared): where the vehicle's centre may be.
    bounds : (2, 2) float64
        [[xmin, ymin], [xmax, ymax]] of the terrain [m]; outside is an obstacle too.
    """

    altitude: float
    half_thickness: float
    inflation: float
    footprints: shapely.Geometry
    obstacles: shapely.Geometry
    free: shapely.Geometry
    bounds: np.ndarray
    _guards: dict = field(default_factory=dict, repr=False, compare=False)

    def grown(self, margin: float) -> shapely.Geometry:
        """Obstacles grown by a further ``margin`` [m] (prepared, cached per margin)."""
        key = round(float(margin), 3)
        if key not in self._guards:
            g = shapely.buffer(self.obstacles, key, quad_segs=2) if key > 0 else self.obstacles
            shapely.prepare(g)
            self._guards[key] = g
        return self._guards[key]

    @property
    def empty(self) -> bool:
        """No obstacles at this altitude (above every building)."""
        return bool(self.obstacles.is_empty)

    def segments_clear(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(M,) bool: straight segments a[i] -> b[i] ((M, 2) [m]) stay in free space."""
        lines = shapely.linestrings(np.stack([a, b], axis=1))
        return shapely.contains(self.free, lines) if not self.free.is_empty else \
            np.zeros(len(a), dtype=bool)

    def points_free(self, p: np.ndarray) -> np.ndarray:
        """(M,) bool: points (M, 2) [m] lie in free space."""
        return shapely.contains_xy(self.free, p[:, 0], p[:, 1])


def build_obstacle_map(
    terrain: Terrain,
    altitude: float,
    radius: float,
    *,
    slab_margin: float = SLAB_MARGIN_M,
    inflate_margin: float = INFLATE_MARGIN_M,
) -> ObstacleMap:
    """Clip the terrain to the slab at ``altitude`` and build the inflated obstacle map.

    Parameters
    ----------
    terrain : Terrain
    altitude : float
        Mission altitude [m], >= 0.
    radius : float
        Exclusion radius [m], > 0; the slab half-thickness is ``radius + slab_margin``.
    """
    if not (np.isfinite(altitude) and altitude >= 0):
        raise UserError(f"altitude: must be a finite value >= 0 m, got {altitude}")
    if not (np.isfinite(radius) and radius > 0):
        raise UserError(f"exclusion radius: must be > 0 m, got {radius}")
    tol = radius + slab_margin
    lo, hi = altitude - tol, altitude + tol
    all_tri, zmin, zmax, all_vertical = terrain.slab_arrays
    in_slab = (zmax >= lo) & (zmin <= hi)
    tri, vertical = all_tri[in_slab], all_vertical[in_slab]
    b3 = terrain.mesh.bounds()
    bounds = b3[:, :2].copy()
    box = shapely.box(*bounds[0], *bounds[1])

    pieces: list[shapely.Geometry] = []
    if len(tri):
        polys, counts = clip_to_slab(np.ascontiguousarray(tri[~vertical]), lo, hi)
        segs = np.concatenate([_wall_segments(tri[vertical]), _outline_segments(polys, counts)])
        if len(segs):
            pieces = _enclosed_faces(terrain, merge_collinear(segs), lo, hi, altitude)
    # the faces are a planar partition (shared edges are identical), so a coverage union works
    footprints = shapely.coverage_union_all(pieces) if pieces else shapely.Polygon()
    inflation = radius + inflate_margin
    obstacles = shapely.intersection(shapely.buffer(footprints, inflation, quad_segs=2), box) \
        if not footprints.is_empty else shapely.Polygon()
    free = shapely.difference(box, obstacles) if not obstacles.is_empty else box
    shapely.prepare(obstacles)
    shapely.prepare(free)
    return ObstacleMap(float(altitude), float(tol), float(inflation), footprints, obstacles,
                       free, bounds)


@njit(cache=True, nogil=True)
def clip_to_slab(tri: np.ndarray, lo: float, hi: float):
    """Sutherland-Hodgman clip of triangles to lo <= z <= hi, projected to x/y.

    Parameters
    ----------
    tri : (M, 3, 3) float64
    lo, hi : float
        Slab bottom and top [m].

    Returns
    -------
    polys : (M, 5, 2) float64
        Clipped polygon corners (a triangle cut by two planes has at most 5).
    counts : (M,) int64
        Corners per polygon (0 when nothing of the triangle is in the slab).
    """
    m = tri.shape[0]
    polys = np.zeros((m, 5, 2))
    counts = np.zeros(m, dtype=np.int64)
    a = np.empty((8, 3))
    b = np.empty((8, 3))
    for i in range(m):
        na = 3
        for k in range(3):
            a[k] = tri[i, k]
        for plane in range(2):  # keep z >= lo, then z <= hi
            nb = 0
            for k in range(na):
                p, q = a[k], a[(k + 1) % na]
                dp = p[2] - lo if plane == 0 else hi - p[2]
                dq = q[2] - lo if plane == 0 else hi - q[2]
                if dp >= 0:
                    b[nb] = p
                    nb += 1
                if (dp >= 0) != (dq >= 0):
                    t = dp / (dp - dq)
                    b[nb] = p + t * (q - p)
                    nb += 1
            na = nb
            for k in range(na):
                a[k] = b[k]
        counts[i] = min(na, 5)
        for k in range(min(na, 5)):
            polys[i, k, 0] = a[k, 0]
            polys[i, k, 1] = a[k, 1]
    return polys, counts


def _outline_segments(polys: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """(S, 2, 2) edges of the projected clipped non-vertical polygons (roofs, floors, slopes)."""
    out = []
    for k in (3, 4, 5):
        sel = polys[counts == k, :k]
        if len(sel):
            out.append(np.stack([sel, np.roll(sel, -1, axis=1)], axis=2).reshape(-1, 2, 2))
    seg = np.concatenate(out) if out else np.zeros((0, 2, 2))
    return seg[np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1) > 1e-6]


def _wall_segments(walls: np.ndarray) -> np.ndarray:
    """(S, 2, 2) x/y segments of vertical triangles reaching into the slab.

    A vertical triangle projects onto a segment; its clipped part onto a sub-segment. The whole
    triangle's segment is used: exact for the rectangular walls of extruded buildings (the two
    triangles of a wall quad together always span the wall's width inside the slab) and
    conservative (a slightly larger obstacle) for general vertical triangles.
    """
    if not len(walls):
        return np.zeros((0, 2, 2))
    xy = walls[:, :, :2]
    # the projection is the segment between the two most distant corners
    gaps = np.linalg.norm(xy - np.roll(xy, -1, axis=1), axis=2)  # corner k to corner k+1
    k = np.argmax(gaps, axis=1)
    rows = np.arange(len(xy))
    seg = np.stack([xy[rows, k], xy[rows, (k + 1) % 3]], axis=1)
    return seg[gaps[rows, k] > 1e-6]


def merge_collinear(seg: np.ndarray, angle_decimals: int = 6, offset_decimals: int = 3
                    ) -> np.ndarray:
    """Union of overlapping collinear segments, (S, 2, 2) -> (S', 2, 2), S' <= S.

    The two triangles of a wall quad clip to two overlapping pieces of one line; merging them
    (exactly, as 1D interval unions per supporting line) makes the later noding step cheap.
    """
    d = seg[:, 1] - seg[:, 0]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    flip = (d[:, 0] < 0) | ((d[:, 0] == 0) & (d[:, 1] < 0))
    d[flip] *= -1
    normal = np.column_stack([-d[:, 1], d[:, 0]])
    offset = np.einsum("ij,ij->i", normal, seg[:, 0])
    t = np.einsum("ijk,ik->ij", seg, d)
    t0, t1 = t.min(axis=1), t.max(axis=1)
    key = np.column_stack([np.round(d, angle_decimals), np.round(offset, offset_decimals)])
    order = np.lexsort((t0, key[:, 2], key[:, 1], key[:, 0]))
    _, group = np.unique(key[order], axis=0, return_inverse=True)
    start, end, first = _merge_sorted(group.ravel().astype(np.int64), t0[order], t1[order])
    base = order[first]
    origin = seg[base, 0] - (np.einsum("ij,ij->i", seg[base, 0], d[base]))[:, None] * d[base]
    merged = np.stack([origin + start[:, None] * d[base], origin + end[:, None] * d[base]], axis=1)
    # snap to 1 mm so corners shared by walls coincide exactly (noding then finds no slivers)
    return np.round(merged, 3)


@njit(cache=True, nogil=True)
def _merge_sorted(group, t0, t1):
    """Merge intervals sorted by (group, t0); returns merged starts, ends and a member index."""
    n = len(group)
    start = np.empty(n)
    end = np.empty(n)
    first = np.empty(n, dtype=np.int64)
    m = -1
    for i in range(n):
        if m >= 0 and group[i] == group[i - 1] and t0[i] <= end[m] + 1e-6:
            end[m] = max(end[m], t1[i])
        else:
            m += 1
            start[m], end[m], first[m] = t0[i], t1[i], i
    return start[: m + 1], end[: m + 1], first[: m + 1]


def _enclosed_faces(terrain: Terrain, segs: np.ndarray, lo: float, hi: float,
                    altitude: float) -> list[shapely.Geometry]:
    """Faces of the wall arrangement that lie inside a building at some slab level."""
    noded = shapely.node(shapely.multilinestrings(segs))
    faces = shapely.get_parts(shapely.polygonize(shapely.get_parts(noded)))
    faces = faces[shapely.area(faces) > 1e-6]
    if not len(faces):
        return []
    probe = shapely.get_coordinates(shapely.point_on_surface(faces))
    # closed slab: a roof exactly at lo or a floor exactly at hi still touches it (the ray test
    # counts surfaces at the probe height as above it, hence hi is nudged into such a floor)
    levels = np.unique(np.clip([lo, altitude, hi + 1e-6], 0.0, None))
    inside = np.zeros(len(faces), dtype=bool)
    for z in levels:
        pts = np.column_stack([probe, np.full(len(probe), z)])
        inside |= terrain.collider.inside(pts)
    return faces[inside].tolist()

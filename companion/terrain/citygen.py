"""The embedded default city: a deterministic, seeded, procedural Manhattan-like LoD1 city.

Used when the user gives no terrain and by the README demo, so nothing is stored: the city is
regenerated from a :class:`CityConfig`. The street grid is rotated by ``grid_rotation_deg``
clockwise from north (Manhattan's grid is about 29 deg). In grid coordinates ``(a, b)`` -- ``a``
along the streets, ``b`` along the avenues, see :func:`grid_axes` -- avenue centrelines lie at
``a = i * avenue_spacing`` and street centrelines at ``b = j * street_spacing`` (integer
``i, j``), so the origin is an intersection. Each block is split into two rows of lots along
its long side; every lot holds one building made of 1-3 stacked closed prisms (setbacks).

The mesh is built clean first (no two vertices within 2 mm, no degenerate or duplicate faces),
then known defects are injected so that :func:`companion.terrain.clean.clean_mesh` reports
exactly ``GeneratedCity.injected``: a test fixture with ground truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from companion import checks
from companion.errors import UserError
from companion.terrain.mesh import Mesh, make_mesh

#: Triangles of one prism over its 8 local corners (0-3 floor, CCW seen from above; 4-7 roof
#: above them): roof, floor, then two per wall. CCW seen from outside, so normals point out.
_PRISM_FACES = np.array(
    [[4, 5, 6], [4, 6, 7], [0, 2, 1], [0, 3, 2],
     [0, 1, 5], [0, 5, 4], [1, 2, 6], [1, 6, 5],
     [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]],
    dtype=np.int64,
)  # fmt: skip
#: Smallest footprint side of any prism or setback tier [m]; keeps every face far from degenerate.
_MIN_SIDE_M = 4.0
#: Offset range of near-coincident vertex copies [m]: well under the 1 mm weld tolerance, and two
#: copies of one vertex are at most 0.8 mm apart, so each cluster welds into exactly one vertex.
_NEAR_OFFSET_M = (1e-5, 4e-4)


@dataclass(frozen=True)
class CityConfig:
    """Parameters of the procedural city; lengths in metres, angles in degrees.

    Attributes
    ----------
    seed : int
        Random seed (>= 0); the same seed gives byte-identical arrays.
    extent_x, extent_y : float
        East-west and north-south size of the city rectangle centred on the origin [m]; only
        lots entirely inside it are built.
    grid_rotation_deg : float
        Clockwise rotation of the avenues from north [deg]; 0 gives north-south avenues.
    avenue_spacing, avenue_width : float
        Avenue centreline period and carriageway width [m].
    street_spacing, street_width : float
        Street centreline period and width [m].
    lot_min_width, lot_max_width : float
        Range of lot widths along the block [m] (lots are stretched slightly to fill a block).
    lot_gap : float
        Free gap between neighbouring buildings [m] (>= 0.5, so no corners coincide).
    vacant_fraction : float
        Fraction of lots left empty (plazas, parking), in [0, 1).
    height_median, height_sigma : float
        Lognormal building height: median [m] and sigma of log-height.
    min_height, max_height : float
        All building heights are clipped to this range [m].
    tower_min_height : float
        Towers get a log-uniform height in [tower_min_height, max_height] [m].
    tower_prob_avenue, tower_prob : float
        Probability that a lot facing an avenue / any other lot holds a tower.
    setback_min_height, setback_prob, setback_inset : float
        Buildings at least ``setback_min_height`` [m] tall get one or two setbacks with
        probability ``setback_prob``; each tier is inset ``setback_inset`` [m] on every side.
    duplicate_vertices, near_vertices, repeated_corner_faces, collinear_faces, duplicate_faces
        Defects to inject (counts, 0 disables): exact vertex copies, copies offset by under
        0.4 mm, faces with a repeated corner, faces through an edge midpoint, and copies of
        existing faces. Each needs its own prism, so their sum is limited by the prism count.
    """

    seed: int = 0
    extent_x: float = 1400.0
    extent_y: float = 1000.0
    grid_rotation_deg: float = 29.0
    avenue_spacing: float = 280.0
    avenue_width: float = 30.0
    street_spacing: float = 80.0
    street_width: float = 18.0
    lot_min_width: float = 15.0
    lot_max_width: float = 40.0
    lot_gap: float = 1.0
    vacant_fraction: float = 0.05
    height_median: float = 25.0
    height_sigma: float = 0.7
    min_height: float = 4.0
    max_height: float = 400.0
    tower_min_height: float = 120.0
    tower_prob_avenue: float = 0.04
    tower_prob: float = 0.005
    setback_min_height: float = 60.0
    setback_prob: float = 0.5
    setback_inset: float = 3.0
    duplicate_vertices: int = 12
    near_vertices: int = 16
    repeated_corner_faces: int = 6
    collinear_faces: int = 6
    duplicate_faces: int = 10

    def __post_init__(self) -> None:
        positive = {"extent_x", "extent_y", "avenue_spacing", "avenue_width", "street_spacing",
                    "street_width", "lot_min_width", "lot_max_width", "height_median",
                    "min_height", "max_height", "tower_min_height"}  # fmt: skip
        unit = {"vacant_fraction", "tower_prob_avenue", "tower_prob", "setback_prob"}
        for fld in fields(self):
            name, value = fld.name, getattr(self, fld.name)
            path = f"city.{name}"
            if fld.type == "int":
                checks.integer(path, value, 0)
                continue
            checks.number(path, value)
            if name in positive:
                checks.positive(path, value, "m")
            if name in unit:
                checks.probability(path, value)
            if name in ("height_sigma", "setback_min_height"):
                checks.non_negative(path, value)
        # Relations: every lot must fit a prism of at least _MIN_SIDE_M, and gaps/insets must
        # keep vertices of different prisms far beyond the 1 mm weld tolerance.
        relations = [
            ("lot_gap", self.lot_gap >= 0.5, "must be >= 0.5 m so buildings never share corners"),
            ("setback_inset", self.setback_inset >= 0.5, "must be >= 0.5 m"),
            ("vacant_fraction", self.vacant_fraction < 1, "must be < 1"),
            ("lot_max_width", self.lot_max_width >= self.lot_min_width, "must be >= lot_min_width"),
            ("lot_min_width", self.lot_min_width - self.lot_gap >= _MIN_SIDE_M,
             f"must exceed lot_gap by >= {_MIN_SIDE_M} m"),
            ("avenue_width", self.avenue_spacing - self.avenue_width >= self.lot_min_width,
             "leaves blocks shorter than lot_min_width (avenue_spacing - avenue_width)"),
            ("street_width",
             (self.street_spacing - self.street_width - self.lot_gap) / 2 >= _MIN_SIDE_M,
             f"leaves lot rows shallower than {_MIN_SIDE_M} m (street_spacing - street_width)"),
            ("max_height", self.max_height >= self.min_height, "must be >= min_height"),
            ("tower_min_height", self.tower_min_height <= self.max_height, "must be <= max_height"),
        ]  # fmt: skip
        for name, ok, problem in relations:
            checks.check(ok, f"city.{name}", f"{problem}, got {checks.shown(getattr(self, name))}")


@dataclass(frozen=True, eq=False)
class GeneratedCity:
    """A generated city: its mesh (with injected defects) and the ground truth behind it.

    Attributes
    ----------
    mesh : Mesh
        All prisms, ground at z = 0, plus the injected defects; ``source`` names the seed.
    buildings : int
        Number of buildings B.
    injected : dict[str, int]
        Injected anomaly counts, keyed like the :class:`~companion.terrain.clean.CleaningReport`
        fields; ``clean_mesh(mesh)`` reports exactly these.
    footprints : (P, 4, 2) float64
        Footprint corners (x, y) of every prism, CCW seen from above [m].
    z_range : (P, 2) float64
        Bottom and top z of every prism [m].
    prism_building : (P,) int64
        Building index 0..B-1 of every prism (setback towers have 2-3 stacked prisms).
    heights : (B,) float64
        Total height of every building [m].
    config : CityConfig
        The configuration it was generated from.
    """

    mesh: Mesh
    buildings: int
    injected: dict[str, int]
    footprints: np.ndarray
    z_range: np.ndarray
    prism_building: np.ndarray
    heights: np.ndarray
    config: CityConfig


def grid_axes(config: CityConfig) -> np.ndarray:
    """Unit vectors of the street grid in the local frame.

    Returns
    -------
    axes : (2, 2) float64
        Row 0: street direction (grid ``a`` axis), row 1: avenue direction (``b`` axis), as
        (x, y). Orthonormal and right-handed: ``xy = ab @ axes`` and ``ab = xy @ axes.T``.
    """
    t = math.radians(config.grid_rotation_deg)
    return np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])


def _lots(cfg: CityConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Lot rectangles inside the extent: (N, 4) [a_lo, a_hi, b_lo, b_hi] [m], and (N,) bool
    telling whether the lot faces an avenue (first or last lot of its row)."""
    half = np.array([cfg.extent_x, cfg.extent_y]) / 2
    ab = (np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * half) @ grid_axes(cfg).T
    pa, pb = cfg.avenue_spacing, cfg.street_spacing
    blocks_a = np.arange(math.floor(ab[:, 0].min() / pa), math.ceil(ab[:, 0].max() / pa))
    blocks_b = np.arange(math.floor(ab[:, 1].min() / pb), math.ceil(ab[:, 1].max() / pb))
    ii, jj, rr = (x.ravel() for x in np.meshgrid(blocks_a, blocks_b, [0, 1], indexing="ij"))
    # Each block row is cut into lots of random width, then stretched to fill it exactly.
    length, depth = pa - cfg.avenue_width, pb - cfg.street_width
    widths = rng.uniform(cfg.lot_min_width, cfg.lot_max_width,
                         (len(ii), int(length // cfg.lot_min_width) + 1))  # fmt: skip
    cum = np.cumsum(widths, axis=1)
    n = np.maximum((cum <= length).sum(axis=1), 1)
    scale = length / cum[np.arange(len(n)), n - 1]
    row, k = np.nonzero(np.arange(widths.shape[1]) < n[:, None])
    end = cum[row, k] * scale[row]
    a0 = ii[row] * pa + cfg.avenue_width / 2
    b0 = jj[row] * pb + cfg.street_width / 2 + rr[row] * (depth + cfg.lot_gap) / 2
    rect = np.stack([a0 + end - widths[row, k] * scale[row] + cfg.lot_gap / 2,
                     a0 + end - cfg.lot_gap / 2,
                     b0, b0 + (depth - cfg.lot_gap) / 2], axis=1)  # fmt: skip
    on_avenue = (k == 0) | (k == n[row] - 1)
    xy = _corners(rect) @ grid_axes(cfg)
    inside = (np.abs(xy) <= half).all(axis=(1, 2))
    return rect[inside], on_avenue[inside]


def _corners(rect: np.ndarray) -> np.ndarray:
    """(N, 4) [a_lo, a_hi, b_lo, b_hi] -> (N, 4, 2) corners, CCW."""
    a_lo, a_hi, b_lo, b_hi = rect.T
    return np.stack([np.stack(p, axis=1) for p in
                     [(a_lo, b_lo), (a_hi, b_lo), (a_hi, b_hi), (a_lo, b_hi)]], axis=1)  # fmt: skip


def _buildings(cfg: CityConfig, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """Heights and setback tiers: (B,) heights [m], (P, 4) tier rects in grid coordinates [m],
    (P, 2) tier z-ranges [m], (P,) building index of each tier."""
    rect, on_avenue = _lots(cfg, rng)
    keep = rng.random(len(rect)) >= cfg.vacant_fraction
    rect, on_avenue = rect[keep], on_avenue[keep]
    n = len(rect)
    if n == 0:
        raise UserError("extent_x/extent_y: the city extent is too small to hold any building")
    h = cfg.height_median * np.exp(cfg.height_sigma * rng.standard_normal(n))
    # Towers cluster along the avenues, as in Midtown; log-uniform gives the long upper tail.
    tower = rng.random(n) < np.where(on_avenue, cfg.tower_prob_avenue, cfg.tower_prob)
    h_tower = cfg.tower_min_height * (cfg.max_height / cfg.tower_min_height) ** rng.random(n)
    h = np.clip(np.where(tower, np.maximum(h, h_tower), h), cfg.min_height, cfg.max_height)
    # Setbacks only where the shrunken tiers keep a sensible footprint.
    side = np.minimum(rect[:, 1] - rect[:, 0], rect[:, 3] - rect[:, 2])
    fit = np.clip((side - _MIN_SIDE_M) // (2 * cfg.setback_inset), 0, 2).astype(np.int64)
    want = np.where(rng.random(n) < cfg.setback_prob, rng.integers(1, 3, n), 0)
    s = np.where(h >= cfg.setback_min_height, np.minimum(want, fit), 0)
    u1, u2 = rng.uniform(0.3, 0.5, n), rng.uniform(0.6, 0.8, n)
    # Tier k spans levels[k]..levels[k+1]; tiers are >= 10 % of the height, so never flat.
    levels = np.stack([np.zeros(n), np.select([s == 0, s == 1], [h, (u1 + u2) / 2 * h], u1 * h),
                       np.where(s == 2, u2 * h, h), h], axis=1)  # fmt: skip
    bld = np.repeat(np.arange(n), s + 1)
    tier = np.arange(len(bld)) - np.repeat(np.cumsum(s + 1) - (s + 1), s + 1)
    inset = (tier * cfg.setback_inset)[:, None] * np.array([1, -1, 1, -1])
    z = np.stack([levels[bld, tier], levels[bld, tier + 1]], axis=1)
    return h, rect[bld] + inset, z, bld


def _repoint(f: np.ndarray, prism: int, corner: int, first_new: int, n_new: int,
             rng: np.random.Generator) -> None:  # fmt: skip
    """Re-point a random non-empty share of the face corners using local ``corner`` of
    ``prism`` to the new vertices ``first_new .. first_new + n_new - 1`` (each gets >= 1)."""
    fi, ci = np.nonzero(_PRISM_FACES == corner)
    order = rng.permutation(len(fi))[: rng.integers(n_new, len(fi) + 1)]
    for copy, part in enumerate(np.array_split(order, n_new)):
        f[12 * prism + fi[part], ci[part]] = first_new + copy


def _inject(v: np.ndarray, f: np.ndarray, cfg: CityConfig,
            rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:  # fmt: skip
    """Add the configured defects to a clean prism mesh (8 vertices, 12 faces per prism).

    Every defect gets its own prism, so defects touch disjoint vertex and face sets and no
    repair step can interact with another's defect: the cleaning counts are exact.
    """
    near_per_vertex = [2] * (cfg.near_vertices // 3)
    near_per_vertex += [1] * (cfg.near_vertices - 2 * len(near_per_vertex))
    sizes = [cfg.duplicate_vertices, len(near_per_vertex), cfg.repeated_corner_faces,
             cfg.collinear_faces, cfg.duplicate_faces]  # fmt: skip
    n_prisms = len(f) // 12
    if sum(sizes) > n_prisms:
        raise UserError(
            f"duplicate_vertices/near_vertices/repeated_corner_faces/collinear_faces/"
            f"duplicate_faces: need {sum(sizes)} distinct prisms but the city has {n_prisms}"
        )
    dup_v, near_v, rep_f, col_f, dup_f = np.split(
        rng.permutation(n_prisms)[: sum(sizes)], np.cumsum(sizes)[:-1]
    )
    f = f.copy()
    new_v: list[np.ndarray] = []
    new_f: list[np.ndarray] = []
    for p in dup_v:  # exact copies
        corner = int(rng.integers(8))
        _repoint(f, p, corner, len(v) + len(new_v), 1, rng)
        new_v.append(v[8 * p + corner])
    for p, copies in zip(near_v, near_per_vertex, strict=True):  # tessellation gaps
        corner = int(rng.integers(8))
        _repoint(f, p, corner, len(v) + len(new_v), copies, rng)
        for _ in range(copies):
            # upward (z >= 0) so a copied floor corner never dips below the ground plane
            d = rng.standard_normal(3)
            d[2] = abs(d[2])
            new_v.append(v[8 * p + corner] + d / np.linalg.norm(d) * rng.uniform(*_NEAR_OFFSET_M))
    for p in rep_f:  # a corner repeated: [a, a, b]
        face, r = f[12 * p + rng.integers(12)], int(rng.integers(3))
        new_f.append(np.roll([face[r], face[r], face[(r + 1) % 3]], int(rng.integers(3))))
    for p in col_f:  # through the midpoint of a vertical edge: exactly collinear, area 0
        corner = int(rng.integers(4))
        new_f.append(np.array([8 * p + corner, len(v) + len(new_v), 8 * p + 4 + corner]))
        new_v.append((v[8 * p + corner] + v[8 * p + 4 + corner]) / 2)
    for i, p in enumerate(dup_f):  # copies; half rotated, a third reversed
        face = f[12 * p + rng.integers(12)]
        face = np.roll(face, int(rng.integers(1, 3))) if i % 2 else face
        new_f.append(face[::-1] if i % 3 == 2 else face)
    # Injected faces go last, so cleaning keeps the correctly wound original of each duplicate.
    extra_f = np.array(new_f, dtype=np.int64).reshape(-1, 3)[rng.permutation(len(new_f))]
    injected = {
        "duplicate_vertices": cfg.duplicate_vertices,
        "welded_vertices": cfg.near_vertices,
        "zero_area_faces": cfg.repeated_corner_faces + cfg.collinear_faces,
        "duplicate_faces": cfg.duplicate_faces,
        "unreferenced_vertices": cfg.collinear_faces,  # the midpoints, used by no valid face
    }
    return np.vstack([v, *new_v]), np.vstack([f, extra_f]), injected


def generate_city(config: CityConfig | None = None) -> GeneratedCity:
    """Generate the procedural city described by ``config``.

    Parameters
    ----------
    config : CityConfig, optional
        Parameters; the default city if omitted.

    Returns
    -------
    GeneratedCity
        Mesh of closed LoD1 prisms (outward normals, ground at z = 0) with injected defects,
        and the per-prism ground truth.

    Raises
    ------
    UserError
        If ``config`` is not a CityConfig, the extent holds no building, or more defects are
        requested than there are prisms.
    """
    cfg = CityConfig() if config is None else config
    if not isinstance(cfg, CityConfig):
        raise UserError(f"config: must be a CityConfig, got {type(cfg).__name__}")
    # Independent streams: geometry does not change when only the defect counts do.
    geo_rng, defect_rng = map(np.random.default_rng, np.random.SeedSequence(cfg.seed).spawn(2))
    heights, rect, z, bld = _buildings(cfg, geo_rng)
    xy = _corners(rect) @ grid_axes(cfg)
    v = np.empty((len(rect), 8, 3))
    v[:, :4, :2] = v[:, 4:, :2] = xy
    v[:, :4, 2], v[:, 4:, 2] = z[:, :1], z[:, 1:]
    f = (_PRISM_FACES + 8 * np.arange(len(rect))[:, None, None]).reshape(-1, 3)
    v_all, f_all, injected = _inject(v.reshape(-1, 3), f, cfg, defect_rng)
    mesh = make_mesh(v_all, f_all, source=f"default city (seed={cfg.seed})")
    return GeneratedCity(mesh, len(heights), injected, xy, z, bld, heights, cfg)

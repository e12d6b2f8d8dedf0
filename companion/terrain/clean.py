"""Mesh cleaning and repair (paper section 2.2.1), and grouping of connected triangles.

Order matters and is fixed: exact duplicate vertices are merged first, then vertices within the
weld tolerance are welded (closing tessellation gaps), then faces that became or were
degenerate are dropped, then duplicate faces (same three vertices in any order or winding), and
finally vertices no face uses. Each step's count is reported so a user sees what was wrong.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from companion.errors import UserError
from companion.terrain.mesh import Mesh, make_mesh

#: Default weld tolerance [m]: 1 mm, far below any building feature, far above float noise.
WELD_TOLERANCE_M = 1e-3
#: Faces with area at or below this are degenerate [m^2].
ZERO_AREA_M2 = 1e-10


@dataclass(frozen=True)
class CleaningReport:
    """Counts of each anomaly found (and fixed) by :func:`clean_mesh`.

    Attributes
    ----------
    duplicate_vertices : int
        Vertices removed because another vertex had exactly the same coordinates.
    welded_vertices : int
        Vertices merged into a neighbour within the weld tolerance (near-coincident, gaps).
    zero_area_faces : int
        Faces removed with area <= ``ZERO_AREA_M2`` (repeated corners or collinear).
    duplicate_faces : int
        Faces removed because another face had the same three vertices.
    unreferenced_vertices : int
        Vertices removed because no remaining face used them.
    weld_tolerance_m : float
        Tolerance used for welding [m].
    """

    duplicate_vertices: int
    welded_vertices: int
    zero_area_faces: int
    duplicate_faces: int
    unreferenced_vertices: int
    weld_tolerance_m: float

    def as_dict(self) -> dict[str, float | int]:
        """Plain dict for JSON output."""
        return asdict(self)


def clean_mesh(mesh: Mesh, weld_tolerance: float = WELD_TOLERANCE_M) -> tuple[Mesh, CleaningReport]:
    """Clean and repair a triangle mesh.

    Parameters
    ----------
    mesh : Mesh
        Raw mesh (validated: finite vertices, triangular faces).
    weld_tolerance : float
        Vertices closer than this [m] are welded into one; 0 disables welding.

    Returns
    -------
    cleaned : Mesh
        Mesh with unique vertices, no degenerate or duplicate faces, no unused vertices.
    report : CleaningReport
        What was found and fixed.

    Raises
    ------
    UserError
        If nothing is left after cleaning (every face degenerate), or the tolerance is invalid.
    """
    if not np.isfinite(weld_tolerance) or weld_tolerance < 0:
        raise UserError(f"weld_tolerance: must be a finite value >= 0, got {weld_tolerance}")
    v, f, n_dup_v = _merge_duplicate_vertices(mesh.vertices, mesh.faces)
    v, f, n_weld = _weld_vertices(v, f, weld_tolerance)
    f, n_zero = _drop_degenerate_faces(v, f)
    f, n_dup_f = _drop_duplicate_faces(f)
    if len(f) == 0:
        raise UserError(f"{mesh.source}: no valid triangles left after cleaning")
    v, f, n_unref = _drop_unreferenced_vertices(v, f)
    report = CleaningReport(
        duplicate_vertices=int(n_dup_v),
        welded_vertices=int(n_weld),
        zero_area_faces=n_zero,
        duplicate_faces=int(n_dup_f),
        unreferenced_vertices=n_unref,
        weld_tolerance_m=float(weld_tolerance),
    )
    return make_mesh(v, f, frame=mesh.frame, source=mesh.source), report


# The five steps of clean_mesh, in its order: each takes the vertices and faces the step before
# left and returns them with the number it removed.


def _merge_duplicate_vertices(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """1. Exact duplicates merged, keeping vertices in order of first appearance."""
    uniq, first_seen, inverse = np.unique(v, axis=0, return_index=True, return_inverse=True)
    n_dup_v = len(v) - len(uniq)
    order = np.argsort(first_seen)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return uniq[order], rank[inverse.reshape(-1)][f], n_dup_v


def _weld_vertices(v: np.ndarray, f: np.ndarray,
                   weld_tolerance: float) -> tuple[np.ndarray, np.ndarray, int]:
    """2. Weld within tolerance: union-find over close pairs so chains collapse to one vertex."""
    n_weld = 0
    if weld_tolerance > 0:
        pairs = cKDTree(v).query_pairs(weld_tolerance, output_type="ndarray")
        if len(pairs):
            graph = coo_matrix(
                (np.ones(len(pairs), dtype=np.int8), (pairs[:, 0], pairs[:, 1])),
                shape=(len(v), len(v)),
            )
            n_comp, label = connected_components(graph, directed=False)
            n_weld = len(v) - n_comp
            # representative = the first vertex of each cluster (deterministic)
            first = np.full(n_comp, len(v), dtype=np.int64)
            np.minimum.at(first, label, np.arange(len(v)))
            v, f = v[first], label[f]
    return v, f, n_weld


def _drop_degenerate_faces(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, int]:
    """3. Degenerate faces dropped: repeated corners or (near) zero area."""
    tri = v[f]
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    keep = (area2 > 2 * ZERO_AREA_M2) & (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (
        f[:, 0] != f[:, 2]
    )
    return f[keep], int((~keep).sum())


def _drop_duplicate_faces(f: np.ndarray) -> tuple[np.ndarray, int]:
    """4. Duplicate faces dropped, regardless of corner order; the first occurrence is kept."""
    _, first_idx = np.unique(np.sort(f, axis=1), axis=0, return_index=True)
    return f[np.sort(first_idx)], len(f) - len(first_idx)


def _drop_unreferenced_vertices(v: np.ndarray,
                                f: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """5. Vertices no face uses dropped, the faces renumbered."""
    used = np.zeros(len(v), dtype=bool)
    used[f.ravel()] = True
    remap = np.cumsum(used) - 1
    return v[used], remap[f], int((~used).sum())


def connected_groups(faces: np.ndarray, n_vertices: int) -> tuple[int, np.ndarray]:
    """Group triangles that are connected through shared vertices (paper Fig. 7).

    Parameters
    ----------
    faces : (F, 3) int
        Triangle vertex indices of a cleaned mesh (welded, so adjacency is reliable).
    n_vertices : int
        Number of vertices.

    Returns
    -------
    n_groups : int
        Number of connected groups.
    face_group : (F,) int64
        Group label of every face, 0 .. n_groups-1.
    """
    nf = len(faces)
    # bipartite face-vertex graph: faces are nodes 0..F-1, vertices F..F+V-1
    rows = np.repeat(np.arange(nf), 3)
    cols = nf + faces.ravel()
    graph = coo_matrix(
        (np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(nf + n_vertices,) * 2
    )
    _, labels = connected_components(graph, directed=False)
    face_labels = labels[:nf]
    uniq, face_group = np.unique(face_labels, return_inverse=True)
    return len(uniq), face_group.astype(np.int64)

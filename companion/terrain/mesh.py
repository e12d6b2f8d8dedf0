"""The triangle-mesh value type every terrain function works on, and its validation."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from companion.errors import UserError


@dataclass(frozen=True)
class Frame:
    """Where the local metric frame sits on Earth (x east, y north, z up, metres).

    Attributes
    ----------
    proj : str
        PROJ string of the projection from WGS84 lon/lat to local x/y, or "" if unknown
        (e.g. a procedurally generated city).
    lon0, lat0 : float
        Geodetic origin of the frame [deg]; NaN if unknown.
    """

    proj: str = ""
    lon0: float = float("nan")
    lat0: float = float("nan")


@dataclass(frozen=True)
class Mesh:
    """An indexed triangle mesh in the local ENU frame.

    Attributes
    ----------
    vertices : (V, 3) float64
        Vertex positions [m].
    faces : (F, 3) int64
        Vertex indices of each triangle, counter-clockwise seen from outside where known.
    frame : Frame
        Geodetic anchoring of the local frame.
    source : str
        Where the mesh came from (file path or generator description), for messages.
    """

    vertices: np.ndarray
    faces: np.ndarray
    frame: Frame = field(default_factory=Frame)
    source: str = "<memory>"

    @property
    def triangles(self) -> np.ndarray:
        """(F, 3, 3) float64 corner coordinates of every face [m]."""
        return self.vertices[self.faces]

    def bounds(self) -> np.ndarray:
        """(2, 3) float64 axis-aligned bounds [[xmin, ymin, zmin], [xmax, ymax, zmax]] [m]."""
        return np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)])


#: Largest vertex coordinate accepted [m]: a terrain is in a local metric frame (ENU around
#: its origin); beyond this a coordinate is an error, and sums of such would overflow.
MAX_COORDINATE_M = 1.0e7


def make_mesh(
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    frame: Frame | None = None,
    source: str = "<memory>",
) -> Mesh:
    """Validate arrays and build a :class:`Mesh`.

    Parameters
    ----------
    vertices : (V, 3) array_like of float
        Vertex positions [m]; must be finite.
    faces : (F, 3) array_like of int
        Triangle vertex indices into ``vertices``; every face must have exactly 3 corners.
    frame : Frame, optional
        Geodetic anchoring; unknown if omitted.
    source : str
        Name used in error messages.

    Raises
    ------
    UserError
        If the mesh is empty, faces are not triangles, indices are out of range or any vertex
        coordinate is NaN/inf.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise UserError(f"{source}: vertices must be an (N, 3) array, got shape {v.shape}")
    if f.size == 0 or v.shape[0] == 0:
        raise UserError(f"{source}: mesh is empty (no triangles)")
    if f.ndim != 2 or f.shape[1] != 3:
        width = f.shape[1] if f.ndim == 2 else "mixed"
        raise UserError(f"{source}: faces must be triangles, got faces with {width} corners")
    if not np.issubdtype(f.dtype, np.integer):
        raise UserError(f"{source}: face indices must be integers, got {f.dtype}")
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        raise UserError(
            f"{source}: {int(bad.sum())} vertices have NaN/inf coordinates "
            f"(first at index {int(np.flatnonzero(bad)[0])})"
        )
    far = np.abs(v).max(axis=1) > MAX_COORDINATE_M
    if far.any():
        raise UserError(
            f"{source}: {int(far.sum())} vertices lie beyond {MAX_COORDINATE_M:,.0f} m of the "
            f"origin (first at index {int(np.flatnonzero(far)[0])}): not a local metric frame")
    if f.min() < 0 or f.max() >= v.shape[0]:
        raise UserError(
            f"{source}: face indices out of range [0, {v.shape[0]}) (min {f.min()}, max {f.max()})"
        )
    return Mesh(v, f.astype(np.int64), frame or Frame(), source)

"""Top-view figure of obstacle maps, Voronoi roadmaps and routes (the paper's Figs 13 and 16)."""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")  # files only; never needs a display
import matplotlib.pyplot as plt
import numpy as np
import shapely
from matplotlib.collections import LineCollection, PolyCollection

from companion.files import atomic_path
from companion.planner.obstacles import ObstacleMap
from companion.planner.roadmap import Roadmap


def _polygons(geom) -> list[np.ndarray]:
    return [np.asarray(p.exterior.coords)[:, :2] for p in shapely.get_parts(geom)
            if isinstance(p, shapely.Polygon) and not p.is_empty]


def plot_maps(path: str | os.PathLike, panels: list[tuple[ObstacleMap, Roadmap, list]],
              title: str = "") -> None:
    """Write a PNG with one panel per map: footprints, inflated obstacles, roadmap, routes.

    ``panels`` holds (obstacle map, roadmap, [(label, (K, 2+) waypoints), ...]).
    """
    n = max(len(panels), 1)
    fig, axes = plt.subplots(1, n, figsize=(7 * n, 5.5), squeeze=False)
    for ax, (omap, roadmap, routes) in zip(axes[0], panels, strict=False):
        ax.add_collection(PolyCollection(_polygons(omap.obstacles), facecolor="0.85",
                                         edgecolor="none"))
        ax.add_collection(PolyCollection(_polygons(omap.footprints), facecolor="0.45",
                                         edgecolor="none"))
        seg = roadmap.vertices[roadmap.edges]
        ax.add_collection(LineCollection(seg, colors="tab:red", linewidths=0.4))
        for label, wp in routes:
            wp = np.asarray(wp)
            ax.plot(wp[:, 0], wp[:, 1], "-", color="tab:blue", lw=1.6)
            ax.plot(wp[0, 0], wp[0, 1], "o", color="tab:green", ms=5)
            ax.plot(wp[-1, 0], wp[-1, 1], "s", color="tab:purple", ms=5)
            ax.annotate(label, wp[0, :2], fontsize=7, xytext=(3, 3), textcoords="offset points")
        (x0, y0), (x1, y1) = omap.bounds
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal")
        ax.set_title(f"{omap.altitude:g} m: obstacles (grey), roadmap (red), routes (blue)",
                     fontsize=9)
        ax.set_xlabel("x east [m]")
        ax.set_ylabel("y north [m]")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    try:
        with atomic_path(path, suffix=".png") as tmp:
            fig.savefig(tmp, dpi=110)
    finally:
        plt.close(fig)

"""Geodetic positions of the whole fleet, converted once per physics step.

Telemetry asks for lat/lon/alt one vehicle and one message at a time (GLOBAL_POSITION_INT,
GPS_RAW_INT); pymap3d's scalar ENU->geodetic conversion costs ~0.4 ms a call, which was the
largest single cost of the simulator loop (cProfile, 120 vehicles: 3.7 s of 10 s). One
vectorised conversion of all N positions per step costs about as much as two scalar calls.
"""

from __future__ import annotations

import numpy as np

from companion.mavlink.geo import GeoFrame


class StepGeo:
    """A :class:`GeoFrame` stand-in for the telemetry builders (:mod:`simulator.mavlink.downlink`)
    whose ``enu_to_geodetic`` answers from one vectorised conversion of ``state[:, :3]``
    (ENU [m]) made at the first call after :meth:`invalidate`.

    Answers are looked up by the exact (x, y, z) floats asked for: a position that is not a
    current row of ``state`` (moved since, or any other point) falls back to the exact scalar
    conversion, so a stale answer cannot be served.
    """

    def __init__(self, geo: GeoFrame, state: np.ndarray) -> None:
        self.geo = geo
        self.state = state  # (N, >=3) array, updated in place by the physics [m]
        self.alt0 = geo.alt0
        self.lat0 = geo.lat0
        self.lon0 = geo.lon0
        self._table: dict[tuple[float, float, float], tuple[float, float, float]] | None = None

    def invalidate(self) -> None:
        """The positions moved: convert again at the next lookup."""
        self._table = None

    def _build(self) -> dict:
        p = self.state[:, :3]
        lat, lon, alt = self.geo.enu_to_geodetic(p[:, 0], p[:, 1], p[:, 2])
        keys = map(tuple, p.tolist())
        return dict(zip(keys, zip(lat.tolist(), lon.tolist(), alt.tolist(), strict=True),
                        strict=True))

    def enu_to_geodetic(self, x, y, z):
        """As :meth:`GeoFrame.enu_to_geodetic` for one point: (lat [deg], lon [deg],
        alt [m AMSL]) floats."""
        if np.ndim(x) or np.ndim(y) or np.ndim(z):
            return self.geo.enu_to_geodetic(x, y, z)
        if self._table is None:
            self._table = self._build()
        hit = self._table.get((float(x), float(y), float(z)))
        return hit if hit is not None else self.geo.enu_to_geodetic(x, y, z)

    def __getattr__(self, name):  # anything else a builder may read from a GeoFrame
        return getattr(self.geo, name)

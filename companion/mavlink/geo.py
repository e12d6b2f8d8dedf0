"""Geodesy and frame conventions at the MAVLink edge (pure functions, no state).

The domain works in a local ENU frame (x east, y north, z up [m]) with compass heading psi
(clockwise from north [rad]), see :mod:`companion.model`. MAVLink works in WGS84 lat/lon, NED
vectors and NED yaw. NED yaw is the compass heading, so headings need only wrapping and unit
changes; vectors swap x/y and negate z.

Altitudes: ``alt_amsl`` here is the WGS84 ellipsoidal height; the geoid undulation is
ignored (it is constant to centimetres over a city and the simulator has no geoid model), so it
is reported as AMSL on the wire.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from pyproj import Transformer

from companion import checks

if TYPE_CHECKING:
    from companion.terrain.mesh import Frame

# Midtown Manhattan (Herald Square): the origin when a mesh carries no geodetic anchor.
DEFAULT_LAT = 40.7475
DEFAULT_LON = -73.9885

HDG_UNKNOWN = 65535  # GLOBAL_POSITION_INT.hdg / GPS_RAW_INT.cog "unknown" (UINT16_MAX)

_TWO_PI = 2.0 * math.pi


def _out(value: np.ndarray, scalar: bool) -> float | np.ndarray:
    return float(value) if scalar else np.asarray(value)


@functools.lru_cache(maxsize=64)
def _aeqd(lat0: float, lon0: float) -> Transformer:
    """lon/lat [deg] -> azimuthal equidistant x/y [m] about (lat0, lon0), WGS84 geodesic."""
    return Transformer.from_crs(
        "EPSG:4326", f"+proj=aeqd +lat_0={lat0!r} +lon_0={lon0!r} +ellps=WGS84 +units=m",
        always_xy=True)


@dataclass(frozen=True)
class GeoFrame:
    """Local frame anchored at a geodetic origin: x east, y north, z up [m].

    Attributes
    ----------
    lat0, lon0 : float
        Geodetic origin of the local frame [deg], WGS84.
    alt0 : float
        Altitude of the local ``z = 0`` level [m AMSL].

    Notes
    -----
    x, y are the azimuthal equidistant projection about the origin on the WGS84 ellipsoid
    (PROJ ``aeqd``, geodesic: the distance and bearing from the origin are exact at any
    range), and z is the height above ``alt0``: a constant ``z`` is a constant altitude at
    any distance. Within 2 km of the origin this differs from pymap3d's ENU tangent plane by
    under 4 cm horizontally and 0.32 m in height. (A tangent plane,
    pymap3d's ENU, puts a point 100 km away at 100 m altitude 685 m below its z = 0, and the
    antipode 12,700 km below: a far target would read as a dive.)
    """

    lat0: float
    lon0: float
    alt0: float = 0.0

    def __post_init__(self) -> None:
        checks.in_range("geo.lat0", self.lat0, -90.0, 90.0, "deg")
        checks.in_range("geo.lon0", self.lon0, -180.0, 180.0, "deg")
        checks.number("geo.alt0", self.alt0)

    @classmethod
    def from_frame(cls, frame: Frame, default_lat: float = DEFAULT_LAT,
                   default_lon: float = DEFAULT_LON, alt0: float = 0.0) -> GeoFrame:
        """Anchor at a mesh :class:`~companion.terrain.mesh.Frame` origin when it is known.

        Parameters
        ----------
        frame : Frame
            Mesh frame; its ``lat0``/``lon0`` [deg] are used unless either is NaN.
        default_lat, default_lon : float
            Origin [deg] for frames without a geodetic anchor (procedural cities).
        alt0 : float
            Altitude of local ``z = 0`` [m AMSL].
        """
        if math.isnan(frame.lat0) or math.isnan(frame.lon0):
            return cls(float(default_lat), float(default_lon), float(alt0))
        return cls(float(frame.lat0), float(frame.lon0), float(alt0))

    def enu_to_geodetic(self, x, y, z):
        """Local ENU [m] to geodetic coordinates.

        Parameters
        ----------
        x, y, z : float or array_like
            East, north, up [m] (broadcast together).

        Returns
        -------
        lat, lon : float or ndarray
            [deg], WGS84.
        alt : float or ndarray
            [m AMSL] (ellipsoidal height, see module notes).
        """
        scalar = np.ndim(x) == 0 and np.ndim(y) == 0 and np.ndim(z) == 0
        x, y, z = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float),
                                      np.asarray(z, dtype=float))
        lon, lat = _aeqd(self.lat0, self.lon0).transform(x, y, direction="INVERSE")
        alt = z + self.alt0
        return _out(lat, scalar), _out(lon, scalar), _out(alt, scalar)

    def geodetic_to_enu(self, lat, lon, alt):
        """Geodetic coordinates to local ENU.

        Parameters
        ----------
        lat, lon : float or array_like
            [deg], WGS84.
        alt : float or array_like
            [m AMSL].

        Returns
        -------
        x, y, z : float or ndarray
            East, north, up [m].
        """
        scalar = np.ndim(lat) == 0 and np.ndim(lon) == 0 and np.ndim(alt) == 0
        lat, lon, alt = np.broadcast_arrays(np.asarray(lat, dtype=float),
                                            np.asarray(lon, dtype=float),
                                            np.asarray(alt, dtype=float))
        x, y = _aeqd(self.lat0, self.lon0).transform(lon, lat)
        z = alt - self.alt0
        return _out(x, scalar), _out(y, scalar), _out(z, scalar)


# --- vectors ---------------------------------------------------------------------------------

def enu_to_ned(v) -> np.ndarray:
    """ENU (..., 3) vectors to NED: (e, n, u) -> (n, e, -u). Its own inverse up to naming."""
    v = np.asarray(v, dtype=float)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def ned_to_enu(v) -> np.ndarray:
    """NED (..., 3) vectors to ENU: (n, e, d) -> (e, n, -d)."""
    v = np.asarray(v, dtype=float)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def body_to_enu(v_body, heading: float) -> np.ndarray:
    """Rotate a heading-aligned body vector (forward, right, down) [any unit] to ENU.

    Only the heading is applied (ArduPilot ``rotate_body_frame_to_NE``): forward/right turn with
    the compass heading ``heading`` [rad], down stays down.
    """
    f, r, d = (float(c) for c in np.asarray(v_body, dtype=float).reshape(3))
    s, c = math.sin(heading), math.cos(heading)
    north = f * c - r * s
    east = f * s + r * c
    return np.array([east, north, -d])


# --- headings --------------------------------------------------------------------------------

def wrap_pi(angle):
    """Wrap an angle [rad] (float or array) to [-pi, pi)."""
    a = (np.asarray(angle, dtype=float) + math.pi) % _TWO_PI - math.pi
    a = np.where(a >= math.pi, a - _TWO_PI, a)  # float % may round up to exactly 2 pi
    return float(a) if a.ndim == 0 else a


def heading_to_yaw(psi):
    """Compass heading [rad] to MAVLink NED yaw [rad] in [-pi, pi) (same angle, wrapped)."""
    return wrap_pi(psi)


def heading_to_cdeg(psi: float) -> int:
    """Compass heading [rad] to centidegrees 0..35999; non-finite -> 65535 (unknown)."""
    if not math.isfinite(psi):
        return HDG_UNKNOWN
    return round(math.degrees(psi) % 360.0 * 100.0) % 36000


# --- integer geodetic encoding ---------------------------------------------------------------

def deg_to_e7(deg: float) -> int:
    """Degrees to MAVLink degE7 integer (rounded)."""
    return round(deg * 1e7)


def e7_to_deg(value: int) -> float:
    """MAVLink degE7 integer to degrees."""
    return value / 1e7


def valid_latlon(lat: float, lon: float) -> bool:
    """True for finite lat in [-90, 90] and lon in [-180, 180] [deg]."""
    return (math.isfinite(lat) and math.isfinite(lon)
            and -90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0)

"""The mission file's schema (version 1): pydantic models of the fleet, its defaults, the
avoidance, companion and traffic sections, with the physical bounds every value is checked
against. Frame: the terrain's local ENU; metres, seconds, m/s."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    StrictFloat,
    StrictInt,
    ValidationInfo,
    field_validator,
    model_validator,
)
from pydantic_core import PydanticCustomError

from companion.documents import show
from companion.mavlink.endpoints import check_endpoint, check_gcs
from companion.vehicles import VehicleClass, load_vehicle_classes

if TYPE_CHECKING:
    pass


#: The mission file format version this module reads.
MISSION_VERSION = 1


def _as_xy(value: Any) -> tuple[float, float]:
    """Check a coordinate pair ``[x, y]``: two finite numbers [m]."""
    ok = isinstance(value, list | tuple) and len(value) == 2
    if not ok or any(isinstance(c, bool) or not isinstance(c, int | float) for c in value):
        raise ValueError(f"must be 2 numbers [x, y] in metres (got {show(value)})")
    if not all(math.isfinite(c) for c in value):
        raise ValueError(f"must be finite numbers (got {show(value)})")
    return float(value[0]), float(value[1])


#: A MAVLink endpoint as pymavlink spells it.
URL = Annotated[str, BeforeValidator(check_endpoint)]

#: A horizontal position (x, y) in the local ENU frame [m].
XY = Annotated[tuple[float, float], BeforeValidator(_as_xy)]
_Positive = Annotated[StrictFloat, Field(gt=0)]

# Physical bounds of the numeric fields (README, Missions): a value beyond them is a typo or a
# hostile file, and flying it gives wrong answers (a climb added to 1e308 m changes nothing).
#: Highest mission altitude above the ground [m].
MAX_ALTITUDE_M = 5000.0
#: Largest exclusion radius [m].
MAX_RADIUS_M = 200.0
#: Fastest cruise speed [m/s] (the vehicle class's limits apply too).
MAX_SPEED_MPS = 150.0
#: Latest departure, and longest flight or link timeout [s] (a day).
MAX_TIME_S = 86400.0
_Altitude = Annotated[StrictFloat, Field(gt=0, le=MAX_ALTITUDE_M)]
_Radius = Annotated[StrictFloat, Field(gt=0, le=MAX_RADIUS_M)]
_Speed = Annotated[StrictFloat, Field(gt=0, le=MAX_SPEED_MPS)]
_Seconds = Annotated[StrictFloat, Field(gt=0, le=MAX_TIME_S)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


def _classes(info: ValidationInfo) -> dict[str, VehicleClass]:
    """Vehicle classes from the validation context ``{"classes": ...}``, else the shipped file."""
    ctx = info.context if isinstance(info.context, dict) else {}
    return ctx["classes"] if "classes" in ctx else load_vehicle_classes()


class _VehicleChecks(_Model):
    """Checks shared by :class:`Defaults` and :class:`VehicleSpec` (class before speed)."""

    @field_validator("vehicle_class", check_fields=False)
    @classmethod
    def _known_class(cls, name: str | None, info: ValidationInfo) -> str | None:
        known = _classes(info)
        if name is not None and name not in known:
            raise ValueError(f"unknown vehicle class {name!r} (known: {', '.join(sorted(known))})")
        return name

    @field_validator("cruise_speed_mps", check_fields=False)
    @classmethod
    def _speed_in_limits(cls, v: float | None, info: ValidationInfo) -> float | None:
        vc = _classes(info).get(info.data.get("vehicle_class") or "")
        if v is not None and vc is not None and not vc.v_min <= v <= vc.v_max:
            raise ValueError(f"must be within [{vc.v_min:g}, {vc.v_max:g}] m/s for vehicle "
                             f"class {vc.name!r} (got {v:g})")
        return v


class Defaults(_VehicleChecks):
    """Fallbacks for the same-named fields a vehicle entry leaves out (same units and checks)."""

    vehicle_class: str | None = None
    cruise_speed_mps: _Speed | None = None
    exclusion_radius_m: _Radius | None = None
    altitude_m: _Altitude | None = None


class VehicleSpec(_VehicleChecks):
    """One UAV of the fleet, defaults applied.

    Attributes
    ----------
    id : str
        Unique, non-empty name.
    vehicle_class : str
        A key of :func:`companion.vehicles.load_vehicle_classes`.
    start : (float, float)
        Take-off position (x, y) [m]; the vehicle starts there at ``altitude_m``.
    goal, waypoints : (float, float) or None, tuple of (float, float) or None
        Exactly one: the destination, or the explicit route after ``start`` ending at the goal
        (x, y) [m].
    altitude_m, cruise_speed_mps, exclusion_radius_m, departure_s : float
        Mission altitude z [m] (> 0), cruise speed [m/s] (within the class's [v_min, v_max]),
        exclusion-sphere radius [m] (> 0) and take-off time after mission start [s] (>= 0).
    sysid : int or None
        MAVLink system id (1-255, unique); None = position in the list + 1.
    connect : str or None
        The vehicle's MAVLink endpoint for ``skylane companion`` (``--connect`` overrides).
    """

    # an id names files (``plan --export-plan DIR`` writes DIR/<id>.plan, logs name vehicles):
    # letters, digits, '.', '_' and '-', not starting with '.', so it never leaves DIR
    id: Annotated[str, Field(min_length=1, max_length=64,
                             pattern=r"^[A-Za-z0-9_-][A-Za-z0-9._-]*$")]
    vehicle_class: str
    start: XY
    goal: XY | None = None
    waypoints: tuple[XY, ...] | None = None
    altitude_m: _Altitude
    cruise_speed_mps: _Speed
    exclusion_radius_m: _Radius
    departure_s: Annotated[StrictFloat, Field(ge=0, le=MAX_TIME_S)] = 0.0
    sysid: Annotated[StrictInt, Field(ge=1, le=255)] | None = None
    connect: URL | None = None

    @model_validator(mode="after")
    def _one_destination(self) -> VehicleSpec:
        if (self.goal is None) == (self.waypoints is None):
            got = "both" if self.goal is not None else "neither"
            raise ValueError(f"give exactly one of goal or waypoints (got {got})")
        if self.waypoints == ():
            raise _located(("waypoints",), "must list at least one point [x, y]")
        route = self.route  # built once: the property makes a new tuple per call
        for k in range(1, len(route)):
            if math.dist(route[k - 1], route[k]) < 1e-3:
                where = ("goal",) if self.waypoints is None else ("waypoints", k - 1)
                raise _located(where, "repeats the previous route point (zero-length leg)")
        return self

    @property
    def route(self) -> tuple[tuple[float, float], ...]:
        """Horizontal route (x, y) [m]: ``start``, then ``goal`` or every waypoint."""
        return (self.start, *((self.goal,) if self.waypoints is None else self.waypoints))

    @property
    def final_goal(self) -> tuple[float, float]:
        """Where the route ends (x, y) [m]: ``goal`` or the last waypoint."""
        return self.route[-1]


class AvoidanceSpec(_Model):
    """Optional ``avoidance:`` section: how the fleet resolves predicted conflicts.

    Attributes
    ----------
    enabled : bool
    manoeuvres : list of "vertical", "horizontal", "speed"
        Allowed manoeuvre kinds (default vertical only, as the paper's Monte Carlo).
    fallback : list of "vertical", "horizontal", "speed"
        Kinds added for a cluster the manoeuvres leave without a conflict-free sequence
        (``AvoidanceConfig.fallback``; default none, as the paper).
    mode : "decoupled" or "reorder"
        Fixed-priority decoupled resolution (paper) or with priority reordering on failure.
    horizon_s, cycle_s : float
        Prediction horizon t_hor [s, 1-300] and cycle period [s, at most 60].
    """

    enabled: bool = True
    manoeuvres: Annotated[tuple[Literal["vertical", "horizontal", "speed"], ...],
                          Field(min_length=1)] = ("vertical",)
    fallback: tuple[Literal["vertical", "horizontal", "speed"], ...] = ()
    mode: Literal["decoupled", "reorder"] = "reorder"
    horizon_s: Annotated[StrictFloat, Field(ge=1.0, le=300.0)] = 20.0
    cycle_s: Annotated[StrictFloat, Field(gt=0, le=60.0)] = 1.0

    def config(self):
        """The :class:`companion.avoidance.config.AvoidanceConfig` this section describes."""
        from companion.avoidance.config import AvoidanceConfig

        return AvoidanceConfig(enabled=self.enabled, manoeuvres=tuple(self.manoeuvres),
                               fallback=tuple(self.fallback), mode=self.mode,
                               horizon_s=self.horizon_s, cycle_s=self.cycle_s)


class CompanionSpec(_Model):
    """Optional ``companion:`` section: how ``skylane companion`` runs this mission.

    Attributes
    ----------
    gcs : str or None
        ``udp:HOST:PORT`` ground station the vehicle traffic is forwarded to.
    link_timeout_s : float
        Silence after which a vehicle's link counts as lost [s].
    timeout_s : float
        Wall-clock limit of the whole flight [s].
    design_wind_mps : float
        The wind a plane's departure is planned for [m/s, 0-30]: its climb-out and the turn
        onto its route are also flown in this wind from 8 directions
        (:func:`companion.planner.departures.plan_departures`; the mission gives no
        forecast, and a tailwind carries a wing far past its climb-out before the turn comes
        round). 0: still air.
    """

    gcs: Annotated[str, BeforeValidator(check_gcs)] | None = None
    link_timeout_s: _Seconds = 3.0
    timeout_s: _Seconds = 3600.0
    design_wind_mps: Annotated[StrictFloat, Field(ge=0, le=30)] = 5.0


class TrafficSpec(_Model):
    """One aircraft of the optional ``traffic:`` list: uncontrolled traffic the bundled
    simulator flies and its vehicles report by ADS-B (ADSB_VEHICLE). The companion is never
    told of it: it sees the aircraft only as the ADS-B reports it receives.

    Attributes
    ----------
    id : str
        Its callsign (at most 8 characters, as ADS-B carries).
    icao : int
        24-bit ICAO address (default: 0xA00000 + its index).
    start : (x, y)
        Where it is at ``appear_s`` [m, local ENU].
    altitude_m : float
        Its height above the ground [m], held.
    heading_deg : float
        Course at ``appear_s``, clockwise from north [deg].
    speed_mps : float
        Ground speed [m/s].
    turn_rate_dps : float
        Constant turn rate, clockwise positive [deg/s] (0: straight).
    appear_s : float
        Simulator time at which it appears [s]; it flies from then on.
    radius_m : float
        Its exclusion radius for ground truth (losses of separation) [m].
    """

    id: Annotated[str, Field(min_length=1, max_length=8, pattern=r"^[A-Za-z0-9-]+$")]
    icao: Annotated[StrictInt, Field(ge=1, le=0xFFFFFF)] | None = None
    start: XY
    altitude_m: Annotated[StrictFloat, Field(gt=0, le=5000)]
    heading_deg: Annotated[StrictFloat, Field(ge=-360, le=360)] = 0.0
    speed_mps: Annotated[StrictFloat, Field(ge=0, le=150)]
    turn_rate_dps: Annotated[StrictFloat, Field(ge=-30, le=30)] = 0.0
    appear_s: Annotated[StrictFloat, Field(ge=0)] = 0.0
    radius_m: Annotated[StrictFloat, Field(gt=0, le=200)] = 5.0


class Mission(_Model):
    """A validated mission file.

    Attributes
    ----------
    version : int
        File format version; only :data:`MISSION_VERSION` is read.
    name : str or None
        Free-form label.
    seed : int
        Seed (>= 0) of everything random in a run.
    terrain : str or None
        Terrain file (relative to the mission file's directory); None = embedded default city.
    defaults : Defaults or None
        Vehicle-field fallbacks, already merged into ``vehicles``.
    vehicles : tuple of VehicleSpec
        The fleet: at least one vehicle, unique ids.
    avoidance : AvoidanceSpec
        Collision avoidance settings (on, vertical manoeuvres, reorder mode by default).
    companion : CompanionSpec
        Endpoints and link settings of the MAVLink companion.
    traffic : tuple of TrafficSpec
        Uncontrolled aircraft for the simulator (seen by the companion only by ADS-B).
    """

    version: int
    name: str | None = None
    seed: Annotated[StrictInt, Field(ge=0)] = 0
    terrain: Annotated[str, Field(min_length=1)] | None = None
    defaults: Defaults | None = None
    vehicles: tuple[VehicleSpec, ...]
    avoidance: AvoidanceSpec = AvoidanceSpec()
    companion: CompanionSpec = CompanionSpec()
    traffic: tuple[TrafficSpec, ...] = ()

    @model_validator(mode="before")
    @classmethod
    def _apply_defaults(cls, data: Any) -> Any:
        defaults = data.get("defaults") if isinstance(data, dict) else None
        if not isinstance(defaults, dict) or not isinstance(data.get("vehicles"), list | tuple):
            return data
        fallback = {k: v for k, v in defaults.items() if k in Defaults.model_fields}
        merged = [{**fallback, **v} if isinstance(v, dict) else v for v in data["vehicles"]]
        return {**data, "vehicles": merged}

    @field_validator("version", mode="before")
    @classmethod
    def _known_version(cls, v: Any) -> int:
        return _check_version(v)

    @field_validator("vehicles")
    @classmethod
    def _unique_ids(cls, vehicles: tuple[VehicleSpec, ...]) -> tuple[VehicleSpec, ...]:
        if not vehicles:
            raise ValueError("must list at least one vehicle")
        first: dict[str, int] = {}
        for i, v in enumerate(vehicles):  # as file names, ids differing only in case collide
            if v.id.lower() in first:
                raise _located((i, "id"), f"duplicate id {v.id!r} (also vehicles"
                                          f"[{first[v.id.lower()]}]; ids are compared "
                                          "ignoring case)")
            first[v.id.lower()] = i
        taken: dict[int, int] = {}
        for i, v in enumerate(vehicles):
            sysid = v.sysid if v.sysid is not None else i + 1
            if sysid in taken:
                raise _located((i, "sysid"), f"duplicate MAVLink system id {sysid} (also "
                                             f"vehicles[{taken[sysid]}])")
            taken[sysid] = i
        return vehicles

    @property
    def sysids(self) -> list[int]:
        """MAVLink system id of each vehicle, in order."""
        return [v.sysid if v.sysid is not None else i + 1 for i, v in enumerate(self.vehicles)]

    def resolved_terrain(self, mission_path: str | os.PathLike) -> Path | None:
        """Terrain file path, a relative one taken from ``mission_path``'s directory; None for
        the embedded default city."""
        if self.terrain is None:
            return None
        return _beside(mission_path, self.terrain)


def _beside(mission_path: str | os.PathLike, ref: str) -> Path:
    """``ref`` (a file named in a mission) as a path: absolute as given, else relative to the
    mission file's directory. That directory is resolved, so a ``..`` in ``ref`` means the same
    to every reader (the OS follows a symlinked directory's ``..`` physically; path-normalising
    libraries such as trimesh would otherwise cancel it lexically): the repository's
    ``missions/`` is a symlink into the package."""
    p = Path(ref).expanduser()
    return p if p.is_absolute() else Path(mission_path).parent.resolve() / p


def _check_version(v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v != MISSION_VERSION:
        raise ValueError(f"unsupported mission version {show(v)} "
                         f"(this version of Skylane reads version {MISSION_VERSION})")
    return MISSION_VERSION


def _located(sub_loc: tuple[str | int, ...], message: str) -> PydanticCustomError:
    """A validator error whose field path is the validator's ``loc`` extended by ``sub_loc``."""
    return PydanticCustomError("located", "{message}", {"message": message, "sub_loc": sub_loc})




def json_schema() -> dict:
    """The mission file's JSON Schema (draft 2020-12), as pydantic derives it from
    :class:`Mission`, except that a vehicle field ``defaults`` may give is not required of
    each vehicle (the file is read with the defaults applied first). The checks a schema
    cannot express (class-dependent speed limits, unique ids, terrain clearance) are made
    when a file is loaded."""
    doc = Mission.model_json_schema()
    vehicle = doc["$defs"]["VehicleSpec"]
    inherited = set(Defaults.model_fields)
    vehicle["required"] = [k for k in vehicle.get("required", []) if k not in inherited]
    return {"$schema": "https://json-schema.org/draft/2020-12/schema",
            "$id": f"https://skylane.invalid/mission-v{MISSION_VERSION}.schema.json", **doc}

"""What the autonomy reads and reports (:mod:`companion.autonomy`): the fleet estimate it
steps on, the references it returns, the record of each cycle, the intents as of a cycle,
and its counters. Plain data, struct-of-arrays over N vehicles."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from companion.avoidance.prediction import Intent
from companion.avoidance.traffic import Traffic
from companion.routes import Routes

#: No vehicles (a read-only empty index array).
EMPTY_INDEX = np.zeros(0, dtype=np.int64)
EMPTY_INDEX.flags.writeable = False


@dataclass(frozen=True)
class FleetEstimate:
    """What the companion knows of the fleet at time t (struct-of-arrays over N vehicles).

    Attributes
    ----------
    t : float
        Simulated (or vehicle) time [s].
    state : (N, 7) float64
        Estimated model states (see :mod:`companion.model`).
    leg : (N,) int64
        Current route leg of each vehicle (its current mission item).
    airborne : (N,) bool
        Vehicles flying their mission now (departed, not arrived, not lost).
    params : (N, 8) float64 or None
        Identified model parameters (:mod:`companion.identification`); None: the routes'
        class parameters.
    wind : (N, 3) float64 or None
        Wind drifting each vehicle in prediction, ENU [m/s]; ``state`` is then against the
        air (:func:`companion.identification.air_state`). None: still air.
    margin : (N,) float64 or None
        Extra conflict margin per vehicle from its tracking error [m], added to its radius
        for UAV-UAV separation (not against the terrain: a city street is narrower than a
        plane's tracking spread, and terrain clearance is the route planner's margin).
    traffic : Traffic or None
        Aircraft it does not control (released vehicles, ADS-B reports) at time t: every
        airborne vehicle keeps clear of their predicted paths; they never manoeuvre.
    """

    t: float
    state: np.ndarray
    leg: np.ndarray
    airborne: np.ndarray
    traffic: Traffic | None = None
    params: np.ndarray | None = None
    wind: np.ndarray | None = None
    margin: np.ndarray | None = None

    def model(self, routes: Routes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(N, 8) params, (N, 3) wind and (N,) radius [m] prediction and detection use."""
        n = len(routes)
        params = routes.params if self.params is None else self.params
        wind = np.zeros((n, 3)) if self.wind is None else self.wind
        radius = routes.radius if self.margin is None else routes.radius + self.margin
        return params, wind, radius


@dataclass(frozen=True)
class References:
    """Per-vehicle guidance references, (N,) each: altitude [m], speed [m/s], lateral route
    offset [m] (right positive)."""

    altitude: np.ndarray
    speed: np.ndarray
    lateral_offset: np.ndarray


@dataclass(frozen=True)
class CycleRecord:
    """What one prediction/detection/resolution cycle saw and did (read-only, for telemetry).

    Vehicle indices are global (rows of the routes). Predicted sample k is at t + k dt.

    Attributes
    ----------
    t : float
        Cycle time [s].
    dt : float
        Prediction step [s].
    vehicles : (n,) int64
        Airborne vehicles the cycle predicted.
    predicted : (n, K + 1, 3) float64
        Their predicted trajectories before resolution (current intents) [m]; NaN where a
        vehicle has left the airspace (arrived). Do not modify.
    conflicts : (M, 2) int64
        Predicted UAV-UAV conflict pairs (i < j).
    conflict_step : (M,) int64
        First predicted sample interval of each conflict (time t + step dt).
    terrain : (L,) int64
        Vehicles with a predicted terrain conflict; ``terrain_step`` (L,) its first interval.
    terrain_step : (L,) int64
    replanned : (m,) int64
        Vehicles whose intent (manoeuvre segments) the resolution changed this cycle.
    replanned_traj : (m, K + 1, 3) float64
        Their trajectories under the new intent [m].
    failed : (f,) int64
        Vehicles left without a conflict-free sequence this cycle.
    events : tuple of (t, kind, vehicles, text)
        ``kind`` in "activation", "failure", "reorder"; ``vehicles`` a tuple of global indices.
    traffic : (T,) int64
        Vehicles with a predicted conflict with non-cooperative traffic.
    traffic_predicted : (M, K + 1, 3) float64
        The non-cooperative traffic's predicted paths [m].
    """

    t: float
    dt: float
    vehicles: np.ndarray
    predicted: np.ndarray
    conflicts: np.ndarray
    conflict_step: np.ndarray
    terrain: np.ndarray
    terrain_step: np.ndarray
    replanned: np.ndarray
    replanned_traj: np.ndarray
    failed: np.ndarray
    events: tuple[tuple[float, str, tuple[int, ...], str], ...] = ()
    traffic: np.ndarray = field(default_factory=lambda: EMPTY_INDEX)
    traffic_predicted: np.ndarray = field(default_factory=lambda: np.zeros((0, 1, 3)))


@dataclass(frozen=True)
class IntentSnapshot:
    """The fleet's intents (routes + manoeuvre segments) as of one cycle; ``end`` [s] is the
    latest end of any manoeuvre segment."""

    routes: Routes
    intent: Intent
    end: float

    def manoeuvring(self, t: float) -> np.ndarray:
        """(N,) bool: vehicles with an avoidance manoeuvre in force at time t or later."""
        if t >= self.end:
            return np.zeros(len(self.routes), dtype=bool)
        return self.intent.active(t)

    def references(self, t: float) -> References:
        """(N,) altitude, speed and lateral-offset references in force at time t [s]."""
        dh, dl, dv = self.intent.offsets(t)
        return References(self.routes.altitude + dh, self.routes.cruise_speed + dv, dl)


@dataclass
class AvoidanceStats:
    """Counters of the paper's eq 13 and more.

    activations : clusters resolved (one per cluster and cycle a predicted conflict triggers)
    failures : activations whose chosen resolution left a vehicle without a conflict-free
        sequence (eq 13's numerator, in the configured mode)
    decoupled_failures : activations the fixed-priority pass alone could not solve (the
        paper-faithful count, recorded in either mode)
    vehicle_failures : vehicles without a conflict-free sequence (chosen resolution)
    vehicle_resolutions : vehicles resolved, summed over activations (the per-UAV
        denominator: a cluster of k counts k)
    orders_tried : priority orders evaluated in total
    cycles : prediction cycles run
    failed_vehicles : vehicle indices that were left without a conflict-free sequence at
        least once
    seconds : time per phase when a clock was injected ("prediction", "detection",
        "resolution")
    """

    activations: int = 0
    failures: int = 0
    decoupled_failures: int = 0
    vehicle_failures: int = 0
    vehicle_resolutions: int = 0
    orders_tried: int = 0
    cycles: int = 0
    failed_vehicles: set = field(default_factory=set)
    seconds: dict = field(default_factory=lambda: {"prediction": 0.0, "detection": 0.0,
                                                   "resolution": 0.0})


__all__ = ["EMPTY_INDEX", "AvoidanceStats", "CycleRecord", "FleetEstimate", "IntentSnapshot",
           "References"]

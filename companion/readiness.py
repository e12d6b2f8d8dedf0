"""Readiness before flight: every compiled kernel the flight will call is loaded (from numba's
cache) or compiled before the first vehicle is armed, and a count proves that nothing compiles
later.

Numba compiles a kernel the first time it is called with a new type signature. On a fresh
machine (an empty cache) that takes seconds per kernel; inside the link loop it would stall the
heartbeat and the setpoints past the vehicles' failsafe. :func:`warm_up` therefore flies the
companion's own code paths once, off-line, on a synthetic encounter built from the mission's
real arrays (same dtypes, layouts and dimensions as in flight): prediction with and without
reuse, UAV-UAV and UAV-terrain detection, a resolution that has to search, route following,
the look-ahead targets and the arrival geometry (landing column, holding circle, climb check).

:func:`kernel_signatures` counts the signatures each kernel holds; comparing the count at
``ready`` with the count at the end of the flight gives the kernels first used in flight
(compiled *or* loaded from the cache): that number must be zero.
"""

from __future__ import annotations

import gc
import sys
from collections.abc import Callable

import numpy as np

from companion import arrival, guidance, model
from companion.autonomy import Autonomy
from companion.avoidance.config import AvoidanceConfig
from companion.avoidance.traffic import Traffic
from companion.control import ControlInput, control_step
from companion.estimation import FleetEstimator
from companion.routes import Routes

#: Separation of the synthetic head-on pair at the start of the warm-up [m].
WARM_GAP_M = 160.0


def kernel_signatures() -> dict[str, int]:
    """{qualified kernel name: compiled signatures it holds} over the loaded ``companion``
    modules (numba dispatchers only)."""
    from numba.core.registry import CPUDispatcher

    out: dict[str, int] = {}
    for name, module in list(sys.modules.items()):
        if not (name == "companion" or name.startswith("companion.")) or module is None:
            continue
        for attr, value in list(vars(module).items()):
            if isinstance(value, CPUDispatcher) and value.__module__ == name:
                out[f"{name}.{attr}"] = len(value.overloads)
    return out


def first_used_since(before: dict[str, int]) -> list[str]:
    """Kernels that gained a signature since ``before`` (:func:`kernel_signatures`)."""
    return sorted(k for k, n in kernel_signatures().items() if n > before.get(k, 0))


def _head_on(routes: Routes, collider) -> Routes:
    """Two vehicles of the mission's first class flying at each other above the city."""
    top = float(collider.bvh.node_hi[0, 2]) + 30.0 if collider is not None and \
        len(collider.bvh.node_hi) else float(routes.altitude[0])
    start = routes.waypoints[0, 0].copy()
    start[2] = top
    a, b = start - [WARM_GAP_M / 2, 0, 0], start + [WARM_GAP_M / 2, 0, 0]
    take = [0, 0]
    return Routes(ids=("warm-a", "warm-b"),
                  waypoints=np.ascontiguousarray(np.stack([[a, b], [b, a]])),
                  n_waypoints=np.full(2, 2, dtype=np.int64), altitude=np.full(2, top),
                  cruise_speed=routes.cruise_speed[take].copy(),
                  radius=routes.radius[take].copy(), departure=np.zeros(2),
                  params=np.ascontiguousarray(routes.params[take]))


def _states_on_routes(r: Routes) -> np.ndarray:
    """(N, 7) model states at each route's start, on its mission altitude, at cruise speed."""
    state = np.zeros((len(r), 7))
    state[:, :2] = r.waypoints[:, 0, :2]
    state[:, model.Z] = r.altitude
    state[:, model.PSI] = guidance.initial_heading(r.waypoints)
    state[:, model.V] = r.cruise_speed
    return state


def _fly(routes: Routes, collider, config: AvoidanceConfig, cycles: int,
         traffic=None) -> None:
    """Run ``cycles`` control steps (:func:`companion.control.control_step`, as the flight
    does) of ``routes``, all airborne, moving each vehicle along its prediction in between
    (so the prediction-reuse path runs too), with ``traffic`` (a
    :class:`companion.avoidance.traffic.Traffic`, or None) in the sky."""
    auto = Autonomy(routes, collider, config)
    n = len(routes)
    state = _states_on_routes(routes)
    gains = guidance.design_gains(routes.params, routes.cruise_speed).array
    legs = np.zeros(n, dtype=np.int64)
    for k in range(cycles):
        out = control_step(auto, gains, ControlInput(k * config.cycle_s, state.copy(), legs,
                                                     np.ones(n, dtype=bool),
                                                     routes.params.copy(), traffic))
        legs = legs.copy()
        legs[out.rows] = out.new_leg
        rec = auto.last_cycle
        if rec is not None and len(rec.vehicles):  # on to where the prediction put them
            ahead = round(config.cycle_s / config.dt_s)
            nxt = rec.predicted[:, min(ahead, rec.predicted.shape[1] - 1)]
            ok = np.isfinite(nxt).all(axis=1)
            state[rec.vehicles[ok], :3] = nxt[ok]


def warm_up(routes: Routes, collider, config: AvoidanceConfig,
            say: Callable[[str], None] | None = None) -> dict:
    """Load or compile every kernel of the flight before any vehicle is armed.

    ``routes``: the mission's planned routes; ``collider``: its terrain (or None); ``config``:
    the avoidance settings of the flight. ``say`` receives a line per stage (progress).
    Returns {"kernels": signatures held, "stages": [...]}; nothing of the flight's own state is
    touched (a fresh :class:`Autonomy` flies the mission afterwards).
    """
    say = say or (lambda text: None)
    stages = []
    say("compiling: prediction, conflicts and resolution (a head-on encounter)")
    head_on = _head_on(routes, collider)
    _fly(head_on, collider, config, cycles=3)
    # and with an aircraft it does not control crossing the encounter (released, ADS-B):
    # resolution meets the traffic test only then (crossing.yaml compiled it in flight)
    mid = head_on.waypoints[:, 0].mean(axis=0)
    _fly(head_on, collider, config, cycles=1, traffic=Traffic(
        np.array([mid - [0.0, 60.0, 0.0]]), np.array([[0.0, 10.0, 0.0]]), np.zeros(1),
        np.array([float(head_on.radius[0])]), ("warm-traffic",)))
    stages.append("head-on encounter")
    say("compiling: the mission's own routes (terrain checks at mission altitude)")
    _fly(routes, collider, config, cycles=2)
    stages.append("mission routes")
    say("compiling: estimation and arrival geometry")
    est = FleetEstimator(1)
    est.update(0, 0.0, np.zeros(3), np.ones(3))
    est.update(0, 0.1, np.ones(3), np.ones(3))
    est.set_attitude(0, 0.0, 0.0, 0.0)
    est.state(0, 0.2)
    here = np.r_[routes.waypoints[0, routes.n_waypoints[0] - 1, :2], routes.altitude[0]]
    radius, bank = float(routes.radius[0]), float(routes.params[0, model.PHI_MAX])
    for vtol in (True, False):
        arrival.vertical_departure(collider, here[:2], float(here[2]), 0.0, radius, vtol)
        arrival.way_out(collider, here, 0.0, radius, vtol, [], float(routes.cruise_speed[0]),
                        bank, 0.0, level=float(here[2]) + 30.0)
    arrival.climb_clear(here[:2], 0.0, float(here[2]), 2.5, radius, np.zeros((1, 3, 3)),
                        np.ones(1), 0.25)
    stages.append("estimation and arrival")
    return {"kernels": sum(kernel_signatures().values()), "stages": stages}


def prepare(routes: Routes, collider, config: AvoidanceConfig,
            say: Callable[[str], None] | None = None) -> dict:
    """:func:`warm_up`, then a full garbage collection and :func:`gc.freeze`: what exists now
    (terrain, routes, modules, compiled kernels) is never scanned again, so a collection in
    flight walks only the objects the flight made (a full collection of the compiler's
    garbage took 0.6-1.1 s here, holding the GIL: long enough to delay a heartbeat)."""
    info = warm_up(routes, collider, config, say)
    gc.collect()
    gc.freeze()
    return info


__all__ = ["first_used_since", "kernel_signatures", "prepare", "warm_up"]

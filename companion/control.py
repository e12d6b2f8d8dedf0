"""The companion's compute, off the link loop: one control step (autonomy cycle, route
following, guided look-ahead targets) as a function of a snapshot, and the workers that run
it against a deadline.

The link loop (:mod:`companion.runtime`) owns the sockets, the heartbeats, the estimator and
the setpoint stream; it hands a worker a :class:`ControlInput` (copies, never shared arrays)
and applies the :class:`ControlOutput` when it is ready. Planning and avoidance can then take
as long as they take — a slow cycle is counted as a deadline miss and the vehicles keep their
last validated intent — but they cannot hold up a heartbeat.

:class:`ControlProcess` (the default where ``fork`` exists) runs the steps in a forked child
that inherits the prepared autonomy (routes, terrain BVH, compiled kernels): the loop and the
compute share no GIL, no allocator and no garbage collector, so not even a long numpy call or
a collection in the compute can delay the loop. :class:`ControlWorker` is the same contract on
a thread (the kernels release the GIL; Python code in the compute still takes turns with the
loop), for platforms without ``fork``.
"""

from __future__ import annotations

import multiprocessing
import signal
import time
import traceback
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from companion import guidance, model
from companion.autonomy import Autonomy, FleetEstimate, IntentSnapshot, References
from companion.avoidance.prediction import Intent, predict
from companion.avoidance.traffic import Traffic
from companion.routes import Routes

#: Distance before the final waypoint at which a route counts as flown [m].
ARRIVE_M = 20.0
#: Lead of the guided target: at least this far ahead [m] ...
LOOKAHEAD_MIN_M = 20.0
#: ... or this long ahead at the reference speed [s].
LOOKAHEAD_S = 2.0
#: Step of the look-ahead prediction [s].
AHEAD_DT_S = 0.1


def lookahead_distance(speed: np.ndarray) -> np.ndarray:
    """(N,) distance [m] of the guided target ahead of a vehicle at ``speed`` (N,) [m/s]."""
    return np.maximum(LOOKAHEAD_MIN_M, LOOKAHEAD_S * np.asarray(speed, float))


def lookahead_targets(state: np.ndarray, legs: np.ndarray, speed: np.ndarray, routes: Routes,
                      gains: np.ndarray, params: np.ndarray, accept: np.ndarray,
                      intent: Intent, t: float, rows: np.ndarray,
                      lead_s: np.ndarray | None = None,
                      wind: np.ndarray | None = None, tangents: bool = False):
    """(m, 3) where the autonomy's model puts vehicles ``rows`` (m,) one look-ahead from time
    ``t`` [s], flying their routes and ``intent`` (NaN if they arrive before).

    Fleet arrays, N rows each: state (N, 7), legs (N,), reference speed (N,) [m/s], gains
    (N, 6), params (N, 8), accept (N,) acceptance radii [m]; ``lead_s`` (N,) each vehicle's
    own look-ahead time [s] (default LOOKAHEAD_S; a plane's L1 time); wind (N, 3) ENU [m/s]
    or None (still air). The guided target is
    that point: an autopilot flying straight at a point that runs ahead on the predicted
    path follows the path the autonomy checked (corners included), not a chord of it.
    With ``tangents``, also (m, 2) the path's horizontal direction at each point (not unit;
    NaN with the point).
    """
    look = lookahead_distance(speed[rows]) / np.maximum(speed[rows], 1.0)  # [s]
    if lead_s is not None:
        look = np.maximum(look, lead_s[rows])
    steps = max(1, int(np.ceil(look.max(initial=AHEAD_DT_S) / AHEAD_DT_S)))

    def c(x):
        return np.ascontiguousarray(x[rows])

    wind = np.zeros((len(state), 3)) if wind is None else wind
    traj, _, _ = predict(c(state), c(routes.waypoints), c(routes.n_waypoints), c(legs),
                         c(routes.altitude), c(routes.cruise_speed), c(gains), c(params),
                         c(accept), c(intent.t0), c(intent.t1), c(intent.dh), c(intent.dlat),
                         c(intent.dv), float(t), AHEAD_DT_S, steps, c(wind), 1)
    k = np.minimum(np.ceil(look / AHEAD_DT_S).astype(np.int64), steps)
    m = np.arange(len(rows))
    if not tangents:
        return traj[m, k]
    # the path's horizontal direction there (a central difference; one-sided at the end)
    tangent = traj[m, np.minimum(k + 1, steps), :2] - traj[m, np.maximum(k - 1, 0), :2]
    return traj[m, k], tangent


@dataclass(frozen=True)
class ControlInput:
    """The fleet as the link loop saw it at vehicle time ``t`` [s] (arrays owned by the
    step): state (N, 7) estimates, legs (N,) current legs, airborne (N,) vehicles flying
    their route under the autonomy, params (N, 8) the vehicles' own model parameters;
    traffic: aircraft it does not control (released vehicles, ADS-B), or None; lead_s (N,)
    each vehicle's guided look-ahead time [s] (None: LOOKAHEAD_S); optionally what
    :mod:`companion.identification` learnt: identified (N, 8) parameters the autonomy
    predicts with, wind (N, 3) ENU [m/s] (state then against the air) and margin (N,) extra
    conflict margins [m] (None: the class model in still air)."""

    t: float
    state: np.ndarray
    legs: np.ndarray
    airborne: np.ndarray
    params: np.ndarray
    traffic: Traffic | None = None
    lead_s: np.ndarray | None = None
    identified: np.ndarray | None = None
    wind: np.ndarray | None = None
    margin: np.ndarray | None = None


@dataclass(frozen=True)
class ControlOutput:
    """What one control step decided for the airborne rows ``rows`` (m,).

    refs: the references of all N vehicles at ``t``; new_leg (m,) legs after route following;
    done (m,) bool routes flown; ahead (m, 3) guided targets [m] (NaN: arrives within the
    look-ahead), ahead_dir (m, 2) the predicted path's direction there (or None); intent,
    intents_end: the manoeuvre segments as of this step and the latest
    end of any (:class:`companion.autonomy.IntentSnapshot` without the routes, which the
    receiver has); cycled: an avoidance cycle ran; compute_s: wall time the step took [s].
    """

    t: float
    state: np.ndarray
    rows: np.ndarray
    refs: References
    new_leg: np.ndarray
    done: np.ndarray
    ahead: np.ndarray
    intent: Intent
    intents_end: float
    cycled: bool
    compute_s: float
    cycle: object = None  # the CycleRecord of the cycle this step ran (None: no cycle)
    stats: object = None  # the autonomy's AvoidanceStats after this step
    ahead_dir: np.ndarray | None = None


def control_step(autonomy: Autonomy, gains: np.ndarray, inp: ControlInput) -> ControlOutput:
    """One step: the autonomy's cycle (when due), then route following and the look-ahead
    targets of the airborne vehicles. ``gains`` (N, 6) route-following gains."""
    w0 = time.perf_counter()
    cycles = autonomy.stats.cycles
    refs = autonomy.step(FleetEstimate(inp.t, inp.state, inp.legs, inp.airborne, inp.traffic,
                                       inp.identified, inp.wind, inp.margin))
    snap = autonomy.snapshot()
    cycled = autonomy.stats.cycles > cycles
    # the cycle record travels only when new (it is the largest part of an output)
    return _follow(autonomy.routes, gains, autonomy.accept, snap, refs, inp, w0, cycled,
                   autonomy.last_cycle if cycled else None, autonomy.stats)


def follow_step(routes: Routes, gains: np.ndarray, accept: np.ndarray, intents: IntentSnapshot,
                inp: ControlInput) -> ControlOutput:
    """Route following and look-ahead targets on the validated ``intents`` alone (no
    avoidance cycle): what the link loop runs itself while a step is late, so each vehicle
    keeps flying the path the autonomy last checked. ``accept`` (N,) acceptance radii [m]."""
    return _follow(routes, gains, accept, intents, intents.references(inp.t), inp,
                   time.perf_counter(), False, None, None)


def _follow(routes, gains, accept, snap: IntentSnapshot, refs: References, inp: ControlInput,
            w0: float, cycled: bool, cycle, stats) -> ControlOutput:
    r = routes
    rows = np.flatnonzero(inp.airborne)
    new_leg, done = inp.legs[rows], np.zeros(len(rows), dtype=bool)
    ahead, ahead_dir = np.zeros((len(rows), 3)), np.full((len(rows), 2), np.nan)
    if len(rows):
        s = inp.state[rows]
        params = inp.params if inp.identified is None else inp.identified
        wind = np.zeros((len(inp.state), 3)) if inp.wind is None else inp.wind
        _, new_leg, done, _ = guidance.follow_routes(
            s, model.velocity(s) + wind[rows], r.waypoints[rows], r.n_waypoints[rows],
            inp.legs[rows], refs.altitude[rows], refs.speed[rows], refs.lateral_offset[rows],
            gains[rows], params[rows], np.full(len(rows), ARRIVE_M))
        legs = inp.legs.copy()
        legs[rows] = new_leg
        # the carrot runs ahead at the commanded model (the vehicle's own parameters), not
        # at the identified one: a copter that chases a near target flies slower than asked,
        # and a carrot placed by its identified (slower) speed would be nearer still — it
        # slowed rush-hour-20's copters to 4.5 m/s and its passes out of the manoeuvres'
        # windows (a loss of separation under degraded links)
        ahead, ahead_dir = lookahead_targets(inp.state, legs, refs.speed, r, gains,
                                             inp.params, accept, snap.intent, inp.t, rows,
                                             inp.lead_s, wind, tangents=True)
    return ControlOutput(inp.t, inp.state, rows, refs, new_leg, done, ahead, snap.intent,
                         snap.end, cycled, time.perf_counter() - w0, cycle, stats, ahead_dir)


class ControlWorker:
    """One background thread for the companion's compute; at most one job at a time.

    ``submit`` gives it a job due back by ``deadline`` (vehicle time [s]); ``harvest`` returns
    the finished job's result (re-raising its exception); ``overdue`` tells, once per job,
    that the vehicles' clock passed the deadline while it still runs.
    """

    def __init__(self, step: Callable[[ControlInput], ControlOutput]) -> None:
        self._step = step
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="skylane-compute")
        self._job: Future | None = None
        self._deadline = np.inf
        self._late = False

    @property
    def busy(self) -> bool:
        return self._job is not None

    def submit(self, inp: ControlInput, deadline: float = np.inf) -> None:
        """Run ``step(inp)`` on the thread, due back by ``deadline`` (vehicle time [s])."""
        if self._job is not None:
            raise RuntimeError("ControlWorker: a job is still running")
        self._job = self._pool.submit(self._step, inp)
        self._deadline, self._late = deadline, False

    def harvest(self):
        """The finished job's result, or None while it runs (or when there is none)."""
        if self._job is None or not self._job.done():
            return None
        job, self._job = self._job, None
        return job.result()

    def overdue(self, t: float) -> bool:
        """True once per job when vehicle time ``t`` passes its deadline while it runs."""
        if self._job is None or self._late or t <= self._deadline:
            return False
        self._late = True
        return True

    @property
    def late(self) -> bool:
        """The running job has passed its deadline."""
        return self._job is not None and self._late

    def report(self, wait_s: float = 10.0) -> list:
        """Nothing the caller cannot see itself: the thread shares its process."""
        return []

    def close(self, wait_s: float = 30.0) -> None:
        """Stop taking jobs; wait up to ``wait_s`` for a running one (it cannot be killed)."""
        if self._job is not None:
            try:
                self._job.result(timeout=wait_s)
            except Exception:  # the flight is over: its error was or will not be reported
                pass
        self._pool.shutdown(wait=False, cancel_futures=True)


def _serve(conn, parent_end, step: Callable[[ControlInput], ControlOutput],
           report: Callable[[], list]) -> None:
    """The compute child: answer each input with ``step``'s output (or the error's text),
    and ``None`` with ``report()`` (what the parent cannot see: the kernels this process used
    first), until the link loop closes the pipe or dies (the parent's end, inherited by the
    fork, is closed first: else the child itself would hold the pipe open). Ctrl-C is the
    parent's to handle: it leaves the vehicles safe, then closes the pipe."""
    parent_end.close()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    while True:
        try:
            inp = conn.recv()
        except (EOFError, OSError):
            return
        try:
            out = report() if inp is None else step(inp)
        except Exception:
            out = RuntimeError(f"control step failed in the compute process:\n"
                               f"{traceback.format_exc()}")
        try:
            conn.send(out)
        except (BrokenPipeError, OSError):
            return


class ControlProcess:
    """:class:`ControlWorker`'s contract in a forked child running ``step`` (a callable of a
    :class:`ControlInput`; with ``fork`` it is inherited, never pickled). Create it after
    the autonomy is prepared and before any socket the child must not hold is opened."""

    def __init__(self, step: Callable[[ControlInput], ControlOutput],
                 report: Callable[[], list] = list) -> None:
        ctx = multiprocessing.get_context("fork")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, self._conn, step, report),
                                 daemon=True,
                                 name="skylane-compute")
        self._proc.start()
        child.close()
        self._busy = False
        self._deadline = np.inf
        self._late = False

    @property
    def busy(self) -> bool:
        return self._busy

    def submit(self, inp: ControlInput, deadline: float = np.inf) -> None:
        if self._busy:
            raise RuntimeError("ControlProcess: a step is still running")
        self._conn.send(inp)
        self._busy, self._deadline, self._late = True, deadline, False

    def harvest(self):
        """The finished step's output, or None while it runs; raises if the step failed or
        the compute process died."""
        if not self._busy or not self._conn.poll(0):
            return None
        self._busy = False
        try:
            out = self._conn.recv()
        except (EOFError, OSError):
            raise RuntimeError(f"the compute process died (exit code "
                               f"{self._proc.exitcode})") from None
        if isinstance(out, Exception):
            raise out
        return out

    def overdue(self, t: float) -> bool:
        """True once per step when vehicle time ``t`` passes its deadline while it runs."""
        if not self._busy or self._late or t <= self._deadline:
            return False
        self._late = True
        return True

    @property
    def late(self) -> bool:
        return self._busy and self._late

    def report(self, wait_s: float = 10.0) -> list:
        """The child's ``report()`` (after the step it may be running; [] if it cannot
        answer within ``wait_s``)."""
        try:
            if self._busy and self._conn.poll(wait_s):
                self._conn.recv()  # the flight is over: the late step's output is moot
            self._busy = False
            self._conn.send(None)
            if self._conn.poll(wait_s):
                out = self._conn.recv()
                return out if isinstance(out, list) else []
        except (EOFError, OSError):
            pass
        return []

    def close(self, wait_s: float = 5.0) -> None:
        """Close the pipe (the child exits when its step ends) and reap the child."""
        self._conn.close()
        self._proc.join(wait_s)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(5.0)


def open_worker(step: Callable[[ControlInput], ControlOutput],
                report: Callable[[], list] = list):
    """A :class:`ControlProcess` where ``fork`` exists, else a :class:`ControlWorker`
    thread; either runs ``step`` (``report`` is the process child's, see :func:`_serve`)."""
    if "fork" in multiprocessing.get_all_start_methods():
        return ControlProcess(step, report)
    return ControlWorker(step)


__all__ = ["ARRIVE_M", "ControlInput", "ControlOutput", "ControlProcess", "ControlWorker",
           "control_step", "follow_step", "lookahead_distance", "lookahead_targets", "open_worker"]

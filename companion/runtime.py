"""The companion process: MAVLink links + estimation + planner + autonomy -> guided setpoints.

Per vehicle: wait for its heartbeat, learn its frame (HEARTBEAT type, Q_ENABLE) and read the
parameters the prediction model needs; at the departure time take off the way that firmware
accepts (:mod:`companion.mavlink.drivers`: TAKEOFF mode for a plane, GUIDED + NAV_TAKEOFF for a
QuadPlane or a copter); once the climb is over, hand over to guided flight of the planned
route: a target on the route one look-ahead ahead, shifted and raised by the autonomy's
manoeuvre references (DO_REPOSITION for a plane, a position target for a copter;
DO_CHANGE_SPEED for speed changes), re-sent every second, so the climb to the mission altitude
happens on the route, seen by the autonomy. At the goal a VTOL lands (QLAND, LAND) where it
stops, when the column below is clear; anything else holds on a circle clear of the terrain
and of other holding vehicles (:mod:`companion.arrival`). The autonomy is
the same :class:`companion.autonomy.Autonomy` the in-process simulator runs; its clock is the
vehicles' (time_boot_ms of their telemetry), not this process' wall clock.

Real-time discipline: before a link is opened every kernel of the flight is loaded or compiled
and the heap frozen (:func:`companion.readiness.prepare`; ``ready`` is reported). This
module's loop owns the links (heartbeats, telemetry intake, the estimator, the setpoint
stream, take-off and arrival commands) and never computes anything long: the autonomy runs in
a compute process forked from the prepared one (:func:`companion.control.open_worker`). A
control step that misses its deadline is counted; meanwhile the loop runs route following and
the look-ahead targets itself on the last validated intents (:func:`companion.control.
follow_step`), and the next step starts from fresh estimates as soon as the compute is free
(overload shows as longer cycles, never as silence).

The runtime is one class, :class:`CompanionRuntime`, whose behaviour is split by concern into
mixins, each in its own module: :mod:`companion.runtime_wire` (links, heartbeats, bounded
reading, GCS routing), :mod:`companion.runtime_intake` (what each message means: per-vehicle
bookkeeping, parameters, identification samples, ADS-B, release and re-engagement),
:mod:`companion.runtime_departures` (take-offs), :mod:`companion.runtime_arrivals` (braking,
the way out at the goal, landing), :mod:`companion.runtime_airspace` (what the other vehicles
take), :mod:`companion.runtime_steering` (control inputs and guided setpoints) and
:mod:`companion.runtime_report` (progress, summary, view). This module holds the state and
the loop itself.
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

from companion import arrival, guidance, readiness
from companion.arrival import Exit
from companion.autonomy import Autonomy, AvoidanceStats
from companion.avoidance.config import AvoidanceConfig
from companion.control import ControlInput, control_step, open_worker
from companion.craft import Craft, Phase
from companion.estimation import FleetEstimator
from companion.identification import Identifier
from companion.mavlink import codec
from companion.mavlink.drivers import Driver, driver_for, set_mode
from companion.mavlink.frames import Frame
from companion.mavlink.link import COMPANION_COMPID, open_link
from companion.mavlink.tlog import TlogWriter
from companion.picture import AdsbPicture
from companion.progress import NoProgress
from companion.routes import Routes
from companion.runtime_airspace import AirspaceMixin
from companion.runtime_arrivals import ArrivalMixin
from companion.runtime_departures import DepartureMixin
from companion.runtime_intake import ENGAGE_COMMAND, PARAMS_READ, IntakeMixin
from companion.runtime_report import ReportMixin
from companion.runtime_steering import CONTROL_PERIOD_S, RESEND_S, SteeringMixin
from companion.runtime_wire import WireMixin

#: Heartbeats go out this often [s, wall]: 1 Hz of vehicle time at the simulator's default 4x
#: speed-up, and well inside every failsafe timeout at real time.
HEARTBEAT_S = 0.25
PROGRESS_S = 0.5  # progress snapshots this often [s, wall]
#: A vehicle whose link has carried no frame this long after the flight loop started [s,
#: wall] (or the link timeout, if longer) is left on the ground as not launched, so a link
#: that never works ends the run instead of holding it until its timeout.
NEVER_HEARD_S = 60.0


class CompanionRuntime(WireMixin, IntakeMixin, DepartureMixin, ArrivalMixin, AirspaceMixin,
                       SteeringMixin, ReportMixin):
    """Fly ``routes`` (planned, validated) with vehicles reachable on ``urls``."""

    def __init__(self, routes: Routes, urls: list[str], geo: codec.GeoFrame, collider=None,
                 avoidance: AvoidanceConfig | None = None,
                 gcs: tuple[str, int] | list[tuple[str, int]] | None = None,
                 sysids: list[int] | None = None, frames: list[str] | None = None,
                 view=None, signing_key: bytes | None = None, progress=None,
                 started_at: float | None = None, tlog: str | None = None,
                 launch_headings: list[float] | None = None,
                 grounded: dict[int, str] | None = None) -> None:
        self.progress = progress or NoProgress()
        # wall clock the preparation started (the CLI's start: terrain, planning, kernels)
        self.started_at = time.monotonic() if started_at is None else started_at
        config = avoidance or AvoidanceConfig()
        ready = self._prepare(routes, collider, config)
        links = self._open_links(urls, signing_key, tlog, gcs)
        self._init_fleet(routes, links, sysids, frames, launch_headings, grounded)
        self.links = links
        self.routes = routes
        self.geo = geo
        self.params = routes.params.copy()
        self.collider = collider
        self._init_airspace(routes, config)
        self._init_telemetry(len(routes))
        self.t = 0.0  # vehicle time [s]
        self.next_control = 0.0
        self.events: list[dict] = [{"t": 0.0, "sysid": 0, "event": "ready",
                                    "ready_s": round(self.ready_s, 2), **ready}]
        self.progress.stage(f"ready in {self.ready_s:.1f} s ({ready['kernels']} kernel "
                            "signatures loaded or compiled); connecting to the vehicles")
        # optional fleet view (companion.telemetry.rerun_view.FleetView): the estimates,
        # the autonomy's cycles and the events, on vehicle time
        self.view = view
        self._viewed_cycle = None
        self._viewed_events = 0
        self._init_control(len(links))
        self.stopped_by: str | None = None
        self.left_safe: dict[str, str] = {}
        self.adsb = AdsbPicture()  # ADS-B traffic heard on any link
        self.adsb_seen: set[int] = set()  # ICAO addresses ever heard
        self.released: dict[str, str] = {}  # vehicle id -> why it was last released

    def _prepare(self, routes: Routes, collider, config: AvoidanceConfig) -> dict:
        """Make the companion ready before any link opens, and fork the compute process from
        it; returns readiness' report (:func:`companion.readiness.prepare`)."""
        # every kernel loaded or compiled before a link opens: nothing compiles in flight
        ready = readiness.prepare(routes, collider, config, self.progress.stage)
        self.ready_s = time.monotonic() - self.started_at
        self._kernels_at_ready = readiness.kernel_signatures()
        self.autonomy = Autonomy(routes, collider, config)
        self.gains = guidance.design_gains(routes.params, routes.cruise_speed).array
        # the compute process forks now: it inherits the prepared autonomy, no vehicle link
        self.worker = open_worker(self._step, self._first_used)
        return ready

    def _open_links(self, urls: list[str], signing_key: bytes | None, tlog: str | None,
                    gcs) -> list:
        """Open the tlog, the vehicle links and the GCS endpoints (:meth:`_open_gcs`)."""
        # the companion's own .tlog: every frame on every link and GCS endpoint
        self.tlog = None
        try:
            self.tlog = TlogWriter(tlog) if tlog is not None else None
            links = [open_link(u, signing_key, k, self.tlog) for k, u in enumerate(urls)]
            self._open_gcs(gcs, len(links))
        except BaseException:  # e.g. a refused connection: no compute process left behind
            self.worker.close()
            if self.tlog is not None:
                self.tlog.abort()
            raise
        return links

    def _init_fleet(self, routes: Routes, links: list, sysids: list[int] | None,
                    frames: list[str] | None, launch_headings: list[float] | None,
                    grounded: dict[int, str] | None) -> None:
        """One :class:`Craft` per route (on its own link, or all on one), and what each was
        planned as."""
        n = len(routes)
        sysids = list(range(1, n + 1)) if sysids is None else list(sysids)
        self.crafts = [Craft(sysids[i], links[i] if len(links) == n else links[0])
                       for i in range(n)]
        self.index = {s: i for i, s in enumerate(sysids)}  # sysid -> vehicle row
        # the frame each vehicle was planned for (its class's); one that reports another
        # frame is not launched: its routes and limits are another aircraft's
        # (None: not known, any frame is flown as it reports itself)
        self.planned_frame: list[Frame | None] = [None] * n if frames is None else \
            [Frame(f) for f in frames]
        # the heading a plane must face to take off on its planned climb [rad] (NaN: any)
        self.launch_heading = [math.nan] * n if launch_headings is None else \
            [float(h) for h in launch_headings]
        self.not_launched: dict[str, str] = {}  # vehicle id -> why it stayed on the ground
        for i, why in (grounded or {}).items():  # no departure was found for it
            self.crafts[i].phase = Phase.REFUSED
            self.not_launched[routes.ids[i]] = why

    def _init_airspace(self, routes: Routes, config: AvoidanceConfig) -> None:
        """No circle or column taken yet, and the level the holding circles are flown at."""
        # vehicle -> (its holding circle or landing column, its exclusion radius)
        self.holds: dict[int, tuple[arrival.Hold, float]] = {}
        # holding circles are flown above the band the fleet cruises and manoeuvres in [m]
        flown = np.arange(routes.waypoints.shape[1])[None] < routes.n_waypoints[:, None]
        self.hold_level = arrival.holding_level(routes.waypoints[..., 2][flown],
                                                routes.radius, config.climb_m)

    def _init_telemetry(self, n: int) -> None:
        """What the loop learns from the vehicles' telemetry (``self.params`` set first)."""
        self.loop_stall: dict[str, float] = {}  # longest link-loop iteration to each stage [s]
        self._samples: dict[int, tuple] = {}  # identification samples queued this pass
        self._latest: dict[tuple[int, str], object] = {}  # (sysid, kind) -> newest this pass
        self._backlog: list = []  # (endpoint, link) cut off by the last pass's read budget
        self.estimator = FleetEstimator(n)
        # how each vehicle really flies (wind, climb/sink, speed, bank limit, tracking error),
        # learnt from its telemetry while it flies its route; the autonomy predicts with it
        self.ident = Identifier(self.params, np.ones(n, dtype=bool))
        self.airspeed = np.full(n, np.nan)  # VFR_HUD airspeed [m/s]
        self.legs = np.zeros(n, dtype=np.int64)

    def _init_control(self, n_links: int) -> None:
        """The compute's latest results and the loop's timing counters."""
        self._intents = self.autonomy.snapshot()  # latest validated intents (fallback)
        self._last_cycle = None  # the compute's latest CycleRecord
        self._stats = AvoidanceStats()  # the compute's counters, as of its latest step
        self._heartbeat_wall = [math.nan] * n_links
        self.max_heartbeat_gap = 0.0  # worst wall gap between heartbeats on a link [s]
        self.cycle_ms: list[float] = []  # wall time of the control steps that cycled [ms]
        self.deadline_misses = 0
        self._last_cycle_t: float | None = None
        self.max_cycle_period = 0.0  # longest vehicle time between avoidance cycles [s]
        self._compute_first_used: list[str] = []
        self.fallback_steps = 0  # route-following steps the loop ran during late ones
        self.next_fallback = 0.0

    def _driver(self, i: int) -> Driver:
        """The driver of vehicle i's frame (until it says, what its class says)."""
        c = self.crafts[i]
        return driver_for(c.frame or self.planned_frame[i] or Frame.PLANE)

    def _vtol(self, i: int) -> bool:
        return self._driver(i).frame.vtol

    def _first_used(self) -> list[str]:
        """Kernels this process loaded or compiled since ``ready`` (none, if prepared)."""
        return readiness.first_used_since(self._kernels_at_ready)

    def _step(self, inp: ControlInput):
        """The worker's job (in the compute process): one control step."""
        return control_step(self.autonomy, self.gains, inp)

    def _service_worker(self) -> None:
        """Collect a finished job, count a late one, start the next step when due."""
        out = self.worker.harvest()
        if out is not None:
            self._apply(out)
            if self.view is not None:
                self._log_view(out.state)
        if self.worker.overdue(self.t):
            self.deadline_misses += 1
        if not self.worker.busy and self.t >= self.next_control:
            # a late step delays this one: the next starts from fresh estimates
            self.next_control = self.t + CONTROL_PERIOD_S
            self.worker.submit(self._control_input(),
                               deadline=self.t + self.autonomy.config.cycle_s)

    def _retry(self, i: int) -> None:
        """Steps a lossy link may have eaten: the take-off's, and the way out at the goal."""
        c = self.crafts[i]
        if c.phase is Phase.CLIMBING and not self._departure_driver(i).climbed(c, c.handoff):
            self._depart(i)
        if c.phase is Phase.ARRIVED and c.exit is not None and c.exit.kind is Exit.LAND \
                and not c.over_column and self._over_column(i):
            c.over_column, c.exit_tries = True, 0
            self._resend_exit(i)  # now the landing mode
        if c.phase is Phase.ARRIVED and not self._exit_settled(i) and \
                self.t - c.exit_sent > RESEND_S:
            self._resend_exit(i)

    def run(self, timeout_s: float = 3600.0, link_timeout_s: float = 3.0) -> dict:
        """Fly until every vehicle has arrived (or failed), ``timeout_s`` of wall time, or a
        stop (SIGINT, or SystemExit from a SIGTERM handler): airborne vehicles are then left
        in a safe state (:meth:`shutdown`) and the summary says which."""
        wall0 = time.monotonic()
        # the loop takes the GIL back from the computing worker within 1 ms, not 5 ms
        switch = sys.getswitchinterval()
        sys.setswitchinterval(min(switch, 0.001))
        try:
            self._fly(wall0, timeout_s, link_timeout_s)
        except KeyboardInterrupt:
            self.stopped_by = "SIGINT"
        except SystemExit as exc:
            self.stopped_by = f"signal {exc.code - 128}" if isinstance(exc.code, int) and \
                exc.code > 128 else "SystemExit"
        finally:
            sys.setswitchinterval(switch)
            self.shutdown()
            self._compute_first_used = self.worker.report()
            self.worker.close()
            if self.view is not None:
                self.view.close()
            self.progress.update(self._snapshot(wall0))
            self.progress.close()
        return self._summary(wall0)

    def _fly(self, wall0: float, timeout_s: float, link_timeout_s: float) -> None:
        """The link loop: one pass reads the links, serves the compute, takes each vehicle's
        next step and streams the setpoints, until every vehicle is out of the airspace or
        ``timeout_s`` [s, wall] after ``wall0``."""
        next_hb = next_progress = 0.0
        while time.monotonic() - wall0 < timeout_s:
            now = time.monotonic()
            if now >= next_hb:
                self._send_heartbeats()
                next_hb = now + HEARTBEAT_S
            self._poll(0.01)
            self._fuse_samples()
            self._timed("poll", now)
            self._service_worker()
            self._timed("worker", now)
            for i, c in enumerate(self.crafts):
                if c.phase is Phase.READY and self.t >= self.routes.departure[i]:
                    self._start(i)
                self._retry(i)
                self._check_link(i, now, wall0, link_timeout_s)
            self._timed("vehicles", now)
            self._stream_setpoints()
            if now >= next_progress:
                self.progress.update(self._snapshot(wall0))
                next_progress = now + PROGRESS_S
            self._timed("loop", now)
            if self._finished():
                break

    def _check_link(self, i: int, now: float, wall0: float, link_timeout_s: float) -> None:
        """Vehicle i's link is lost when silent for ``link_timeout_s`` [s, wall]; one never
        heard after NEVER_HEARD_S (or that timeout, if longer) leaves it not launched."""
        c = self.crafts[i]
        if c.last_heard > -math.inf and now - c.last_heard > link_timeout_s \
                and not c.lost:
            c.lost = True
            self.events.append({"t": self.t, "sysid": c.sysid,
                                "event": "link lost"})
        elif c.last_heard == -math.inf and c.phase is Phase.CONNECTING and \
                now - wall0 > max(NEVER_HEARD_S, link_timeout_s):
            # a link that never carried a frame is lost too: the vehicle is on
            # the ground (nothing was ever sent to it), so it is left there
            why = (f"never heard: no frame from sysid {c.sysid} in "
                   f"{max(NEVER_HEARD_S, link_timeout_s):g} s")
            c.phase, c.lost = Phase.REFUSED, True
            self.not_launched[self.routes.ids[i]] = why
            self.events.append({"t": self.t, "sysid": c.sysid,
                                "event": f"not launched: {why}"})

    def _finished(self) -> bool:
        """Every vehicle is out of the airspace for good."""
        # a way out that a lossy link ate is re-sent until taken, not left to the vehicle's
        # failsafe (a released vehicle is someone else's to fly, but while it is in the air
        # it may be re-engaged: the end waits until it is on the ground)
        return all(c.phase in (Phase.FAILED, Phase.REFUSED) or (
                   c.phase is Phase.RELEASED and (
                   not c.armed or c.rel_alt < 1.0 or c.lost)) or
                   (c.phase is Phase.ARRIVED and self._exit_settled(i) and
                    not self._approaching(i))
                   for i, c in enumerate(self.crafts))

    def shutdown(self) -> None:
        """Leave every airborne vehicle in a safe state (never falling out of the sky) and
        record which: a VTOL still climbing vertically over its checked start column lands
        back down it (QLAND); anything else flying loiters where it is (LOITER)."""
        for i, c in enumerate(self.crafts):
            if not c.phase.flying_mission or (not c.armed and c.rel_alt < 1.0):
                continue
            mode = self._driver(i).safe_mode(c.phase is Phase.CLIMBING and c.vertical)
            try:
                set_mode(c, mode)
            except OSError:
                self.left_safe[self.routes.ids[i]] = "unreachable (link down)"
                continue
            self.left_safe[self.routes.ids[i]] = mode.name
        if self.left_safe:
            self.progress.stage("stopped: " + ", ".join(f"{k} {v}" for k, v in
                                                         self.left_safe.items()))
        for g in self.gcs_links:
            g.close()
        if self.tlog is not None:
            self.tlog.close()  # after the last command above


# ENGAGE_COMMAND and PARAMS_READ are defined in companion.runtime_intake; they are the
# runtime's public constants (ground stations and tests address the companion with them)
__all__ = ["COMPANION_COMPID", "ENGAGE_COMMAND", "PARAMS_READ", "CompanionRuntime"]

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
"""

from __future__ import annotations

import math
import select
import sys
import time

import numpy as np

from companion import arrival, guidance, model, readiness
from companion.arrival import Exit
from companion.autonomy import Autonomy, AvoidanceStats, IntentSnapshot
from companion.avoidance import traffic as traffic_model
from companion.avoidance.config import AvoidanceConfig
from companion.avoidance.traffic import predict_traffic
from companion.control import (
    ControlInput,
    control_step,
    follow_step,
    lookahead_distance,
    open_worker,
)
from companion.craft import Craft, Phase, plausible_position
from companion.departure import HEADING_TOLERANCE_DEG, climbing_near, heading_error
from companion.estimation import FleetEstimator
from companion.identification import Identifier, air_state, cross_track
from companion.mavlink import codec
from companion.mavlink.adsb import decode_adsb_vehicle
from companion.mavlink.drivers import (
    Driver,
    driver_for,
    has_param,
    set_mode,
    set_param,
    stop_unread_telemetry,
)
from companion.mavlink.frames import Frame, frame_of, mode_name
from companion.mavlink.link import COMPANION_COMPID, COMPANION_SYSID, open_link
from companion.mavlink.parameters import IDENTIFIED_PARAMS, to_model
from companion.mavlink.router import GCS, VEHICLE, Router
from companion.mavlink.tlog import TlogWriter
from companion.picture import AdsbPicture
from companion.planner.departures import HANDOFF_HEIGHT_M
from companion.progress import PHASES, NoProgress
from companion.routes import Routes
from companion.setpoints import along_path_to_capture, beyond_capture, route_carrot

CONTROL_PERIOD_S = 0.25  # vehicle time between autonomy steps
RESEND_S = 1.0  # guided targets are re-sent this often (vehicle time)
POLL_BUDGET_S = 0.05  # wall time one pass of the link loop spends reading telemetry
#: A vertical departure keeps clear of a goal reached this long after its climb's end [s]
#: (the hand-over to the route, and a landing's own descent, are not in the climb's time).
ARRIVAL_SLACK_S = 20.0
MESSAGES_PER_TURN = 16  # messages read from one link before the next link's turn
#: Telemetry that only its newest sample matters for, handled once per vehicle per pass (in
#: this order: the position's identification sample takes the attitude and airspeed of now).
LATEST_ONLY = ("ATTITUDE", "VFR_HUD", "GLOBAL_POSITION_INT")
#: Heartbeats go out this often [s, wall]: 1 Hz of vehicle time at the simulator's default 4x
#: speed-up, and well inside every failsafe timeout at real time.
HEARTBEAT_S = 0.25
PROGRESS_S = 0.5  # progress snapshots this often [s, wall]
#: The parameters read from each vehicle: its identification prior and what the frame's
#: driver needs (companion.mavlink.drivers); TKOFF_ALT is read back after the plane driver
#: sets it
PARAMS_READ = (*IDENTIFIED_PARAMS, "Q_ENABLE", "Q_WP_SPEED_UP", "Q_TRANS_DECEL", "WPNAV_ACCEL",
               "WPNAV_SPEED_UP", "TKOFF_ALT", "MAV_GCS_SYSID", "MAV_GCS_SYSID_HI",
               "NAVL1_PERIOD", "NAVL1_DAMPING", "Q_GUIDED_MODE", "Q_WP_ACCEL")
#: Values the companion believes of those parameters (anything else is a corrupt reply).
PARAM_RANGES = {"RLL2SRV_TCONST": (0.01, 10.0), "PTCH2SRV_TCONST": (0.01, 10.0),
                "TECS_TIME_CONST": (0.05, 60.0), "AIRSPEED_MIN": (0.1, 200.0),
                "AIRSPEED_MAX": (0.1, 300.0), "Q_ENABLE": (0.0, 2.0),
                "Q_WP_SPEED_UP": (10.0, 2000.0), "Q_TRANS_DECEL": (0.1, 20.0),
                "WPNAV_ACCEL": (10.0, 2000.0), "WPNAV_SPEED_UP": (10.0, 2000.0),
                "TKOFF_ALT": (0.0, 1000.0), "MAV_GCS_SYSID": (1.0, 255.0),
                "MAV_GCS_SYSID_HI": (0.0, 255.0), "NAVL1_PERIOD": (1.0, 60.0),
                "NAVL1_DAMPING": (0.6, 1.0), "Q_GUIDED_MODE": (0.0, 1.0),
                "Q_WP_ACCEL": (10.0, 2000.0)}
#: UAV-UAV conflict margins add this many sigmas of each vehicle's position estimate: the
#: autonomy separates estimates, the sky separates true positions. With 1 m of margin, two
#: copters of rush-hour-20 over a lossy link passed 5.9 m apart where 7 m was predicted.
NAV_SIGMAS = 2.0
EXIT_COMMANDS = (192,)  # MAV_CMD_DO_REPOSITION (a holding circle)
#: An acknowledged DO_REPOSITION counts as the way out only this long [s, wall] after the
#: last route carrot (a DO_REPOSITION too) was sent: its ACK cannot be the carrot's.
CARROT_ACK_S = 1.0
MAX_EXIT_TRIES = 30  # the way out at the goal is re-sent at most this often
#: A VTOL lands once its estimate is this close to its landing column's axis [m] and this
#: slow [m/s]: its landing mode then holds a point at most 0.2 m further on (a copter's
#: LAND stops in v²/(2 WPNAV_ACCEL)), within the column's arrival.VTOL_MARGIN_M. (At 1 m
#: and 0.5 m/s copters hovered over their goals for tens of seconds, in the traffic's band,
#: waiting for an estimate that close.)
OVER_COLUMN_M = 1.5
HOVER_MPS = 1.0
#: A VTOL on the wing starts for its landing column this many stopping distances, plus
#: BRAKE_MARGIN_M [m], before its goal.
BRAKE_FACTOR = 1.5
BRAKE_MARGIN_M = 5.0
#: A VTOL not over its landing column this long after its approach was first sent [s,
#: vehicle] is left hovering where it is (an event says so): its landing mode would come
#: down wherever that is.
APPROACH_TIMEOUT_S = 120.0
PARAM_WAIT_S = 10.0  # wall time to wait for the parameters before taking off anyway
#: A vehicle whose link has carried no frame this long after the flight loop started [s,
#: wall] (or the link timeout, if longer) is left on the ground as not launched, so a link
#: that never works ends the run instead of holding it until its timeout.
NEVER_HEARD_S = 60.0
#: A released vehicle's exclusion radius grows by this [m]: it flies no validated intent.
RELEASED_MARGIN_M = 5.0
#: COMMAND_LONG to the companion (target_system COMPANION_SYSID) that releases (param2 = 0)
#: or re-engages (param2 = 1) the vehicle whose sysid is param1: MAV_CMD_USER_1, the
#: command id MAVLink leaves to the system's own use (a released vehicle is never taken
#: back by a mode change alone: only by this explicit command).
ENGAGE_COMMAND = 31010


class CompanionRuntime:
    """Fly ``routes`` (planned, validated) with vehicles reachable on ``urls``."""

    def __init__(self, routes: Routes, urls: list[str], geo: codec.GeoFrame, collider=None,
                 avoidance: AvoidanceConfig | None = None,
                 gcs: tuple[str, int] | list[tuple[str, int]] | None = None,
                 sysids: list[int] | None = None, frames: list[str] | None = None,
                 view=None, signing_key: bytes | None = None, progress=None,
                 started_at: float | None = None, tlog: str | None = None,
                 launch_headings: list[float] | None = None,
                 grounded: dict[int, str] | None = None) -> None:
        n = len(routes)
        self.progress = progress or NoProgress()
        # wall clock the preparation started (the CLI's start: terrain, planning, kernels)
        self.started_at = time.monotonic() if started_at is None else started_at
        config = avoidance or AvoidanceConfig()
        # every kernel loaded or compiled before a link opens: nothing compiles in flight
        ready = readiness.prepare(routes, collider, config, self.progress.stage)
        self.ready_s = time.monotonic() - self.started_at
        self._kernels_at_ready = readiness.kernel_signatures()
        self.autonomy = Autonomy(routes, collider, config)
        self.gains = guidance.design_gains(routes.params, routes.cruise_speed).array
        # the compute process forks now: it inherits the prepared autonomy, no vehicle link
        self.worker = open_worker(self._step, self._first_used)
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
        self.links = links
        self.routes = routes
        self.geo = geo
        self.params = routes.params.copy()
        self.collider = collider
        # vehicle -> (its holding circle or landing column, its exclusion radius)
        self.holds: dict[int, tuple[arrival.Hold, float]] = {}
        # holding circles are flown above the band the fleet cruises and manoeuvres in [m]
        flown = np.arange(routes.waypoints.shape[1])[None] < routes.n_waypoints[:, None]
        self.hold_level = arrival.holding_level(routes.waypoints[..., 2][flown],
                                                routes.radius, config.climb_m)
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
        self._intents = self.autonomy.snapshot()  # latest validated intents (fallback)
        self._last_cycle = None  # the compute's latest CycleRecord
        self._stats = AvoidanceStats()  # the compute's counters, as of its latest step
        self._heartbeat_wall = [math.nan] * len(links)
        self.max_heartbeat_gap = 0.0  # worst wall gap between heartbeats on a link [s]
        self.cycle_ms: list[float] = []  # wall time of the control steps that cycled [ms]
        self.deadline_misses = 0
        self._last_cycle_t: float | None = None
        self.max_cycle_period = 0.0  # longest vehicle time between avoidance cycles [s]
        self._compute_first_used: list[str] = []
        self.fallback_steps = 0  # route-following steps the loop ran during late ones
        self.next_fallback = 0.0
        self.stopped_by: str | None = None
        self.left_safe: dict[str, str] = {}
        self.adsb = AdsbPicture()  # ADS-B traffic heard on any link
        self.adsb_seen: set[int] = set()  # ICAO addresses ever heard
        self.released: dict[str, str] = {}  # vehicle id -> why it was last released

    # -- wire ----------------------------------------------------------------------------------

    def _open_gcs(self, gcs, n_links: int) -> None:
        """``gcs``: None, one (host, port) or a list of them (maybe empty). Each is a UDP
        client endpoint (mavlink-router's ``udp`` client): frames go to host:port, replies are
        read on the same (non-blocking) socket. Router endpoints 0..n_links-1 are the
        vehicle links, then the GCS endpoints."""
        addrs = [] if not gcs else [gcs] if isinstance(gcs[0], str) else list(gcs)
        self.gcs_links = [open_link(f"udpout:{h}:{p}", None, 0, self.tlog) for h, p in addrs]
        self.router = Router([VEHICLE] * n_links + [GCS] * len(self.gcs_links))

    def _route(self, e: int, msg) -> None:
        """Send the frame ``msg`` heard on endpoint ``e`` on, raw (sequence and signature as
        received, as a router does), to where the routing table says (companion.mavlink.router)."""
        if not self.gcs_links:
            return  # vehicle links only: nothing is forwarded between them untargeted
        ends = self.links + self.gcs_links
        buf = msg.get_msgbuf()
        for d in self.router.route_msg(e, msg):
            ends[d].forward(buf)

    def _send_heartbeats(self) -> None:
        from pymavlink.dialects.v20 import ardupilotmega as mav

        now = time.monotonic()
        for k, link in enumerate(self.links):
            try:
                link.mav.heartbeat_send(mav.MAV_TYPE_ONBOARD_CONTROLLER,
                                        mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)
            except OSError:  # a link being re-established: its gap keeps growing
                continue
            if not math.isnan(self._heartbeat_wall[k]):
                self.max_heartbeat_gap = max(self.max_heartbeat_gap,
                                             now - self._heartbeat_wall[k])
            self._heartbeat_wall[k] = now
        for g in self.gcs_links:  # the GCS sees the companion (router.Router.gcs_endpoints)
            g.mav.heartbeat_send(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID,
                                 0, 0, mav.MAV_STATE_ACTIVE)

    def _poll(self, timeout: float) -> None:
        """Wait up to ``timeout`` [s] for telemetry, then read the links that have some.

        Only readable links are read: each socket call releases the GIL, and taking it back
        from a computing worker costs up to a switch interval, so needless reads of idle
        links would add up to a visible stall of this loop with many vehicles.

        Reading is round-robin, MESSAGES_PER_TURN per link, for at most POLL_BUDGET_S: a
        backlog (a burst, a busy core) is worked off over several passes while heartbeats
        and guided targets go out between them. Drained to the end in one go, a backlog of
        50 planes at 4x real time held this loop for 2-3.4 s (10+ s of vehicle time)."""
        by_fd: dict[int, list] = {}
        for e, link in enumerate(self.links + self.gcs_links):  # endpoint e (router)
            try:
                fd = link.port.fileno()
            except (AttributeError, OSError, ValueError):  # reconnecting
                fd = -1
            by_fd.setdefault(fd, []).append((e, link))
        fds = [fd for fd in by_fd if fd >= 0]
        wait = 0.0 if self._backlog else timeout
        if fds:
            try:
                ready, _, _ = select.select(fds, [], [], wait)
            except (OSError, ValueError):  # a socket closed under us: read them all
                ready = fds
        else:  # every link down: wait instead of spinning
            time.sleep(wait)
            ready = []
        # links cut off last pass first: what they had parsed ahead is not on their socket
        turn = list(dict.fromkeys([*self._backlog, *(el for fd in (*ready, -1)
                                                      for el in by_fd.get(fd, ()))]))
        self._backlog = []
        deadline = time.monotonic() + POLL_BUDGET_S
        while turn:
            more = []
            for e, link in turn:
                for _ in range(MESSAGES_PER_TURN):
                    if not self._read_one(e, link):
                        break
                else:
                    more.append((e, link))
            turn = more
            if time.monotonic() >= deadline:
                self._backlog = turn
                break
        self._handle_latest()

    def _handle_latest(self) -> None:
        """Handle the newest LATEST_ONLY message of each vehicle read this pass.

        A pass reads several of one vehicle only while the loop works off a backlog; each
        handled on its own (estimator, geodetic conversion, identification) cost the loop
        more than reading them, and 50 planes at 4x then kept it 10-15 s of vehicle time
        behind the telemetry (Midtown-50: targets frozen fleet-wide for up to 16 s, planes
        circling stale carrots into buildings). The estimator takes any gap."""
        if not self._latest:
            return
        latest = sorted(self._latest.items(), key=lambda kv: LATEST_ONLY.index(kv[0][1]))
        self._latest.clear()
        for _, msg in latest:
            self._on_message(msg)

    def _read_one(self, e: int, link) -> bool:
        """Read and handle one message from endpoint ``e``; False when none was waiting."""
        try:
            msg = link.recv_msg()
        except Exception:  # a broken frame or a dropped link must not stop the loop
            msg = None
        if msg is None:
            return False
        if msg.get_type() != "BAD_DATA":
            self._route(e, msg)
        # the GCS side is routed, never flown from: only what it addresses to the
        # companion itself (ENGAGE_COMMAND) is taken, and answered on its endpoint
        if e < len(self.links) or getattr(msg, "target_system", -1) == COMPANION_SYSID:
            msg._skylane_link = link  # where a reply to it goes
            kind = msg.get_type()
            if e < len(self.links) and kind in LATEST_ONLY:
                self._latest[(msg.get_srcSystem(), kind)] = msg  # handled after the pass
            else:
                self._on_message(msg)
        return True

    def _on_message(self, msg) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return
        if kind == "ADSB_VEHICLE":  # from a vehicle or any receiver, on any link
            report = decode_adsb_vehicle(msg, self.geo)
            if report is not None:
                self.adsb.update(report, self.t)
                self.adsb_seen.add(report.icao)
            return
        if kind == "COMMAND_LONG" and msg.target_system == COMPANION_SYSID:
            self._on_companion_command(msg)
            return
        i = self.index.get(msg.get_srcSystem(), -1)
        if i < 0 or msg.get_srcComponent() != 1:
            return
        c = self.crafts[i]
        c.last_heard = time.monotonic()
        if c.lost:
            c.lost = False
            self.events.append({"t": self.t, "sysid": c.sysid, "event": "link regained"})
        if kind == "HEARTBEAT":
            if msg.custom_mode != c.mode:
                c.speed_sent = 0.0  # a mode change resets DO_CHANGE_SPEED (Mode::enter)
            c.mode = msg.custom_mode
            c.hb_type = msg.type
            if not c.telemetry_trimmed and not self.gcs_links:  # a GCS behind us may want it
                c.telemetry_trimmed = True
                stop_unread_telemetry(c)
            c.frame = frame_of(msg.type, c.params.get("Q_ENABLE"))
            self._check_released(i)
            armed = bool(msg.base_mode & 128)  # MAV_MODE_FLAG_SAFETY_ARMED
            c.armed = armed
            if armed and c.phase.flying_mission:
                c.armed_seen = True
            elif c.armed_seen and not armed and c.phase.flying_mission:
                c.phase = Phase.FAILED  # disarmed in flight: crashed or landed by someone else
                self.events.append({"t": self.t, "sysid": c.sysid,
                                    "event": "disarmed in flight: vehicle lost"})
            if c.phase is Phase.CONNECTING:
                c.phase = Phase.READY
                self._read_params(c)  # the prediction model uses the vehicle's own values
                c.params_asked = time.monotonic()
        elif kind == "GLOBAL_POSITION_INT":
            t = msg.time_boot_ms / 1000.0
            if not plausible_position(msg) or (c.clock > -math.inf and
                                               not c.clock - 1.0 <= t <= c.clock + 30.0):
                c.rejected += 1  # off the globe, or a clock leap: not this vehicle's truth
                return
            c.clock = max(c.clock, t)
            self.t = max(self.t, t)
            report = codec.decode_global_position(msg, self.geo)
            p, v = report.position, report.velocity
            if self.estimator.update(i, t, p.copy(), v) and c.phase is Phase.ENROUTE:
                self._identify(i, t, p.copy(), v)
            c.home_alt, c.rel_alt = report.home_alt, report.rel_alt
            c.latlon = (report.lat, report.lon)
        elif kind == "ATTITUDE":
            self.estimator.set_attitude(i, msg.roll, msg.pitch, msg.yaw)
            if math.isfinite(msg.yaw):
                c.yaw = msg.yaw % (2 * math.pi)
        elif kind == "VFR_HUD":
            self.airspeed[i] = msg.airspeed
        elif kind == "COMMAND_ACK":
            c.acks[msg.command] = msg.result  # (the drivers do not repeat an accepted step)
            wall = time.monotonic()
            if msg.command in EXIT_COMMANDS and msg.result == 0 and \
                    wall - c.carrot_wall > CARROT_ACK_S and c.exit_wall > c.carrot_wall:
                c.exit_acked = True  # the way out at the goal was taken (ACCEPTED)
        elif kind == "PARAM_VALUE" and msg.param_id in PARAMS_READ:
            lo, hi = PARAM_RANGES[msg.param_id]
            if lo <= msg.param_value <= hi:  # NaN fails too
                c.params[msg.param_id] = float(msg.param_value)
                if msg.param_id.startswith("MAV_GCS_SYSID"):
                    self._join_gcs_ids(c)
                if msg.param_id == "Q_ENABLE":
                    c.frame = frame_of(c.hb_type, c.params["Q_ENABLE"])
                    self._read_params(c)  # a QuadPlane's Q_ parameters exist now
            else:
                c.rejected += 1

    @staticmethod
    def _read_params(c: Craft) -> None:
        """Ask for the PARAMS_READ this firmware has that are not known yet (only those: a
        real vehicle never answers the others)."""
        for name in PARAMS_READ:
            if name not in c.params and has_param(name, c.hb_type, c.params.get("Q_ENABLE")):
                c.link.mav.param_request_read_send(c.sysid, 1, name.encode(), -1)

    def _join_gcs_ids(self, c: Craft) -> None:
        """Make the companion's heartbeat count for the vehicle's GCS failsafe the ArduPilot
        way (``GCS::sysid_is_gcs``: MAV_GCS_SYSID, or the range up to MAV_GCS_SYSID_HI): when
        its sysid is outside the vehicle's GCS ids, the range is widened to run from the
        companion's sysid to the ground station's (255 by default), so both count. Whether the
        failsafe is on, and what it does, stays the vehicle's own setting."""
        lo, hi = c.params.get("MAV_GCS_SYSID"), c.params.get("MAV_GCS_SYSID_HI")
        if lo is None or hi is None:
            return  # both known first (an older firmware has neither: SYSID_MYGCS)
        if COMPANION_SYSID == lo or lo <= COMPANION_SYSID <= hi:
            return
        top = max(lo, hi)
        set_param(c, "MAV_GCS_SYSID_HI", top, integer=True)
        set_param(c, "MAV_GCS_SYSID", COMPANION_SYSID, integer=True)

    def _check_released(self, i: int) -> None:
        """A flying vehicle seen in one of the modes the companion flies it in, then in any
        other (switched by a pilot, a ground station or its own failsafe), is released: the
        companion stops commanding it and it becomes traffic the others keep clear of."""
        c = self.crafts[i]
        if not c.phase.flying_mission:
            return
        modes = {*self._driver(i).flight_modes, *self._departure_driver(i).flight_modes}
        if c.mode in modes:
            c.in_flight_mode = True
        elif c.in_flight_mode:
            self._release(i, f"switched to {self._mode_name(i)} by a pilot, a ground station "
                          "or a failsafe")

    def _mode_name(self, i: int) -> str:
        c = self.crafts[i]
        frame = c.frame or self._driver(i).frame
        modes = codec.CopterMode if frame is Frame.COPTER else codec.PlaneMode
        try:
            return mode_name(frame, modes(c.mode))
        except ValueError:
            return f"mode {c.mode}"

    def _release(self, i: int, why: str) -> None:
        c = self.crafts[i]
        c.phase = Phase.RELEASED
        c.in_flight_mode = False
        self.released[self.routes.ids[i]] = why
        self.events.append({"t": self.t, "sysid": c.sysid,
                            "event": f"released: {why}; now traffic the others avoid"})

    def _engage(self, i: int) -> None:
        """Take a released vehicle back: it flies its route again from where it is (GUIDED
        is asked for at once, the route's current leg continues)."""
        c = self.crafts[i]
        c.phase = Phase.ENROUTE
        c.in_flight_mode = False
        c.target = None
        c.setpoint_wall = time.monotonic()
        self.events.append({"t": self.t, "sysid": c.sysid, "event": "re-engaged"})

    def _on_companion_command(self, msg) -> None:
        """Commands addressed to the companion itself (one COMMAND_ACK each, sent back on the
        link it came from): ENGAGE_COMMAND releases or re-engages a vehicle."""
        from pymavlink.dialects.v20 import ardupilotmega as mav

        if msg.command != ENGAGE_COMMAND:
            result = mav.MAV_RESULT_UNSUPPORTED
        else:
            i = self.index.get(int(msg.param1), -1)
            c = self.crafts[i] if i >= 0 else None
            if c is None or msg.param2 not in (0.0, 1.0):
                result = mav.MAV_RESULT_DENIED
            elif msg.param2 == 1.0:
                ok = c.phase is Phase.RELEASED and c.armed and c.rel_alt > 1.0
                if ok:
                    self._engage(i)
                result = mav.MAV_RESULT_ACCEPTED if ok else mav.MAV_RESULT_FAILED
            else:
                ok = c.phase.flying_mission
                if ok:
                    self._release(i, "by command")
                result = mav.MAV_RESULT_ACCEPTED if ok or c.phase is Phase.RELEASED \
                    else mav.MAV_RESULT_FAILED
        link = self._reply_link(msg)
        if link is not None:
            link.mav.command_ack_send(msg.command, result, 0, 0, msg.get_srcSystem(),
                                      msg.get_srcComponent())

    def _reply_link(self, msg):
        """The link a message came in on (pymavlink tags it on receipt), or None."""
        return getattr(msg, "_skylane_link", None)

    def _traffic(self) -> traffic_model.Traffic:
        """Aircraft the autonomy does not steer, from their estimates at vehicle time:
        released vehicles, the fleet's own vehicles still climbing to their route
        (:attr:`Craft.traffic`), and ADS-B aircraft. (The climbs were missing:
        rush-hour-20 as QuadPlanes lost separation between a vehicle leaving on its route
        and one climbing 36 m from it.)"""
        rows = [i for i, c in enumerate(self.crafts) if c.traffic]
        states, radius, ids = [], [], []
        for i in rows:
            est = self.estimator.state(i, self.t)
            if est is None or est[1]:  # never heard, or stale: nothing to predict from
                continue
            states.append(est[0])
            radius.append(float(self.routes.radius[i]) + RELEASED_MARGIN_M)
            ids.append(f"sysid {self.crafts[i].sysid} ({self.crafts[i].phase.value})")
        released = traffic_model.from_states(np.array(states), np.array(radius), tuple(ids)) \
            if states else traffic_model.Traffic.none()
        return traffic_model.join(released, self.adsb.traffic(self.t))

    def _driver(self, i: int) -> Driver:
        """The driver of vehicle i's frame (until it says, what its class says)."""
        c = self.crafts[i]
        return driver_for(c.frame or self.planned_frame[i] or Frame.PLANE)

    def _goto(self, i: int, enu: np.ndarray) -> None:
        c = self.crafts[i]
        lat, lon, alt = self.geo.enu_to_geodetic(*enu)
        self._driver(i).goto(c, lat, lon, alt)
        now = time.monotonic()
        c.carrot_wall = now
        if c.phase is Phase.ENROUTE:
            if not math.isnan(c.setpoint_wall):
                c.max_setpoint_gap = max(c.max_setpoint_gap, now - c.setpoint_wall)
            c.setpoint_wall = now

    # -- behaviour -------------------------------------------------------------------------------

    def _start(self, i: int) -> None:
        c = self.crafts[i]
        if c.frame is None and time.monotonic() - c.params_asked < PARAM_WAIT_S:
            if time.monotonic() - c.params_again > 1.0:  # a lossy link: ask again
                c.params_again = time.monotonic()
                self._read_params(c)
            return  # decide how to take off once the vehicle said what it is
        alt = float(self.routes.altitude[i])
        start = self.routes.waypoints[i, 0]
        vertical = arrival.vertical_departure(self.collider, start[:2], alt, 0.0,
                                              float(self.routes.radius[i]), self._vtol(i))
        facing = not vertical and math.isfinite(self.launch_heading[i])
        if facing and math.isnan(c.yaw) and time.monotonic() - c.params_asked < PARAM_WAIT_S:
            return  # a plane takes off along its heading: wait for its ATTITUDE
        why = self._launch_refusal(i, facing)
        if why:
            c.phase = Phase.REFUSED
            self.not_launched[self.routes.ids[i]] = why
            self.events.append({"t": self.t, "sysid": c.sysid, "event": f"not launched: {why}"})
            return
        if climbing_near(self.routes.waypoints[:, 0, :2],
                         [o.phase is Phase.CLIMBING for o in self.crafts], i):
            if not c.spacing_hold:
                c.spacing_hold = True
                self.events.append({"t": self.t, "sysid": c.sysid,
                                    "event": "departure held: a vehicle near its start is "
                                             "still climbing"})
            return
        if vertical and not self._climb_clear(i, start[:2], alt):
            if not c.ground_hold:  # a ground hold: take off once the column is free
                c.ground_hold = True
                self.events.append({"t": self.t, "sysid": c.sysid,
                                    "event": "departure held: traffic over its column"})
            return
        # vertically: straight up over the start, clear of the buildings the route's first
        # leg passes below the mission altitude; else a short climb, then the route
        c.vertical = vertical
        c.handoff = alt if vertical else min(HANDOFF_HEIGHT_M, alt)
        c.started_at = self.t
        c.phase = Phase.CLIMBING
        self._depart(i)
        self.events.append({"t": self.t, "sysid": c.sysid, "event": "takeoff"})

    def _launch_refusal(self, i: int, facing: bool) -> str:
        """Why vehicle i must stay on the ground ("" if it may take off): it reports another
        frame than it was planned for, or it is a plane facing away from its planned climb
        (TAKEOFF climbs straight ahead: ``ModeTakeoff::update``)."""
        c = self.crafts[i]
        planned = self.planned_frame[i]
        if c.frame is not None and planned is not None and c.frame is not planned:
            return (f"planned as a {planned.value}, it reports a {c.frame.value} "
                    f"(HEARTBEAT type {c.hb_type}, Q_ENABLE {c.params.get('Q_ENABLE', '-')})")
        want, yaw = self.launch_heading[i], c.yaw
        if not facing:
            return ""
        if math.isnan(yaw):
            return "its heading is unknown (no ATTITUDE) and a plane takes off along it"
        if heading_error(yaw, want) > math.radians(HEADING_TOLERANCE_DEG):
            return (f"faces {math.degrees(yaw):.0f} deg, its planned climb-out is "
                    f"{math.degrees(want):.0f} deg (turn it to within "
                    f"{HEADING_TOLERANCE_DEG:g} deg)")
        return ""

    def _departure_driver(self, i: int) -> Driver:
        """A QuadPlane whose start column is not clear takes off as a plane (TAKEOFF)."""
        c = self.crafts[i]
        if c.frame is Frame.QUADPLANE and not c.vertical:
            return driver_for(Frame.PLANE)
        return self._driver(i)

    def _depart(self, i: int) -> None:
        """The next step of vehicle i's take-off (mode, arming, the take-off itself), re-sent
        until the vehicle shows its effect."""
        self._departure_driver(i).depart(self.crafts[i], self.crafts[i].handoff, self.t)

    def _climb_clear(self, i: int, xy: np.ndarray, top: float) -> bool:
        """A vertical climb over ``xy`` to ``top`` keeps clear of the airborne vehicles (as the
        autonomy last predicted them), of the traffic it does not control (predicted now) and
        of the holding circles and landing columns."""
        exclusion = float(self.routes.radius[i])
        if not arrival.column_free(xy, top, 0.0, exclusion, self._taken()):
            return False
        rate = self._driver(i).climb_rate(self.crafts[i])
        cfg = self.autonomy.config
        traffic = self._traffic()
        if len(traffic) and not arrival.climb_clear(
                xy, 0.0, top, rate, exclusion, predict_traffic(traffic, cfg.dt_s, cfg.steps),
                traffic.radius, cfg.dt_s):
            return False
        rec = self._last_cycle
        if rec is None or not len(rec.vehicles):
            return True
        if not arrival.column_free(xy, top, 0.0, exclusion,
                                   self._arriving(i, top / rate, waiting=True)):
            return False
        return arrival.climb_clear(xy, 0.0, top, rate, exclusion, rec.predicted,
                                   self.routes.radius[rec.vehicles], rec.dt,
                                   delay=self.t - rec.t)

    def _taken(self) -> list[tuple[arrival.Hold, float]]:
        """The holding circles and landing columns of the vehicles still in the air (a
        vehicle landed and disarmed gives its column back: a departure next to it may go),
        and the columns of the vertical climbs under way (a vehicle arriving next to one
        holds instead of landing through it)."""
        taken = [h for j, h in self.holds.items()
                 if self.crafts[j].armed or self.crafts[j].rel_alt > 1.0]
        for j, c in enumerate(self.crafts):
            if c.phase is Phase.CLIMBING and c.vertical:
                start = self.routes.waypoints[j, 0]
                top = np.array([start[0], start[1], float(self.routes.altitude[j])])
                taken.append((arrival.Hold(top, 0.0, floor=0.0), float(self.routes.radius[j])))
        return taken

    def _parked(self) -> list[tuple[arrival.Hold, float]]:
        """Columns over the vehicles still on the ground at their starts (waiting to take
        off, or not launched): a vehicle arriving there holds instead of landing on one
        (rush-hour-20 pairs each start at the other's goal)."""
        r = self.routes
        # one that may still take off takes its climb's column; one that never will, the
        # ground it stands on
        return [(arrival.Hold(np.r_[r.waypoints[j, 0, :2], float(
            r.radius[j] if c.phase is Phase.REFUSED else r.altitude[j])], 0.0, floor=0.0),
                 float(r.radius[j]))
                for j, c in enumerate(self.crafts)
                if c.phase in (Phase.CONNECTING, Phase.READY, Phase.REFUSED)]

    def _arriving(self, i: int, within_s: float, waiting: bool = False
                  ) -> list[tuple[arrival.Hold, float]]:
        """Goal columns of the other vehicles still to reach their goals that reach them
        within ``within_s`` [s] plus ARRIVAL_SLACK_S (:func:`arrival.arriving_columns`): en
        route from their estimates, the others (waiting or climbing) from their starts. A
        vehicle on the ground counts once it is heard and while its link is up, and, for a
        vehicle ``waiting`` to take off itself, only when it goes first (departure time, then
        mission order): two vehicles each starting under the other's goal (rush-hour-20's
        pairs) otherwise waited for each other for ever over a lossy link."""
        r = self.routes
        rows, here = [], []
        for j, c in enumerate(self.crafts):
            if j == i or c.phase not in (Phase.READY, Phase.CLIMBING, Phase.ENROUTE):
                continue
            if c.phase is Phase.READY and (c.lost or (
                    waiting and (r.departure[j], j) > (r.departure[i], i))):
                continue
            est = self.estimator.state(j, self.t) if c.phase is Phase.ENROUTE else None
            rows.append(j)
            here.append(r.waypoints[j, 0, :2] if est is None else est[0][:2])
        if not rows:
            return []
        v = np.array(rows)
        legs = np.where([self.crafts[j].phase is Phase.ENROUTE for j in rows], self.legs[v], 0)
        left = arrival.remaining_route_m(r.waypoints[v], r.n_waypoints[v], legs, np.array(here))
        return arrival.arriving_columns(r.waypoints[v, r.n_waypoints[v] - 1, :2],
                                        r.altitude[v], r.radius[v], left, r.cruise_speed[v],
                                        within_s + ARRIVAL_SLACK_S)

    def _apply_params(self, i: int) -> None:
        for name in IDENTIFIED_PARAMS:
            if name in self.crafts[i].params:
                column, value = to_model(name, self.crafts[i].params[name])
                self.params[i, column] = value
        self.ident.prior[i] = self.params[i]  # identification starts from the vehicle's own

    def _identify(self, i: int, t: float, p: np.ndarray, v: np.ndarray) -> None:
        """Queue vehicle i's sample (ENU position [m], ground velocity [m/s] at vehicle time
        t) for the identifier, with its attitude and airspeed now. A newer sample of the same
        vehicle in the same pass replaces it: a pass reads several only while the loop
        catches up a backlog, and fusing the queue at each repeat made identification a third
        of the loop's time (Midtown-50 planes at 4x, which then ran seconds behind them); the
        identifier takes any gap up to MAX_GAP_S between samples."""
        tr = self.estimator.tracks[i]
        self._samples[i] = (t, p, v, tr.attitude.copy(), float(self.airspeed[i]))

    def _fuse_samples(self) -> None:
        """Feed the queued samples to the identifier in one vectorised update, with the
        references each vehicle flies. Once per link-loop pass, not once per message: 50
        vehicles at 4x real time send 2,000 positions a second, and fusing each on its own
        saturated the loop (Midtown-50 as QuadPlanes: targets went unsent for minutes)."""
        if not self._samples:
            return
        rows = np.fromiter(self._samples, np.int64, len(self._samples))
        t, p, v, att, air = (np.array(x) for x in zip(*self._samples.values(), strict=True))
        self._samples.clear()
        refs = self._intents.references(float(t.max()))
        legs = self.legs[rows]
        wp = self.routes.waypoints[rows]
        k = np.arange(len(rows))
        xt = cross_track(p, wp[k, legs], wp[k, legs + 1]) - refs.lateral_offset[rows]
        self.ident.wing[rows] = [self._driver(i).frame.wing for i in rows]
        self.ident.update(rows, t, v, att, airspeed=air, alt_error=refs.altitude[rows] - p[:, 2],
                          v_ref=refs.speed[rows], cross_track=xt)

    def _control_input(self) -> ControlInput:
        """The fleet now, for the next control step (copies: the worker owns them); hands
        climbing vehicles over to their route and keeps route-flying ones in GUIDED."""
        n = len(self.crafts)
        state = np.zeros((n, 7))
        state[:, model.V] = 1.0
        airborne = np.zeros(n, dtype=bool)
        for i, c in enumerate(self.crafts):
            est = self.estimator.state(i, self.t)
            if est is None:
                continue
            state[i], stale = est
            if c.phase is Phase.CLIMBING and self._departure_driver(i).climbed(c, c.handoff):
                self._apply_params(i)
                c.phase = Phase.ENROUTE
                c.setpoint_wall = time.monotonic()  # the route's setpoint stream starts now
            guided = self._driver(i).guided
            if c.phase is Phase.ENROUTE and c.mode != guided and self.t - c.mode_asked > 1.0:
                set_mode(c, guided)  # setpoints only count in GUIDED
                c.speed_sent = 0.0
                c.mode_asked = self.t
            airborne[i] = c.phase is Phase.ENROUTE and not stale
        lead = np.array([self._driver(i).lead_s(c) for i, c in enumerate(self.crafts)])
        velocity = np.array([tr.kf.x[3:] if tr is not None else np.zeros(3)
                             for tr in self.estimator.tracks])
        wind = self.ident.wind()
        wing = np.array([self._driver(i).frame.wing for i in range(n)])
        state = np.where(airborne[:, None],
                         air_state(state, velocity, wind,
                                   np.where(wing, self.params[:, model.V_MIN], 0.0)), state)
        return ControlInput(self.t, state, self.legs.copy(), airborne, self.params.copy(),
                            self._traffic(), lead, self.ident.params(), wind,
                            self.ident.margin() +
                            NAV_SIGMAS * self.estimator.position_sigma(self.t))

    def _first_used(self) -> list[str]:
        """Kernels this process loaded or compiled since ``ready`` (none, if prepared)."""
        return readiness.first_used_since(self._kernels_at_ready)

    def _step(self, inp: ControlInput):
        """The worker's job (in the compute process): one control step."""
        return control_step(self.autonomy, self.gains, inp)

    def _apply(self, out, validated: bool = True) -> None:
        """A finished control step: new legs, arrivals, guided targets and speeds; a
        ``validated`` one (from the compute) also brings new intents and counters."""
        if validated:
            self._intents = IntentSnapshot(self.routes, out.intent, out.intents_end)
            self._stats = out.stats
            if out.cycle is not None:
                self._last_cycle = out.cycle
        if out.cycled:
            self.cycle_ms.append(1000.0 * out.compute_s)
            if self._last_cycle_t is not None:  # overload shows as longer periods
                self.max_cycle_period = max(self.max_cycle_period, out.t - self._last_cycle_t)
            self._last_cycle_t = out.t
        refs = out.refs
        for k, i in enumerate(out.rows):
            c = self.crafts[i]
            if c.phase is not Phase.ENROUTE:  # lost or taken over meanwhile
                continue
            # legs only advance: a late step may answer for legs the loop has since passed
            self.legs[i] = max(int(self.legs[i]), int(out.new_leg[k]))
            if out.done[k] or self._braking_point(i, out.state[i]):
                c.phase = Phase.ARRIVED
                self.events.append({"t": self.t, "sysid": c.sysid, "event": "arrived"})
                self._leave_airspace(i, out.state[i])
                continue
            direction = None
            if np.isfinite(out.ahead[k, 0]):
                target = np.r_[out.ahead[k, :2], refs.altitude[i]]
                if out.ahead_dir is not None:
                    direction = out.ahead_dir[k]
            else:  # predicted to arrive within the look-ahead: chase the route's end
                target = self._carrot(i, out.state[i], refs)
            target = self._capturable(i, target, float(refs.speed[i]), direction)
            if c.target is None or np.linalg.norm(target - c.target) > 0.5 or \
                    self.t - c.sent_at >= RESEND_S:
                self._goto(i, target)
                c.target, c.sent_at = target, self.t
            if abs(refs.speed[i] - c.speed_sent) > 0.05 and c.mode == self._driver(i).guided:
                self._driver(i).speed(c, float(refs.speed[i]))
                c.speed_sent = float(refs.speed[i])

    def _capturable(self, i: int, target: np.ndarray, speed: float,
                    direction: np.ndarray | None = None) -> np.ndarray:
        """Vehicle i's guided target moved out to the driver's capture reach at its ground
        speed (or ``speed`` [m/s], its reference, if more: a QuadPlane leaving the hover is
        about to fly at it): on along the predicted path's ``direction`` there (2,) when
        given (:func:`companion.setpoints.along_path_to_capture`), else along its bearing
        from where the vehicle is now."""
        est, tr = self.estimator.state(i, self.t), self.estimator.tracks[i]
        if est is None or tr is None:
            return target
        here = est[0][:2]
        ground_speed = max(float(np.hypot(*tr.kf.x[3:5])), speed)
        reach = self._driver(i).capture_reach(self.crafts[i], ground_speed)
        if reach <= 0.0:
            return target
        if direction is not None:
            return np.r_[along_path_to_capture(target[:2], direction, here, reach), target[2]]
        return np.r_[beyond_capture(target[:2], here, reach), target[2]]

    def _carrot(self, i: int, state: np.ndarray, refs) -> np.ndarray:
        """(3,) guided target one look-ahead along vehicle i's route past its estimate, at the
        reference altitude (cheap: no prediction)."""
        r, leg = self.routes, int(self.legs[i])
        # a wing's carrot walks on along the route past its (trailing) leg counter; a
        # copter's stays on its leg, which it follows closely
        wing = self._driver(i).frame.wing
        xy = route_carrot(r.waypoints[i], int(r.n_waypoints[i]) if wing else leg + 2, leg,
                          state[:2],
                          float(refs.lateral_offset[i]),
                          max(float(lookahead_distance(np.array([refs.speed[i]]))[0]),
                              self._driver(i).lead_s(self.crafts[i]) * float(refs.speed[i])),
                          past_the_end=wing)
        return np.r_[xy, refs.altitude[i]]

    def _stream_setpoints(self) -> None:
        """Re-send each route-flying vehicle's guided target every RESEND_S. While a control
        step is late, the loop runs route following and the look-ahead targets itself every
        control period on the last validated intents (:func:`companion.control.follow_step`:
        cheap, no avoidance cycle), so every vehicle keeps flying the path last checked."""
        if self.worker.late and self.t >= self.next_fallback:
            self.next_fallback = self.t + CONTROL_PERIOD_S
            out = follow_step(self.routes, self.gains, self.autonomy.accept, self._intents,
                              self._control_input())
            self._apply(out, validated=False)
            self.fallback_steps += 1
        for i, c in enumerate(self.crafts):
            if c.phase is Phase.ENROUTE and c.target is not None and \
                    self.t - c.sent_at >= RESEND_S:
                self._goto(i, c.target)
                c.sent_at = self.t

    def _vtol(self, i: int) -> bool:
        return self._driver(i).frame.vtol

    def _log_view(self, state: np.ndarray) -> None:
        from companion.telemetry import scene

        view, cycle, stats = self.view, self._last_cycle, self._stats
        if cycle is not None and cycle.t != self._viewed_cycle:  # outputs arrive as copies
            self._viewed_cycle = cycle.t
            view.log_autonomy_cycle(cycle)
        for e in self.events[self._viewed_events:]:
            i = self.index.get(e["sysid"])
            view.log_event(e["t"], e["event"].split(":")[0].replace(" ", "_"),
                           f"sysid {e['sysid']}: {e['event']}", () if i is None else (i,))
        self._viewed_events = len(self.events)
        if not view.due(self.t):
            return
        phase = np.array([c.phase.value for c in self.crafts])
        lost = np.array([c.lost for c in self.crafts])
        status = scene.fleet_status(
            len(self.crafts), waiting=np.isin(phase, ("connecting", "ready")),
            resolving=self._intents.manoeuvring(self.t), failsafe=lost, collided=phase == "failed",
            arrived=phase == "arrived")
        view.log_fleet(self.t, state[:, :3], state[:, model.PSI], status, self.routes.radius)
        if view.stats_due(self.t):
            view.log_stats(self.t, {
                "active_uavs": int(np.isin(phase, ("climbing", "enroute")).sum()),
                "predicted_conflicts": len(cycle.conflicts) if cycle else 0,
                "activations": stats.activations, "resolution_failures": stats.failures,
                "links_lost": int(lost.sum())})

    def _resend_exit(self, i: int) -> None:
        """Send vehicle i's way out at the goal (again: both ways are idempotent)."""
        c, driver = self.crafts[i], self._driver(i)
        if c.exit.kind is Exit.HOLD:
            hold = c.exit.hold
            lat, lon, alt = self.geo.enu_to_geodetic(*hold.centre)
            driver.hold(c, lat, lon, float(alt), hold.radius)
        elif c.exit.kind is Exit.LAND and not c.over_column:
            if math.isnan(c.approach_t):
                c.approach_t = self.t
            lat, lon, alt = self.geo.enu_to_geodetic(*c.exit.hold.centre)
            driver.approach(c, lat, lon, float(alt), self.t, self._brake_reach(i))
        else:
            set_mode(c, driver.land_mode if c.exit.kind is Exit.LAND else driver.loiter)
        c.exit_sent = self.t
        c.exit_wall = time.monotonic()
        c.exit_tries += 1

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

    def _braking_point(self, i: int, state: np.ndarray) -> bool:
        """Vehicle i (a VTOL on the wing, en route, model ``state`` (7,)) is where it must
        start braking to stop over its goal: its route left is within BRAKE_FACTOR stopping
        distances plus BRAKE_MARGIN_M, and the straight line to the goal at its altitude keeps
        its exclusion radius plus arrival.MARGIN_M clear of the terrain. Its way out then
        starts here: declared at the goal, a QuadPlane stopped 8-16 m past it (campaign-100:
        into the building beside one goal)."""
        r, driver = self.routes, self._driver(i)
        if driver.land_mode is None or not driver.frame.wing:
            return False
        left = float(arrival.remaining_route_m(r.waypoints[i:i + 1], r.n_waypoints[i:i + 1],
                                               self.legs[i:i + 1], state[None, :2])[0])
        if left > self._brake_reach(i):
            return False
        goal = np.r_[r.waypoints[i, int(r.n_waypoints[i]) - 1, :2], state[2]]
        return self.collider is None or not bool(self.collider.sweep_hits(
            state[None, :3], goal[None], np.array([float(r.radius[i]) + arrival.MARGIN_M]))[0])

    def _brake_reach(self, i: int) -> float:
        """How far from its landing column [m] vehicle i starts braking for it: BRAKE_FACTOR
        stopping distances from its cruise speed, plus BRAKE_MARGIN_M."""
        stop = self._driver(i).stop_distance(self.crafts[i], float(self.routes.cruise_speed[i]))
        return BRAKE_FACTOR * stop + BRAKE_MARGIN_M

    def _approaching(self, i: int) -> bool:
        """Vehicle i flies to (or hovers short of) its landing column: not out of the
        airspace yet."""
        c = self.crafts[i]
        if c.exit is None or c.exit.kind is not Exit.LAND or c.over_column or \
                c.exit_tries >= MAX_EXIT_TRIES:
            return False
        if self.t - c.approach_t > APPROACH_TIMEOUT_S:
            if not c.approach_given_up:
                c.approach_given_up = True
                self.events.append({"t": self.t, "sysid": c.sysid, "event": (
                    f"not over its landing column after {APPROACH_TIMEOUT_S:g} s: "
                    "left hovering")})
            return False
        return True

    def _over_column(self, i: int) -> bool:
        """Vehicle i hovers over its landing column: its fresh estimate within OVER_COLUMN_M
        of the axis, at most HOVER_MPS."""
        est = self.estimator.state(i, self.t)
        if est is None or est[1]:
            return False
        state = est[0]
        off = np.hypot(*(state[:2] - self.crafts[i].exit.hold.centre[:2]))
        return bool(off <= OVER_COLUMN_M and state[model.V] <= HOVER_MPS)

    def _exit_settled(self, i: int) -> bool:
        """Vehicle i's way out at the goal was taken (the holding circle acknowledged, the
        landing or loiter mode seen), or given up after MAX_EXIT_TRIES."""
        c = self.crafts[i]
        if c.exit is None:
            return True
        if c.exit_tries >= MAX_EXIT_TRIES:
            return True
        driver = self._driver(i)
        if c.exit.kind is Exit.LAND:
            # the approach is sent until acknowledged, and only then: each DO_REPOSITION
            # restarts a QuadPlane's guided flight, and re-sent every second it never
            # settled into its hover (campaign-100: two circled off into buildings)
            return c.mode == driver.land_mode if c.over_column else c.exit_acked
        return c.exit_acked if c.exit.kind is Exit.HOLD else c.mode == driver.loiter

    def _leave_airspace(self, i: int, state: np.ndarray) -> None:
        """At the goal: land vertically if the vehicle can and the column is clear, else hold
        on a clear circle (the autonomy no longer protects an arrived vehicle)."""
        c, r = self.crafts[i], self.routes
        driver = self._driver(i)
        here = state[:3].copy()
        if driver.land_mode is not None:  # it lands on its goal: flies back to it if past
            here[:2] = r.waypoints[i, int(r.n_waypoints[i]) - 1, :2]
        exclusion = float(r.radius[i])
        wing = driver.frame.wing
        # a wing's circle is sized for its fastest ground speed, downwind: at the cruise
        # airspeed alone it cannot hold a tight circle in wind and swings out of it
        speed = float(r.cruise_speed[i]) + (float(np.hypot(*self.ident.wind()[i, :2]))
                                            if wing else 0.0)
        # clear of the circles and columns taken, and of the goals still to be reached (their
        # vehicles come in to land or hold there: rush-hour-20 planes, goals 36 m apart, one
        # came in through the other's circle)
        taken = self._taken() + self._arriving(i, math.inf) + self._parked()
        found = arrival.way_out(
            self.collider, here, here[2] - c.rel_alt, exclusion, self._vtol(i), taken,
            speed, float(self.params[i, model.PHI_MAX]), float(state[model.PSI]), wing,
            level=self.hold_level)
        if found is None:  # none where it is: the one the plan checked at the goal itself
            last = int(r.n_waypoints[i]) - 1
            goal, before = r.waypoints[i, last], r.waypoints[i, last - 1]
            found = arrival.way_out(
                self.collider, goal, here[2] - c.rel_alt, exclusion, self._vtol(i), taken,
                speed, float(self.params[i, model.PHI_MAX]),
                math.atan2(goal[0] - before[0], goal[1] - before[1]), wing,
                level=self.hold_level)
        c.exit = arrival.WayOut.of(found)
        if c.exit.hold is not None:
            # a landing column or circle clear of the buildings and of the vehicles holding or
            # landing nearby; it is then taken (one chosen later keeps clear of it)
            self.holds[i] = (c.exit.hold, exclusion)
        self._resend_exit(i)
        if c.exit.kind is Exit.LAND:
            self.events.append({"t": self.t, "sysid": c.sysid, "event": "landing"})
        elif c.exit.kind is Exit.LOITER:
            self.events.append({"t": self.t, "sysid": c.sysid,
                                "event": "no clear holding circle: loitering"})
        else:
            self.events.append({"t": self.t, "sysid": c.sysid, "event": "holding",
                                "centre": np.round(c.exit.hold.centre, 1).tolist(),
                                "radius": round(c.exit.hold.radius, 1)})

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

    def _snapshot(self, wall0: float) -> dict:
        phases = dict.fromkeys(PHASES, 0)
        landing = {e["sysid"] for e in self.events if e["event"] == "landing"}
        for c in self.crafts:
            if c.phase is Phase.FAILED or c.lost:
                phases["lost"] += 1
            elif c.phase is Phase.CONNECTING:  # no heartbeat or parameters yet
                phases["preparing"] += 1
            elif c.phase is Phase.READY:  # before its departure time, or held on the ground
                phases["waiting"] += 1
            elif c.phase is Phase.ARRIVED:
                phases["landed" if c.sysid in landing and not c.armed else "arrived"] += 1
            elif c.phase in (Phase.RELEASED, Phase.REFUSED):
                phases[c.phase.value] += 1
            else:
                phases["en route" if c.phase is Phase.ENROUTE else c.phase] += 1
        s = self._stats
        return {"phases": phases, "activations": s.activations,
                "resolution_failures": s.failures, "deadline_misses": self.deadline_misses,
                "vehicle_time_s": round(self.t, 1), "wall_s": round(time.monotonic() - wall0, 1)}

    def _timed(self, stage: str, since: float) -> None:
        """Keep the longest wall time [s] a link-loop iteration took up to the end of
        ``stage`` (summary ``loop_stall_s``: what kept the loop from the vehicles)."""
        took = time.monotonic() - since
        if took > self.loop_stall.get(stage, 0.0):
            self.loop_stall[stage] = took

    def run(self, timeout_s: float = 3600.0, link_timeout_s: float = 3.0) -> dict:
        """Fly until every vehicle has arrived (or failed), ``timeout_s`` of wall time, or a
        stop (SIGINT, or SystemExit from a SIGTERM handler): airborne vehicles are then left
        in a safe state (:meth:`shutdown`) and the summary says which."""
        wall0 = time.monotonic()
        next_hb = next_progress = 0.0
        # the loop takes the GIL back from the computing worker within 1 ms, not 5 ms
        switch = sys.getswitchinterval()
        sys.setswitchinterval(min(switch, 0.001))
        try:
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
                self._timed("vehicles", now)
                self._stream_setpoints()
                if now >= next_progress:
                    self.progress.update(self._snapshot(wall0))
                    next_progress = now + PROGRESS_S
                self._timed("loop", now)
                # done when every vehicle is out of the airspace for good: a way out that a
                # lossy link ate is re-sent until taken, not left to the vehicle's failsafe
                # (a released vehicle is someone else's to fly, but while it is in the air it
                # may be re-engaged: the end waits until it is on the ground)
                if all(c.phase in (Phase.FAILED, Phase.REFUSED) or (
                        c.phase is Phase.RELEASED and (
                        not c.armed or c.rel_alt < 1.0 or c.lost)) or
                       (c.phase is Phase.ARRIVED and self._exit_settled(i) and
                        not self._approaching(i))
                       for i, c in enumerate(self.crafts)):
                    break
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

    def _summary(self, wall0: float) -> dict:
        s = self._stats
        late = sorted(set(self._first_used()) | set(self._compute_first_used))
        gaps = [c.max_setpoint_gap for c in self.crafts]
        cycles = np.array(self.cycle_ms) if self.cycle_ms else np.zeros(1)
        return {"uavs": len(self.crafts), "cpu_s": round(time.process_time(), 2),
                "arrived": sum(c.phase is Phase.ARRIVED for c in self.crafts),
                "vehicle_time_s": round(self.t, 2),
                "wall_s": round(time.monotonic() - wall0, 2),
                "ready_s": round(self.ready_s, 2),
                "max_heartbeat_gap_s": round(self.max_heartbeat_gap, 3),
                "loop_stall_s": {k: round(v, 3) for k, v in self.loop_stall.items()},
                "max_setpoint_gap_s": round(max(gaps, default=0.0), 3),
                "autonomy_cycle_ms_p50": round(float(np.percentile(cycles, 50)), 2),
                "autonomy_cycle_ms_p99": round(float(np.percentile(cycles, 99)), 2),
                "autonomy_cycles": len(self.cycle_ms),
                "deadline_misses": self.deadline_misses,
                "autonomy_period_s_max": round(self.max_cycle_period, 2),
                "fallback_steps": self.fallback_steps,
                "kernels_first_used_in_flight": late,
                "activations": s.activations, "resolution_failures": s.failures,
                "links_lost": sum(e["event"] == "link lost" for e in self.events),
                "vehicles_lost": sum(c.phase is Phase.FAILED for c in self.crafts),
                "messages_rejected": sum(c.rejected for c in self.crafts),
                "landed_at_goal": sum(e["event"] == "landing" for e in self.events),
                "holding_at_goal": sum(e["event"] == "holding" for e in self.events),
                "released": sum(c.phase is Phase.RELEASED for c in self.crafts),
                "released_why": {k: v for k, v in self.released.items()
                                 if self.crafts[self.routes.ids.index(k)].phase is Phase.RELEASED},
                "not_launched": len(self.not_launched), "not_launched_why": self.not_launched,
                "adsb_aircraft": len(self.adsb_seen),
                "stopped_by": self.stopped_by, "left_safe": self.left_safe,
                "identified": self._identified_summary(),
                "events": self.events}

    def _identified_summary(self) -> dict:
        """{sysid: what identification learnt}: wind [m/s ENU], climb/sink limits [deg],
        speed limit [m/s], bank limit [deg], tracking margin [m]."""
        p, w, m = self.ident.params(), self.ident.wind(), self.ident.margin()
        return {str(c.sysid): {"wind_mps": np.round(w[i, :2], 2).tolist(),
                               "gamma_max_deg": round(math.degrees(p[i, model.GAMMA_MAX]), 1),
                               "gamma_min_deg": round(math.degrees(p[i, model.GAMMA_MIN]), 1),
                               "v_max_mps": round(float(p[i, model.V_MAX]), 1),
                               "phi_max_deg": round(math.degrees(p[i, model.PHI_MAX]), 1),
                               "margin_m": round(float(m[i]), 1)}
                for i, c in enumerate(self.crafts)}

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


__all__ = ["COMPANION_COMPID", "CompanionRuntime"]

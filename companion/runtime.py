"""The companion process: MAVLink links + estimation + planner + autonomy -> guided setpoints.

Per vehicle: wait for its heartbeat, read the parameters the prediction model needs, switch to
GUIDED, arm and take off at the departure time; a few metres up, hand over to guided flight of
the planned route (SET_POSITION_TARGET_GLOBAL_INT to the current leg's end, shifted and raised
by the autonomy's manoeuvre references; DO_CHANGE_SPEED for speed changes), re-sent every
second, so the climb to the mission altitude happens on the route, seen by the autonomy. At the
goal a VTOL lands (QLAND) when the column below is clear; anything else holds on a circle clear
of the terrain and of other holding vehicles (:mod:`companion.arrival`). The autonomy is
the same :class:`companion.autonomy.Autonomy` the in-process simulator runs; its clock is the
vehicles' (time_boot_ms of their telemetry), not this process' wall clock.
"""

from __future__ import annotations

import math
import select
import socket
import time
from dataclasses import dataclass, field

import numpy as np

from companion import arrival, guidance, model
from companion.autonomy import Autonomy, FleetEstimate
from companion.avoidance.config import AvoidanceConfig
from companion.avoidance.prediction import predict
from companion.estimation import FleetEstimator
from companion.mavlink import codec
from companion.mavlink.geo import deg_to_e7
from companion.mavlink.link import COMPANION_COMPID, open_link
from companion.routes import Routes

CONTROL_PERIOD_S = 0.25  # vehicle time between autonomy steps
RESEND_S = 1.0  # guided targets are re-sent this often (vehicle time)
ARRIVE_M = 20.0
#: Take-off climbs straight ahead to this height [m], then the route takes over.
HANDOFF_HEIGHT_M = 10.0
PARAMS_FOR_MODEL = {"RLL2SRV_TCONST": model.TAU_PHI, "PTCH2SRV_TCONST": model.TAU_GAMMA,
                    "TECS_TIME_CONST": model.TAU_V, "AIRSPEED_MIN": model.V_MIN,
                    "AIRSPEED_MAX": model.V_MAX}
PARAMS_READ = (*PARAMS_FOR_MODEL, "Q_ENABLE", "Q_WP_SPEED_UP")
#: Values the companion believes of those parameters (anything else is a corrupt reply).
PARAM_RANGES = {"RLL2SRV_TCONST": (0.01, 10.0), "PTCH2SRV_TCONST": (0.01, 10.0),
                "TECS_TIME_CONST": (0.05, 60.0), "AIRSPEED_MIN": (0.1, 200.0),
                "AIRSPEED_MAX": (0.1, 300.0), "Q_ENABLE": (0.0, 2.0),
                "Q_WP_SPEED_UP": (10.0, 2000.0)}
#: VTOL climb rate assumed when the vehicle does not say (ArduPlane's Q_WP_SPEED_UP) [m/s].
DEFAULT_CLIMB_MPS = 2.5
LOOKAHEAD_S = 2.0  # guided target lead time [s] ...
LOOKAHEAD_MIN_M = 20.0  # ... and minimum distance [m]
AHEAD_DT_S = 0.1  # step of the look-ahead prediction [s]
EXIT_COMMANDS = (85, 192)  # MAV_CMD_NAV_VTOL_LAND, MAV_CMD_DO_REPOSITION
PARAM_WAIT_S = 10.0  # wall time to wait for the parameters before taking off anyway


@dataclass
class Craft:
    """Companion-side bookkeeping of one vehicle."""

    sysid: int
    link: object
    phase: str = "connecting"  # connecting, ready, climbing, enroute, arrived, failed
    last_heard: float = -math.inf  # wall clock of the last message (link health)
    lost: bool = False
    target: np.ndarray | None = None
    sent_at: float = -math.inf
    speed_sent: float = 0.0
    home_alt: float = 0.0  # [m AMSL]
    rel_alt: float = 0.0  # height above home [m]
    params: dict = field(default_factory=dict)
    mode: int = -1  # custom_mode of the last heartbeat
    mode_asked: float = -math.inf  # vehicle time of the last mode request
    params_asked: float = -math.inf  # wall clock of the parameter requests
    armed_seen: bool = False  # armed since take-off was commanded
    armed: bool = False  # as the last heartbeat says
    clock: float = -math.inf  # latest accepted time_boot_ms of its position reports [s]
    rejected: int = 0  # implausible messages ignored
    params_again: float = -math.inf  # wall clock of the last repeated parameter request
    takeoff: tuple = ()  # (command, altitude) of the take-off
    started_at: float = math.inf  # vehicle time take-off was commanded [s]
    exit_command: object = None  # how it leaves the airspace at the goal (re-sent)
    exit_sent: float = -math.inf  # vehicle time it was last sent
    takeoff_sent: float = -math.inf  # vehicle time the take-off was last (re)sent
    exit_tries: int = 0
    ground_hold: bool = False  # its departure waits for traffic over its column
    exit_acked: bool = False
    handoff: float = 0.0  # height above home at which the route takes over [m]


def plausible_position(msg) -> bool:
    """A GLOBAL_POSITION_INT on the globe, within 10 km of sea level and home, below 300 m/s."""
    return (abs(msg.lat) <= 900_000_000 and abs(msg.lon) <= 1_800_000_000
            and abs(msg.alt) <= 10_000_000 and abs(msg.relative_alt) <= 10_000_000
            and max(abs(msg.vx), abs(msg.vy), abs(msg.vz)) <= 30_000)


def lookahead(speed: float) -> float:
    """Carrot distance [m] ahead of the vehicle's projection on its leg."""
    return max(LOOKAHEAD_MIN_M, LOOKAHEAD_S * float(speed))


def carrot(a: np.ndarray, b: np.ndarray, p: np.ndarray, offset: float, ahead: float
           ) -> np.ndarray:
    """Guided target (2,) [m] on leg a->b (shifted ``offset`` m to the right), ``ahead`` m
    past the projection of position p (2,), at most the leg's end.

    A GUIDED autopilot flies straight at its target; chasing a point on the route (not the
    leg's end) makes it converge onto the route line the autonomy predicts, instead of flying
    a line parallel to it from wherever it happens to be.
    """
    d = b - a
    length = float(np.hypot(d[0], d[1]))
    if length < 1e-9:
        return b.copy()
    u = d / length
    right = np.array([u[1], -u[0]])
    a_off = a + offset * right
    s = float(np.clip(np.dot(p - a_off, u), 0.0, length))
    return a_off + min(s + ahead, length) * u


class CompanionRuntime:
    """Fly ``routes`` (planned, validated) with vehicles reachable on ``urls``."""

    def __init__(self, routes: Routes, urls: list[str], geo: codec.GeoFrame, collider=None,
                 avoidance: AvoidanceConfig | None = None, gcs: tuple[str, int] | None = None,
                 sysids: list[int] | None = None, vtol: list[bool] | None = None,
                 view=None, signing_key: bytes | None = None) -> None:
        n = len(routes)
        links = [open_link(u, signing_key, k) for k, u in enumerate(urls)]
        sysids = list(range(1, n + 1)) if sysids is None else list(sysids)
        self.crafts = [Craft(sysids[i], links[i] if len(links) == n else links[0])
                       for i in range(n)]
        self.index = {s: i for i, s in enumerate(sysids)}  # sysid -> vehicle row
        # what the mission's vehicle classes say, until the vehicle's Q_ENABLE says otherwise
        self.vtol_class = [False] * n if vtol is None else list(vtol)
        self.links = links
        self.routes = routes
        self.geo = geo
        self.params = routes.params.copy()
        self.collider = collider
        self.holds: list[tuple[arrival.Hold, float]] = []  # taken holding circles
        self.autonomy = Autonomy(routes, collider, avoidance or AvoidanceConfig())
        self.estimator = FleetEstimator(n)
        self.legs = np.zeros(n, dtype=np.int64)
        self.gains = guidance.design_gains(routes.params, routes.cruise_speed).array
        self.t = 0.0  # vehicle time [s]
        self.next_control = 0.0
        self.gcs = None
        if gcs is not None:
            self.gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.gcs_addr = gcs
        self.events: list[dict] = []
        # optional fleet view (companion.telemetry.rerun_view.FleetView): the estimates,
        # the autonomy's cycles and the events, on vehicle time
        self.view = view
        self._viewed_cycle = None
        self._viewed_events = 0

    # -- wire ----------------------------------------------------------------------------------

    def _send_heartbeats(self) -> None:
        from pymavlink.dialects.v20 import ardupilotmega as mav

        for link in self.links:
            link.mav.heartbeat_send(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID,
                                    0, 0, mav.MAV_STATE_ACTIVE)

    def _poll(self, timeout: float) -> None:
        fds = []
        for link in self.links:
            try:
                fds.append(link.port.fileno())
            except (AttributeError, OSError, ValueError):  # reconnecting
                continue
        fds = [fd for fd in fds if fd >= 0]
        if fds:
            select.select(fds, [], [], timeout)
        else:  # every link down: wait instead of spinning
            time.sleep(timeout)
        for link in self.links:
            while True:
                try:
                    msg = link.recv_msg()
                except Exception:  # a broken frame or a dropped link must not stop the loop
                    msg = None
                if msg is None:
                    break
                self._on_message(msg)

    def _on_message(self, msg) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return
        i = self.index.get(msg.get_srcSystem(), -1)
        if i < 0 or msg.get_srcComponent() != 1:
            return
        c = self.crafts[i]
        c.last_heard = time.monotonic()
        if c.lost:
            c.lost = False
            self.events.append({"t": self.t, "sysid": c.sysid, "event": "link regained"})
        if self.gcs is not None:
            self.gcs.sendto(msg.get_msgbuf(), self.gcs_addr)
        if kind == "HEARTBEAT":
            c.mode = msg.custom_mode
            armed = bool(msg.base_mode & 128)  # MAV_MODE_FLAG_SAFETY_ARMED
            c.armed = armed
            if armed and c.phase in ("climbing", "enroute"):
                c.armed_seen = True
            elif c.armed_seen and not armed and c.phase in ("climbing", "enroute"):
                c.phase = "failed"  # disarmed in flight: crashed or landed by someone else
                self.events.append({"t": self.t, "sysid": c.sysid,
                                    "event": "disarmed in flight: vehicle lost"})
            if c.phase == "connecting":
                c.phase = "ready"
                for name in PARAMS_READ:  # the prediction model uses the vehicle's own values
                    c.link.mav.param_request_read_send(c.sysid, 1, name.encode(), -1)
                c.params_asked = time.monotonic()
        elif kind == "GLOBAL_POSITION_INT":
            t = msg.time_boot_ms / 1000.0
            if not plausible_position(msg) or (c.clock > -math.inf and
                                               not c.clock - 1.0 <= t <= c.clock + 30.0):
                c.rejected += 1  # off the globe, or a clock leap: not this vehicle's truth
                return
            c.clock = max(c.clock, t)
            self.t = max(self.t, t)
            p = self.geo.geodetic_to_enu(msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1000.0)
            v = codec.ned_to_enu(np.array([msg.vx, msg.vy, msg.vz]) / 100.0)
            self.estimator.update(i, t, np.array(p), v)
            c.home_alt = msg.alt / 1000.0 - msg.relative_alt / 1000.0
            c.rel_alt = msg.relative_alt / 1000.0
        elif kind == "ATTITUDE":
            self.estimator.set_attitude(i, msg.roll, msg.pitch, msg.yaw)
        elif kind == "COMMAND_ACK" and msg.command in EXIT_COMMANDS and msg.result == 0:
            c.exit_acked = True  # the way out at the goal was taken (MAV_RESULT_ACCEPTED)
        elif kind == "PARAM_VALUE" and msg.param_id in PARAMS_READ:
            lo, hi = PARAM_RANGES[msg.param_id]
            if lo <= msg.param_value <= hi:  # NaN fails too
                c.params[msg.param_id] = float(msg.param_value)
            else:
                c.rejected += 1

    def _command(self, c: Craft, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        c.link.mav.command_long_send(c.sysid, 1, command, 0, *p)

    def _set_mode(self, c: Craft, mode: int) -> None:
        from pymavlink.dialects.v20 import ardupilotmega as mav

        self._command(c, mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)

    def _goto(self, c: Craft, enu: np.ndarray) -> None:
        from pymavlink.dialects.v20 import ardupilotmega as mav

        lat, lon, alt = self.geo.enu_to_geodetic(*enu)
        c.link.mav.set_position_target_global_int_send(
            0, c.sysid, 1, mav.MAV_FRAME_GLOBAL_INT, 0x0DF8, deg_to_e7(lat), deg_to_e7(lon),
            float(alt), 0, 0, 0, 0, 0, 0, 0, 0)

    # -- behaviour -------------------------------------------------------------------------------

    def _start(self, i: int) -> None:
        from pymavlink.dialects.v20 import ardupilotmega as mav

        c = self.crafts[i]
        if "Q_ENABLE" not in c.params and time.monotonic() - c.params_asked < PARAM_WAIT_S:
            if time.monotonic() - c.params_again > 1.0:  # a lossy link: ask again
                c.params_again = time.monotonic()
                for name in PARAMS_READ:
                    if name not in c.params:
                        c.link.mav.param_request_read_send(c.sysid, 1, name.encode(), -1)
            return  # decide how to take off once the vehicle said what it is
        alt = float(self.routes.altitude[i])
        start = self.routes.waypoints[i, 0]
        vertical = arrival.vertical_departure(self.collider, start[:2], alt, 0.0,
                                              float(self.routes.radius[i]), self._vtol(i))
        if vertical and not self._climb_clear(i, start[:2], alt):
            if not c.ground_hold:  # a ground hold: take off once the column is free
                c.ground_hold = True
                self.events.append({"t": self.t, "sysid": c.sysid,
                                    "event": "departure held: traffic over its column"})
            return
        # no mode change before the take-off: a reordered GUIDED arriving after the take-off
        # command would end the climb at ground level (GUIDED is asked at the hand-over)
        self._command(c, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        if vertical:
            # straight up over the start, clear of the buildings the route's first leg
            # passes below the mission altitude
            c.takeoff = (mav.MAV_CMD_NAV_VTOL_TAKEOFF, alt)
            c.handoff = alt
        else:
            c.handoff = min(HANDOFF_HEIGHT_M, alt)
            c.takeoff = (mav.MAV_CMD_NAV_TAKEOFF, c.handoff)
        self._command(c, c.takeoff[0], 0, 0, 0, 0, 0, 0, c.takeoff[1])
        c.started_at = self.t
        c.phase = "climbing"
        self.events.append({"t": self.t, "sysid": c.sysid, "event": "takeoff"})

    def _climb_clear(self, i: int, xy: np.ndarray, top: float) -> bool:
        """A vertical climb over ``xy`` to ``top`` keeps clear of the airborne vehicles (as the
        autonomy last predicted them) and of the holding circles and landing columns."""
        exclusion = float(self.routes.radius[i])
        if not arrival.column_free(xy, top, 0.0, exclusion, self.holds):
            return False
        rec = self.autonomy.last_cycle
        if rec is None or not len(rec.vehicles):
            return True
        rate = self.crafts[i].params.get("Q_WP_SPEED_UP", DEFAULT_CLIMB_MPS * 100.0) / 100.0
        return arrival.climb_clear(xy, 0.0, top, rate, exclusion, rec.predicted,
                                   self.routes.radius[rec.vehicles], rec.dt,
                                   delay=self.t - rec.t)

    def _apply_params(self, i: int) -> None:
        for name, col in PARAMS_FOR_MODEL.items():
            if name in self.crafts[i].params:
                self.params[i, col] = self.crafts[i].params[name]

    def _control(self) -> None:
        n = len(self.crafts)
        state = np.zeros((n, 7))
        state[:, model.V] = 1.0
        airborne = np.zeros(n, dtype=bool)
        for i, c in enumerate(self.crafts):
            est = self.estimator.state(i, self.t)
            if est is None:
                continue
            state[i], stale = est
            if c.phase == "climbing" and c.rel_alt >= c.handoff - 3.0:
                self._apply_params(i)
                c.phase = "enroute"
            if c.phase == "enroute" and c.mode != codec.PlaneMode.GUIDED and \
                    self.t - c.mode_asked > 1.0:
                self._set_mode(c, codec.PlaneMode.GUIDED)  # setpoints only count in GUIDED
                c.mode_asked = self.t
            airborne[i] = c.phase == "enroute" and not stale
        refs = self.autonomy.step(FleetEstimate(self.t, state, self.legs, airborne))
        if self.view is not None:
            self._log_view(state)
        idx = np.flatnonzero(airborne)
        if not len(idx):
            return
        r = self.routes
        _, new_leg, done, _ = guidance.follow_routes(
            state[idx], model.velocity(state[idx]), r.waypoints[idx], r.n_waypoints[idx],
            self.legs[idx], refs.altitude[idx], refs.speed[idx], refs.lateral_offset[idx],
            self.gains[idx], self.params[idx], np.full(len(idx), ARRIVE_M))
        self.legs[idx] = new_leg
        ahead = self._ahead(state, idx, refs)
        for k, i in enumerate(idx):
            c = self.crafts[i]
            if done[k]:
                c.phase = "arrived"
                self.events.append({"t": self.t, "sysid": c.sysid, "event": "arrived"})
                self._leave_airspace(i, state[i])
                continue
            if np.isfinite(ahead[k, 0]):
                target = np.r_[ahead[k, :2], refs.altitude[i]]
            else:  # predicted to arrive within the look-ahead: chase the route's end
                target = np.r_[carrot(r.waypoints[i, new_leg[k], :2],
                                      r.waypoints[i, new_leg[k] + 1, :2], state[i, :2],
                                      refs.lateral_offset[i], lookahead(refs.speed[i])),
                               refs.altitude[i]]
            if c.target is None or np.linalg.norm(target - c.target) > 0.5 or \
                    self.t - c.sent_at >= RESEND_S:
                self._goto(c, target)
                c.target, c.sent_at = target, self.t
            if abs(refs.speed[i] - c.speed_sent) > 0.05:
                from pymavlink.dialects.v20 import ardupilotmega as mav

                self._command(c, mav.MAV_CMD_DO_CHANGE_SPEED, 0, float(refs.speed[i]), -1)
                c.speed_sent = float(refs.speed[i])

    def _vtol(self, i: int) -> bool:
        q = self.crafts[i].params.get("Q_ENABLE")
        return self.vtol_class[i] if q is None else q >= 1

    def _log_view(self, state: np.ndarray) -> None:
        from companion.telemetry import scene

        view, a = self.view, self.autonomy
        if a.last_cycle is not None and a.last_cycle is not self._viewed_cycle:
            self._viewed_cycle = a.last_cycle
            view.log_autonomy_cycle(a.last_cycle)
        for e in self.events[self._viewed_events:]:
            i = self.index.get(e["sysid"])
            view.log_event(e["t"], e["event"].split(":")[0].replace(" ", "_"),
                           f"sysid {e['sysid']}: {e['event']}", () if i is None else (i,))
        self._viewed_events = len(self.events)
        if not view.due(self.t):
            return
        phase = np.array([c.phase for c in self.crafts])
        lost = np.array([c.lost for c in self.crafts])
        status = scene.fleet_status(
            len(self.crafts), waiting=np.isin(phase, ("connecting", "ready")),
            resolving=a.manoeuvring(self.t), failsafe=lost, collided=phase == "failed",
            arrived=phase == "arrived")
        view.log_fleet(self.t, state[:, :3], state[:, model.PSI], status, self.routes.radius)
        if view.stats_due(self.t):
            view.log_stats(self.t, {
                "active_uavs": int(np.isin(phase, ("climbing", "enroute")).sum()),
                "predicted_conflicts": len(a.last_cycle.conflicts) if a.last_cycle else 0,
                "activations": a.stats.activations, "resolution_failures": a.stats.failures,
                "links_lost": int(lost.sum())})

    def _ahead(self, state: np.ndarray, idx: np.ndarray, refs) -> np.ndarray:
        """(len(idx), 3) where the autonomy's own model puts each vehicle one look-ahead from
        now, flying its route and current intent (NaN if it arrives before).

        The guided target is that point: the autopilot flying straight at a point that runs
        ahead on the predicted path follows the path the autonomy checked (corners included),
        not a chord of it."""
        r, a, it = self.routes, self.autonomy, self.autonomy.intent
        look = np.array([lookahead(v) for v in refs.speed[idx]]) / np.maximum(
            refs.speed[idx], 1.0)  # [s]
        steps = int(np.ceil(look.max() / AHEAD_DT_S))

        def take(x):
            return np.ascontiguousarray(x[idx])

        traj, _, _ = predict(take(state), take(r.waypoints), take(r.n_waypoints),
                             take(self.legs), take(r.altitude), take(r.cruise_speed),
                             take(self.gains), take(self.params), take(a.accept), take(it.t0),
                             take(it.t1), take(it.dh), take(it.dlat), take(it.dv), self.t,
                             AHEAD_DT_S, steps)
        k = np.minimum(np.ceil(look / AHEAD_DT_S).astype(np.int64), steps)
        return traj[np.arange(len(idx)), k]

    def _resend_exit(self, c: Craft) -> None:
        from pymavlink.dialects.v20 import ardupilotmega as mav

        if c.exit_command[0] == "qland":
            _, lat, lon = c.exit_command
            self._command(c, mav.MAV_CMD_NAV_VTOL_LAND, 0, 0, 0, math.nan, lat, lon, math.nan)
        else:
            c.link.mav.command_int_send(c.sysid, 1, *c.exit_command)
        c.exit_sent = self.t
        c.exit_tries += 1

    def _retry(self, c: Craft) -> None:
        """Commands a lossy link may have eaten: take-off and the way out at the goal."""
        from pymavlink.dialects.v20 import ardupilotmega as mav

        if c.phase == "climbing" and self.t - c.started_at > 2.0 and c.rel_alt < 1.0 and \
                self.t - c.takeoff_sent > 2.0:
            if not c.armed:
                self._command(c, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            if c.mode != codec.PlaneMode.TAKEOFF:
                self._command(c, c.takeoff[0], 0, 0, 0, 0, 0, 0, c.takeoff[1])
            c.takeoff_sent = self.t
        if c.phase == "arrived" and c.exit_command is not None and \
                self.t - c.exit_sent > RESEND_S:
            done = c.exit_acked or (c.exit_command[0] == "qland" and
                                    c.mode == codec.PlaneMode.QLAND)
            if not done and c.exit_tries < 30:  # both commands are idempotent
                self._resend_exit(c)

    def _leave_airspace(self, i: int, state: np.ndarray) -> None:
        """At the goal: land vertically if the vehicle can and the column is clear, else hold
        on a clear circle (the autonomy no longer protects an arrived vehicle)."""
        from pymavlink.dialects.v20 import ardupilotmega as mav

        c, r = self.crafts[i], self.routes
        here = state[:3].copy()
        exclusion = float(r.radius[i])
        hold = arrival.way_out(self.collider, here, here[2] - c.rel_alt, exclusion,
                               self._vtol(i), self.holds, float(r.cruise_speed[i]),
                               float(self.params[i, model.PHI_MAX]), float(state[model.PSI]))
        if hold is not None and hold.floor is not None:
            # a landing column clear of the buildings and of the vehicles holding or landing
            # nearby; it is then taken (a holding circle chosen later keeps clear of it)
            self.holds.append((hold, exclusion))
            lat, lon, _ = self.geo.enu_to_geodetic(*hold.centre)
            c.exit_command = ("qland", lat, lon)  # straight down the checked column
            self._resend_exit(c)
            self.events.append({"t": self.t, "sysid": c.sysid, "event": "landing"})
            return
        if hold is None:
            self._set_mode(c, codec.PlaneMode.LOITER)
            self.events.append({"t": self.t, "sysid": c.sysid,
                                "event": "no clear holding circle: loitering"})
            return
        self.holds.append((hold, exclusion))
        lat, lon, alt = self.geo.enu_to_geodetic(*hold.centre)
        c.exit_command = (mav.MAV_FRAME_GLOBAL, mav.MAV_CMD_DO_REPOSITION, 0, 0,
                          float(r.cruise_speed[i]), mav.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE,
                          hold.radius, math.nan, deg_to_e7(lat), deg_to_e7(lon), float(alt))
        self._resend_exit(c)
        self.events.append({"t": self.t, "sysid": c.sysid, "event": "holding",
                            "centre": np.round(hold.centre, 1).tolist(),
                            "radius": round(hold.radius, 1)})

    def run(self, timeout_s: float = 3600.0, link_timeout_s: float = 3.0) -> dict:
        """Fly until every vehicle has arrived (or failed) or ``timeout_s`` of wall time."""
        wall0 = time.monotonic()
        next_hb = 0.0
        try:
            while time.monotonic() - wall0 < timeout_s:
                now = time.monotonic()
                if now >= next_hb:
                    self._send_heartbeats()
                    next_hb = now + 0.5
                self._poll(0.02)
                for i, c in enumerate(self.crafts):
                    if c.phase == "ready" and self.t >= self.routes.departure[i]:
                        self._start(i)
                    self._retry(c)
                    if c.last_heard > -math.inf and now - c.last_heard > link_timeout_s \
                            and not c.lost:
                        c.lost = True
                        self.events.append({"t": self.t, "sysid": c.sysid,
                                            "event": "link lost"})
                if self.t >= self.next_control:
                    self.next_control = self.t + CONTROL_PERIOD_S
                    self._control()
                if all(c.phase in ("arrived", "failed") for c in self.crafts):
                    break
        finally:
            self.shutdown()
            if self.view is not None:
                self.view.close()
        s = self.autonomy.stats
        return {"uavs": len(self.crafts), "cpu_s": round(time.process_time(), 2),
                "arrived": sum(c.phase == "arrived" for c in self.crafts),
                "vehicle_time_s": round(self.t, 2),
                "wall_s": round(time.monotonic() - wall0, 2),
                "activations": s.activations, "resolution_failures": s.failures,
                "links_lost": sum(e["event"] == "link lost" for e in self.events),
                "vehicles_lost": sum(c.phase == "failed" for c in self.crafts),
                "messages_rejected": sum(c.rejected for c in self.crafts),
                "landed_at_goal": sum(e["event"] == "landing" for e in self.events),
                "holding_at_goal": sum(e["event"] == "holding" for e in self.events),
                "events": self.events}

    def shutdown(self) -> None:
        """Leave every airborne vehicle loitering (never falling out of the sky)."""
        for c in self.crafts:
            if c.phase in ("climbing", "enroute"):
                self._set_mode(c, codec.PlaneMode.LOITER)
        if self.gcs is not None:
            self.gcs.close()


__all__ = ["COMPANION_COMPID", "CompanionRuntime"]

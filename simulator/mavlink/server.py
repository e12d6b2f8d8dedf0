"""The simulator process: N simulated vehicles, each one MAVLink system on its own endpoints.

One selector loop for every socket of every vehicle (TCP server 5760 + 10 i like ArduPilot SITL,
optional UDP out to a GCS and to the companion), batched physics for all vehicles at a fixed
step on simulated time (real time x ``speedup``), per-link telemetry schedules, MAVLink 2
signing and a .tlog per vehicle. This is the I/O edge: it alone reads the wall clock. The
sockets and links are :mod:`simulator.mavlink.links`' (the server's base); here the fleet, the
loop, telemetry, dispatch to the autopilots and the ground truth.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.errors import FieldError
from companion.mavlink import codec
from companion.mavlink.frames import Frame
from companion.mavlink.tlog import TlogWriter
from simulator.environment import Environment
from simulator.mavlink import conformance, downlink
from simulator.mavlink.airframe import Airframe
from simulator.mavlink.autopilot import make_autopilot
from simulator.mavlink.geocache import StepGeo
from simulator.mavlink.links import DEFAULT_RATES, STREAM_GROUPS, LinkEndpoints
from simulator.mavlink.params import default_params
from simulator.traffic import ADSB_PERIOD_S, Intruders, in_range, too_close

PHYSICS_DT_S = 0.05
TICK_S = 0.1
#: Simulated time may lag the (sped-up) wall clock by this much before it is slowed down [s].
MAX_LAG_S = 0.25
MAX_STEPS_PER_LOOP = 4  # physics steps between two rounds of I/O


@dataclass(frozen=True)
class VehicleSpec:
    """One simulated vehicle: home (ENU, z = ground) [m], heading [rad], class, radius [m]."""

    home: tuple[float, float, float]
    heading: float
    vehicle_class: str = "fixed-wing-small"
    radius: float = 2.0
    cruise: float | None = None
    sysid: int | None = None  # MAVLink system id; None = position in the list + 1
    frame: str | None = None  # plane, quadplane or copter; None = the class's frame


@dataclass(frozen=True)
class ServerConfig:
    """Where and how the simulator serves.

    Attributes
    ----------
    host : str
        Bind address (127.0.0.1 by default: nothing is exposed beyond this machine).
    base_port : int
        Vehicle i listens on TCP base_port + 10 i.
    gcs : (host, port) or None
        UDP out to a ground station (all vehicles to one port, as SITL + MAVProxy --out).
    companion : (host, port) or None
        UDP out to the companion, vehicle i to port + i.
    speedup : float
        Simulated seconds per wall second.
    signing_key : bytes or None
        32-byte MAVLink 2 signing key: sign everything, drop unsigned/badly signed input.
    log_dir : Path or None
        Where vehicle_<sysid>.tlog, ground_truth.jsonl and conformance.jsonl go.
    environment : simulator.environment.Environment or None
        Wind, turbulence, GPS and parameter mismatch (SIM_* parameters of every vehicle).
    traffic : simulator.traffic.Intruders or None
        Uncontrolled aircraft: flown, reported by every vehicle as ADSB_VEHICLE, and checked
        for losses of separation against the vehicles.
    strict : bool
        Print every conformance entry (:mod:`simulator.mavlink.conformance`) to stderr as it
        happens (they are always collected and logged).
    """

    host: str = "127.0.0.1"
    base_port: int = 5760
    gcs: tuple[str, int] | None = None
    companion: tuple[str, int] | None = None
    speedup: float = 1.0
    signing_key: bytes | None = None
    log_dir: Path | None = None
    environment: Environment | None = None  # SITL disturbances (None: SITL's defaults)
    traffic: Intruders | None = None
    strict: bool = False

def _check_fleet_size(specs: list[VehicleSpec]) -> None:
    if not specs:
        raise FieldError("vehicles", "at least one vehicle is needed")
    if len(specs) > 254:
        raise FieldError("vehicles", f"at most 254 vehicles (one MAVLink sysid each), "
                        f"got {len(specs)}")


def _load_physics_kernels(homes: np.ndarray, params: np.ndarray, collider) -> None:
    """Load (or compile) the numba physics now: lazily, at the first take-off, it stalled
    every endpoint of the process for one to three seconds.

    Two vehicles flying, one as a multirotor: every kernel of the step, the separation check
    (two airborne) included, is loaded now (a test checks no kernel is first used at a
    take-off)."""
    warm = Airframe(np.repeat(homes[:1], 2, axis=0) + [[0.0, 0.0, 1000.0],
                                                        [5.0, 0.0, 1000.0]],
                    np.zeros(2), np.repeat(params[:1], 2, axis=0), np.ones(2), collider)
    warm.launch(0)
    warm.launch(1)
    warm.hover_at(1, warm.state[1, :2], 1010.0, 2.5, 1.5, 5.0)
    warm.step(PHYSICS_DT_S)


class SimulatorServer(LinkEndpoints):
    """The simulated fleet behind MAVLink endpoints. Use :meth:`run` (blocking)."""

    def __init__(self, specs: list[VehicleSpec], config: ServerConfig, terrain=None, *,
                 index_offset: int = 0, clock=None, step_sink=None, truth_sink=None) -> None:
        """``specs`` are vehicles ``index_offset`` .. ``index_offset + len(specs) - 1`` of the
        fleet (ports, tlog names and default sysids follow the fleet index). Hooks for a fleet
        split over processes (:mod:`simulator.mavlink.workers`), all None in one process:
        ``clock`` (``now()`` [s], ``wait_s(next_step)`` [s]) replaces the wall clock;
        ``step_sink(server)`` is called after every physics step and then losses of separation
        are left to it; ``truth_sink(record)`` receives the ground-truth records instead of
        ``ground_truth.jsonl``."""
        from companion.model import ModelParams
        from companion.vehicles import load_vehicle_classes

        _check_fleet_size(specs)
        classes = load_vehicle_classes()
        self.config = config
        self.index_offset = index_offset
        self.clock = clock
        self.step_sink = step_sink
        self.truth_sink = truth_sink
        from companion.terrain.mesh import Frame as MeshFrame

        self.geo = codec.GeoFrame.from_frame(terrain.mesh.frame if terrain is not None
                                             else MeshFrame())
        homes = np.array([s.home for s in specs], float)
        params = ModelParams.from_classes([classes[s.vehicle_class] for s in specs]).array
        self.air = Airframe(homes, np.array([s.heading for s in specs]), params,
                            np.array([s.radius for s in specs]),
                            terrain.collider if terrain is not None else None,
                            config.environment, PHYSICS_DT_S, index_offset)
        _load_physics_kernels(homes, params, self.air.collider)
        self.pilots = [self._make_pilot(i, s, classes[s.vehicle_class], homes[i])
                       for i, s in enumerate(specs)]
        # the vehicles navigate by (and the SIM_ disturbances come from) their own tables
        self.air.bind_params([p.params for p in self.pilots], [p.frame for p in self.pilots])
        # telemetry reports the GPS-based estimate (positions) and the raw fixes (GPS_RAW_INT),
        # each array converted to lat/lon once per physics step
        self.geo_now = StepGeo(self.geo, self.air.reported_pos)
        self.geo_fix = StepGeo(self.geo, self.air.gps.fix_pos)
        self._init_links()
        self.t = 0.0
        self.time_slipped = 0.0  # simulated seconds given up to CPU starvation
        self.overlaps: set[tuple[int, int]] = set()
        self.traffic_close: set[tuple[int, int]] = set()  # (vehicle, aircraft) too close now
        self.next_adsb = 0.0
        self.tlogs = []
        self.truth_log = None
        self.truth_events: list[dict] = []
        self.conformance_log = None
        self.conformance: list[dict] = []  # what a peer sent that the firmware refuses/ignores
        self._open_logs()
        self._open_endpoints()

    def _make_pilot(self, i: int, spec: VehicleSpec, cls, home: np.ndarray):
        """Vehicle i's autopilot: the spec's frame (else its class's), sysid (else its fleet
        index + 1) and cruise speed (else 1.3 v_min within the class's limits)."""
        cruise = spec.cruise or float(np.clip(1.3 * cls.v_min, cls.v_min, cls.v_max))
        sysid = spec.sysid if spec.sysid is not None else self.index_offset + i + 1
        frame = Frame(spec.frame or cls.frame)
        return make_autopilot(i, sysid, self.air, self.geo,
                              default_params(sysid, cls, cruise, frame), home, frame)

    def _open_logs(self) -> None:
        """A .tlog per vehicle, ground_truth.jsonl (unless a truth sink takes the records) and
        conformance.jsonl in the configured log directory, if any."""
        c = self.config
        if c.log_dir is not None:
            c.log_dir.mkdir(parents=True, exist_ok=True)
            self.tlogs = [TlogWriter(c.log_dir / f"vehicle_{self.index_offset + i + 1}.tlog")
                          for i in range(len(self.pilots))]
            if self.truth_sink is None:
                self.truth_log = open(c.log_dir / "ground_truth.jsonl", "a")
            # every worker appends whole lines to the one file
            self.conformance_log = open(c.log_dir / "conformance.jsonl", "a")

    # -- telemetry and replies -------------------------------------------------------------------

    def _telemetry(self, i: int, msg_id: int):
        """Vehicle i's message ``msg_id`` now (None: one it does not send)."""
        p = self.pilots[i]
        s, v = self.air.reported(i)  # the GPS-based estimate, not the truth
        boot_ms = int(self.t * 1000) & 0xFFFFFFFF
        alt_amsl = self.geo.alt0 + float(s[2])
        if msg_id == mav.MAVLINK_MSG_ID_HEARTBEAT:
            return p.heartbeat()
        if msg_id == mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            return downlink.global_position_int(s, v, self.geo_now, p.home_alt, boot_ms)
        if msg_id == mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            # relative to the EKF origin (GCS_MAVLINK::send_local_position)
            return downlink.local_position_ned(s - np.r_[p.origin, np.zeros(4)], v, boot_ms)
        if msg_id == mav.MAVLINK_MSG_ID_ATTITUDE:
            return downlink.attitude(s, np.zeros(3), boot_ms)
        if msg_id == mav.MAVLINK_MSG_ID_VFR_HUD:
            return downlink.vfr_hud(s, v, 50 if p.flying else 0, alt_amsl)
        if msg_id == mav.MAVLINK_MSG_ID_GPS_RAW_INT:
            fix, fix_v = self.air.gps_fix(i)
            return downlink.gps_raw_int(np.r_[fix, s[3:]], fix_v, self.geo_fix, boot_ms * 1000)
        if msg_id == mav.MAVLINK_MSG_ID_SYS_STATUS:
            return downlink.sys_status(100, 12600)
        if msg_id == mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return downlink.extended_sys_state(p.landed_state(), p.vtol_state())
        if msg_id == mav.MAVLINK_MSG_ID_BATTERY_STATUS:
            return downlink.battery_status(100, 12600)
        if msg_id == mav.MAVLINK_MSG_ID_MISSION_CURRENT:
            return downlink.mission_current(p.mission_current, len(p.mission))
        if msg_id == mav.MAVLINK_MSG_ID_SYSTEM_TIME:
            return downlink.system_time(int(time.time() * 1e6), boot_ms)
        if msg_id == mav.MAVLINK_MSG_ID_HOME_POSITION:
            return p.home_position(self.t)
        if msg_id == mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
            return p.gps_global_origin(self.t)
        if msg_id == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return p.autopilot_version()
        return None

    def _dispatch(self, lid: int, msg) -> None:
        """One message from link ``lid``: stream requests set its rates, anything else goes to
        the vehicle's autopilot, whose replies go back on the link."""
        link = self.links[lid]
        pilot = self.pilots[link.vehicle]
        if msg.get_type() == "REQUEST_DATA_STREAM":
            if msg.target_system in (0, pilot.sysid) and msg.target_component in (0, 1):
                group = STREAM_GROUPS.get(msg.req_stream_id, ())
                hz = float(msg.req_message_rate) if msg.start_stop else 0.0
                for msg_id in group:
                    self._set_rate(lid, msg_id, hz)
            return
        replies = pilot.handle(msg, self.t)
        if pilot.conformance:
            self._conformance(pilot)
        for reply in replies:
            if isinstance(reply, tuple):
                if reply[0] == "interval":
                    _, msg_id, us = reply
                    hz = DEFAULT_RATES.get(msg_id, 0.0) if us == 0 else \
                        (0.0 if us < 0 else 1e6 / us)
                    self._set_rate(lid, msg_id, hz)
                elif reply[0] == "request":
                    m = self._telemetry(link.vehicle, reply[1])
                    if m is not None:
                        self._send(lid, m)
                continue
            self._send(lid, reply)

    def _conformance(self, pilot) -> None:
        """Move the pilot's new conformance entries to the log (and stderr when strict)."""
        new, pilot.conformance = pilot.conformance, []
        self.conformance += new
        for e in new:
            if self.conformance_log is not None:
                self.conformance_log.write(json.dumps(e) + "\n")
                self.conformance_log.flush()
            if self.config.strict:
                print(f"conformance: t={e['t']} sysid {e['sysid']} ({e['frame']}) from "
                      f"{e['src_sysid']}/{e['src_compid']}: {conformance.kind(e)}",
                      file=sys.stderr, flush=True)

    # -- loop ------------------------------------------------------------------------------------

    def _physics(self) -> None:
        ev = self.air.step(PHYSICS_DT_S)
        self.t += PHYSICS_DT_S
        self.geo_now.invalidate()
        self.geo_fix.invalidate()
        for i, where in ev.terrain_hits:
            if not self.pilots[i].crashed:
                self.pilots[i].crash(where)
                self._truth({"t": round(self.t, 3), "event": "terrain_collision",
                             "sysid": self.pilots[i].sysid,
                             "position": np.round(where, 3).tolist()})
        if self.config.traffic is not None:
            self._traffic_separation()
        if self.step_sink is not None:
            self.step_sink(self)  # it checks separation across the whole fleet
        else:
            for a, b in sorted(ev.overlaps - self.overlaps):
                self._truth({"t": round(self.t, 3), "event": "loss_of_separation",
                             "sysids": [self.pilots[a].sysid, self.pilots[b].sysid]})
            self.overlaps = ev.overlaps
        for i in ev.route_done:
            self._broadcast(int(i), self.pilots[int(i)].route_done(self.t))

    def _traffic_separation(self) -> None:
        """Ground truth: a flying vehicle inside an uncontrolled aircraft's exclusion sphere
        is a loss of separation (recorded once per entry)."""
        traffic, air = self.config.traffic, self.air
        pos, _, present = traffic.at(self.t)
        close = too_close(air.state[:, :3], air.radius, air.flying, pos, traffic.radius,
                          present)
        for i, k in sorted(close - self.traffic_close):
            self._truth({"t": round(self.t, 3), "event": "traffic_loss_of_separation",
                         "sysid": self.pilots[i].sysid, "aircraft": traffic.callsign[k],
                         "distance_m": round(float(np.linalg.norm(air.state[i, :3] - pos[k])),
                                             2)})
        self.traffic_close = close

    def _adsb(self) -> None:
        """Every vehicle forwards the aircraft its ADS-B receiver hears (AP_ADSB)."""
        from companion.mavlink.adsb import adsb_vehicle

        traffic = self.config.traffic
        pos, vel, present = traffic.at(self.t)
        for i in range(len(self.pilots)):
            near = in_range(self.air.state[i, :3], pos, present)
            if len(near):
                self._broadcast(i, [adsb_vehicle(traffic.icao[k], pos[k], vel[k], self.geo,
                                                 traffic.callsign[k]) for k in near])

    def _truth(self, record: dict) -> None:
        self.truth_events.append(record)
        if self.truth_sink is not None:
            self.truth_sink(record)
        elif self.truth_log is not None:
            self.truth_log.write(json.dumps(record) + "\n")
            self.truth_log.flush()

    def run(self, duration: float | None = None) -> dict:
        """Serve until ``duration`` simulated seconds (forever if None); returns statistics."""
        wall_start = time.monotonic()
        cpu0 = time.process_time()
        sent0 = self.messages_sent
        try:
            self._serve(duration, wall_start)
        except KeyboardInterrupt:
            pass
        return self._statistics(time.monotonic() - wall_start, cpu0, sent0)

    def _serve(self, duration: float | None, wall0: float) -> None:
        """The loop from wall time ``wall0``: physics on time, timers, telemetry, then I/O
        until the next physics step is due."""
        next_physics = PHYSICS_DT_S
        next_tick = 0.0
        speed = self.config.speedup
        while duration is None or self.t < duration:
            sim_now = (time.monotonic() - wall0) * speed if self.clock is None \
                else self.clock.now()
            if self.clock is None and sim_now - next_physics > MAX_LAG_S:
                # CPU-starved: slow simulated time down (as SITL does under load) rather
                # than run seconds of flight in one burst with no telemetry or commands
                slip = sim_now - next_physics - MAX_LAG_S
                wall0 += slip / speed
                sim_now -= slip
                self.time_slipped += slip
            steps = 0
            while next_physics <= sim_now and steps < MAX_STEPS_PER_LOOP:
                self._physics()
                next_physics += PHYSICS_DT_S
                steps += 1
            next_tick = self._timers(next_tick)
            self._stream()
            self._flush()
            wait = max(0.0, min(next_physics - sim_now, TICK_S) / speed) \
                if self.clock is None else self.clock.wait_s(next_physics)
            self._poll(min(wait, 0.01))

    def _timers(self, next_tick: float) -> float:
        """ADS-B reports when due, and every autopilot's timers once per TICK_S; returns when
        the timers are next due."""
        if self.config.traffic is not None and self.t >= self.next_adsb:
            self.next_adsb = self.t + ADSB_PERIOD_S
            self._adsb()
        if self.t >= next_tick:
            next_tick = self.t + TICK_S
            for i, p in enumerate(self.pilots):
                out = p.tick(self.t)
                if out:
                    self._broadcast(i, out)
        return next_tick

    def _statistics(self, wall: float, cpu0: float, sent0: int) -> dict:
        """What :meth:`run` returns: ``wall`` [s] of serving, from process time ``cpu0`` and
        ``sent0`` messages sent."""
        speed = self.config.speedup
        return {"vehicles": len(self.pilots), "sim_s": round(self.t, 3),
                "time_slipped_s": round(self.time_slipped, 3),
                "wall_s": round(wall, 3),
                "realtime_factor": round(self.t / wall / speed, 3) if wall > 0 else 0.0,
                "cpu_percent": round(100 * (time.process_time() - cpu0) / wall, 1)
                if wall > 0 else 0.0,
                "messages_per_s": round((self.messages_sent - sent0) / wall, 1)
                if wall > 0 else 0.0,
                "ground_truth_events": len(self.truth_events),
                "conformance": conformance.summarise(self.conformance)}

    def close(self) -> None:
        """Close every socket and log."""
        for key in list(self.sel.get_map().values()):
            key.fileobj.close()
        self.sel.close()
        for f in self.tlogs:
            f.close()
        if self.truth_log is not None:
            self.truth_log.close()
        if self.conformance_log is not None:
            self.conformance_log.close()
            self.conformance_log = None

"""What the companion makes of each message it hears: the per-vehicle bookkeeping
(:class:`companion.craft.Craft`: mode, arming, position, acknowledgements, parameters), the
estimator's and the identifier's samples, ADS-B traffic, and who flies each vehicle (released
by a mode change it did not ask for, re-engaged only by ENGAGE_COMMAND).

A mixin of :class:`companion.runtime.CompanionRuntime`; the messages come from
:mod:`companion.runtime_wire`.
"""

from __future__ import annotations

import math
import time

import numpy as np

from companion.craft import Craft, Phase, plausible_position
from companion.identification import cross_track
from companion.mavlink import codec
from companion.mavlink.adsb import decode_adsb_vehicle
from companion.mavlink.drivers import has_param, set_param, stop_unread_telemetry
from companion.mavlink.frames import Frame, frame_of, mode_name
from companion.mavlink.link import COMPANION_SYSID
from companion.mavlink.parameters import IDENTIFIED_PARAMS, to_model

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
EXIT_COMMANDS = (192,)  # MAV_CMD_DO_REPOSITION (a holding circle)
#: An acknowledged DO_REPOSITION counts as the way out only this long [s, wall] after the
#: last route carrot (a DO_REPOSITION too) was sent: its ACK cannot be the carrot's.
CARROT_ACK_S = 1.0
#: COMMAND_LONG to the companion (target_system COMPANION_SYSID) that releases (param2 = 0)
#: or re-engages (param2 = 1) the vehicle whose sysid is param1: MAV_CMD_USER_1, the
#: command id MAVLink leaves to the system's own use (a released vehicle is never taken
#: back by a mode change alone: only by this explicit command).
ENGAGE_COMMAND = 31010


class IntakeMixin:
    """Message handling, parameters, identification samples and engagement of the runtime."""

    def _on_message(self, msg) -> None:
        """Handle one message: ADS-B reports and commands to the companion itself from any
        endpoint, everything else only from the autopilot (component 1) of a fleet vehicle."""
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return
        if kind == "ADSB_VEHICLE":  # from a vehicle or any receiver, on any link
            self._on_adsb(msg)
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
            self._on_heartbeat(i, msg)
        elif kind == "GLOBAL_POSITION_INT":
            self._on_position(i, msg)
        elif kind == "ATTITUDE":
            self.estimator.set_attitude(i, msg.roll, msg.pitch, msg.yaw)
            if math.isfinite(msg.yaw):
                c.yaw = msg.yaw % (2 * math.pi)
        elif kind == "VFR_HUD":
            self.airspeed[i] = msg.airspeed
        elif kind == "COMMAND_ACK":
            self._on_command_ack(c, msg)
        elif kind == "PARAM_VALUE" and msg.param_id in PARAMS_READ:
            self._on_param_value(c, msg)

    def _on_adsb(self, msg) -> None:
        """An ADS-B report joins the traffic picture (the autonomy keeps clear of it)."""
        report = decode_adsb_vehicle(msg, self.geo)
        if report is not None:
            self.adsb.update(report, self.t)
            self.adsb_seen.add(report.icao)

    def _on_heartbeat(self, i: int, msg) -> None:
        """Vehicle i's mode, frame and arming; its first heartbeat makes it READY and asks
        for its parameters."""
        c = self.crafts[i]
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

    def _on_position(self, i: int, msg) -> None:
        """Vehicle i's GLOBAL_POSITION_INT: its clock, the estimator (and, en route, the
        identifier), its height and position; implausible ones are counted and dropped."""
        c = self.crafts[i]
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

    def _on_command_ack(self, c: Craft, msg) -> None:
        """Keep the result the drivers look at; an accepted DO_REPOSITION that cannot be a
        route carrot's is the way out at the goal taken."""
        c.acks[msg.command] = msg.result  # (the drivers do not repeat an accepted step)
        wall = time.monotonic()
        if msg.command in EXIT_COMMANDS and msg.result == 0 and \
                wall - c.carrot_wall > CARROT_ACK_S and c.exit_wall > c.carrot_wall:
            c.exit_acked = True  # the way out at the goal was taken (ACCEPTED)

    def _on_param_value(self, c: Craft, msg) -> None:
        """Keep a parameter read back within PARAM_RANGES (anything else is a corrupt reply);
        the GCS ids and Q_ENABLE take effect at once."""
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

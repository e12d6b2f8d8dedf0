"""The in-process runner: a :class:`SimulatorServer` without its loop, fed through socket pairs
(the real ``_read`` path), its vehicles' full state fingerprinted around every phase A unit and
checked for sanity after phase B units and physics steps."""

from __future__ import annotations

import math
import pickle
import random
import socket
import time

from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.geo import DEFAULT_LAT, DEFAULT_LON
from simulator.mavlink import uplink

from .messages import MODES
from .report import _note, _ok, _summary
from .stream import INVALID_SHARE, SILENT, Stream, draw_category
from .wire import _Sink

FINGERPRINT = ("mode", "armed", "landing", "crashed", "takeoff_alt", "mission_current",
               "route_items", "last_leg", "upload", "failsafe", "gcs_heard",
               "velocity_deadline", "outbox", "vtol_takeoff", "new_airspeed", "alt_override",
               "mission", "guided_target", "params", "state",
               "waypoints", "n_waypoints", "leg", "loop", "alt_ref", "speed_ref", "flying",
               "model_params", "link_rates")


def fingerprint(server, i: int, lid: int) -> tuple[bytes, tuple]:
    """Everything of vehicle i (and of link lid) that a message could change: (pickled, the
    items named by :data:`FINGERPRINT`)."""
    import numpy as np

    p = server.pilots[i]
    a = server.air
    g = p.guided_target
    state = (
        int(p.mode), p.armed, p.landing, p.crashed, p.takeoff_alt, p.mission_current,
        tuple(p.route_items), p.last_leg, repr(p.upload), p.failsafe, p.gcs_heard,
        getattr(p, "velocity_deadline", None), len(p.outbox), getattr(p, "vtol_takeoff", None),
        getattr(p, "new_airspeed", None), getattr(p, "alt_override", None),
        [(m.seq, m.command, m.frame, None if m.position_enu is None else
          tuple(m.position_enu), m.p1, m.p2, m.p3, m.p4, m.autocontinue, m.alt_enu)
         for m in p.mission],
        None if g is None else (
            None if g.position_enu is None else np.asarray(g.position_enu, float).tobytes(),
            None if g.velocity_enu is None else np.asarray(g.velocity_enu, float).tobytes(),
            g.yaw, getattr(g, "loiter_radius", None)),
        {n: q.value for n, q in p.params.items()},
        a.state[i].tobytes(), a.waypoints[i].tobytes(), int(a.n_waypoints[i]), int(a.leg[i]),
        bool(a.loop[i]), float(a.alt_ref[i]), float(a.speed_ref[i]), bool(a.flying[i]),
        a.params[i].tobytes(), sorted(server.links[lid].rates.items()))
    return pickle.dumps(state), state


def _finite_problems(server, i: int, encode: bool = True) -> list[str]:
    """Non-finite truth state, references or parameters of vehicle i, parameters out of their
    bounds, telemetry or mission items that no longer encode, a growing stream schedule."""
    import numpy as np

    a = server.air
    p = server.pilots[i]
    bad = [name for name, arr in (("state", a.state[i]), ("waypoints", a.waypoints[i]),
                                  ("alt_ref", a.alt_ref[i]), ("speed_ref", a.speed_ref[i]),
                                  ("model params", a.params[i]))
           if not np.all(np.isfinite(arr))]
    bad += [f"param {n}={q.value}" for n, q in p.params.items()
            if not (math.isfinite(q.value) and q.lo <= q.value <= q.hi)]
    if int(p.mode) not in MODES:
        bad.append(f"mode {p.mode}")
    from simulator.mavlink.links import DEFAULT_RATES

    for link in server.links:
        if link.vehicle == i and len(link.rates) > 2 * len(DEFAULT_RATES):
            bad.append(f"{len(link.rates)} scheduled streams on one link")
    if not encode:
        return bad
    enc = mav.MAVLink(_Sink(), srcSystem=p.sysid, srcComponent=1)
    for msg_id in (*DEFAULT_RATES, mav.MAVLINK_MSG_ID_HOME_POSITION,
                   mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION):
        try:
            m = server._telemetry(i, msg_id)
            if m is not None:
                m.pack(enc)
        except Exception as exc:
            bad.append(f"telemetry {msg_id}: {exc!r}")
    for item in p.mission:
        try:
            uplink.encode_mission_item_int(item, server.geo, p.home_alt, 255, 190).pack(enc)
        except Exception as exc:
            bad.append(f"mission item {item.seq}: {exc!r}")
    return bad


def scenario(server) -> None:
    """Vehicle 0 on the ground (MANUAL, disarmed, a mission), vehicle 1 flying GUIDED to a far
    target, vehicle 2 flying AUTO along a mission (and so on, cyclically)."""
    import numpy as np

    from companion import model

    geo = server.geo
    if not hasattr(server, "fuzz_defaults"):
        server.fuzz_defaults = ([{n: q.value for n, q in p.params.items()}
                                 for p in server.pilots], server.air.params.copy())
    params, model_params = server.fuzz_defaults
    server.air.params[:] = model_params
    for i, p in enumerate(server.pilots):
        for n, value in params[i].items():
            p.params[n].value = value
        if "WP_LOITER_RAD" in p.params:  # ArduPlane (a copter has no loiter circle)
            p.params["WP_LOITER_RAD"].value = 55.0
        for name in ("FS_GCS_ENABL", "FS_GCS_ENABLE"):  # no failsafe flips between units
            if name in p.params:
                p.params[name].value = 0
        items = []
        for seq, (dn, de, alt) in enumerate(((0, 0, 0), (0.004, 0.0, 60), (0.004, 0.004, 80),
                                             (0.0, 0.004, 70), (0.0, 0.0, 60))):
            m = mav.MAVLink_mission_item_int_message(
                p.sysid, 1, seq, 6, 16, 0, 1, 0, 0, 0, 0, round((DEFAULT_LAT + dn) * 1e7),
                round((DEFAULT_LON + de) * 1e7), float(alt), 0)
            items.append(uplink.decode_mission_item_int(m, geo, p.home_alt))
        p.mission = items
        p.upload = None
        p.failsafe = False
        p.crashed = False
        p.landing = False
        role = i % 3
        modes = p.modes  # the firmware's own mode numbers (ArduPlane's or ArduCopter's)
        if role == 0:
            server.air.land(i, p.home[2])
            server.air.state[i, :2] = p.home[:2]
            p.armed = False
            p.mode = modes["MANUAL"] if "MANUAL" in modes.__members__ else modes["STABILIZE"]
            continue
        p.armed = True
        server.air.launch(i)
        server.air.state[i, model.Z] = p.home[2] + 60.0
        if role == 1:
            p.mode = modes["GUIDED"]
            target = np.array([900.0, 1200.0, 80.0])
            p.fly_to(target) if hasattr(p, "fly_to") else p.fly(target)
        else:
            p.mode = modes["AUTO"]
            p.fly_mission(1)


def run_in_process(frames: int, seed: int, vehicles: int = 3, signing_key: bytes | None = None,
                   physics_every: int = 50, rescenario_every: int = 3000,
                   progress=None) -> dict:
    """Fuzz a :class:`SimulatorServer` through socket pairs, checking its state unit by unit."""
    t0 = time.monotonic()
    r = random.Random(seed)
    server, pairs, lids, streams = _server_on_socket_pairs(r, vehicles, signing_key)
    scenario(server)
    summary = _summary("in-process", seed, signing_key)
    counts = summary["categories"]
    sent = units = 0
    n_invalid = int(frames * INVALID_SHARE)
    try:
        for phase, budget in (("A", n_invalid), ("B", frames - n_invalid)):
            end = sent + budget
            while sent < end:
                k = r.randrange(vehicles)
                cat = draw_category(r, phase, signing_key is not None, tcp=False)
                unit, n = streams[k].unit(cat)
                _fuzz_unit(server, k, lids[k], pairs[k], streams[k], phase, cat, unit, summary)
                counts[cat] = counts.get(cat, 0) + n
                sent += n
                units += 1
                if units % physics_every == 0:
                    _fly_and_check(server, lids, summary, rescenario=phase == "B" and
                                   units % rescenario_every < physics_every)
                if progress and units % 5000 == 0:
                    progress(f"{sent} frames")
            if phase == "A":
                scenario(server)
    finally:
        server.close()
        for a, b in pairs:
            a.close()
            b.close()
    summary.update(frames=sent, units=units, redrawn=sum(s.redrawn for s in streams),
                   duration_s=round(time.monotonic() - t0, 2))
    summary["frames_per_s"] = round(sent / max(summary["duration_s"], 1e-9))
    summary["phase_frames"] = {"invalid": n_invalid, "hostile": frames - n_invalid}
    summary["ok"] = _ok(summary)
    return summary


def _server_on_socket_pairs(r: random.Random, vehicles: int, signing_key: bytes | None):
    """A server of ``vehicles`` vehicles (not running its loop), each with one TCP link on a
    socket pair: (server, [(server's end, fuzzer's non-blocking end)], link ids, streams)."""
    from simulator import sitl
    from simulator.mavlink import server as srv
    from simulator.mavlink.launch import default_specs

    base = sitl.free_base_port(vehicles, start=31000)
    server = srv.SimulatorServer(default_specs(vehicles, None),
                                 srv.ServerConfig(base_port=base, signing_key=signing_key))
    pairs, lids, streams = [], [], []
    for i in range(vehicles):
        a, b = socket.socketpair()
        b.setblocking(False)
        pairs.append((a, b))
        lids.append(server._add_link(i, a, "tcp", None))
        streams.append(Stream(r, i + 1, signing_key, link_id=1 + i))
    return server, pairs, lids, streams


def _fuzz_unit(server, k: int, lid: int, pair, st: Stream, phase: str, cat: str, unit: bytes,
               summary: dict) -> None:
    """Send one unit on vehicle k's link and check it: a phase A unit must change nothing (and,
    but for the refused nonfinite commands, answer nothing), a phase B unit must leave the
    vehicle sane. A crash of the read path resets the link's parser and the stream's replica."""
    a, b = pair
    before = fingerprint(server, k, lid) if phase == "A" else None
    server.links[lid].outbuf.clear()
    b.sendall(unit)
    try:
        _read_everything(server, lid, a)
    except Exception as exc:
        summary["crashes"] += 1
        _note(summary["crash_details"], cat, unit, exc)
        st.reset()
        server.links[lid].parser = server._parser(k + 1)
    if phase == "A":
        _check_unchanged(server, k, lid, cat, unit, before, summary)
    elif problems := _finite_problems(server, k, encode=False):  # phase B
        summary["sanity_failures"] += 1
        _note(summary["sanity_details"], cat, unit, f"v{k + 1}: {problems}")
        scenario(server)


def _read_everything(server, lid: int, a: socket.socket) -> None:
    """The server reads link lid until its end of the pair holds nothing (a unit may exceed
    one recv)."""
    while True:
        server._read(lid)
        try:
            a_pending = a.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT)
        except BlockingIOError:
            a_pending = b""
        if not a_pending:
            return


def _check_unchanged(server, k: int, lid: int, cat: str, unit: bytes, before, summary: dict
                     ) -> None:
    """After a phase A unit: vehicle k's fingerprint as ``before`` (else a fresh scenario), and
    no reply to a silent category."""
    after = fingerprint(server, k, lid)
    if after[0] != before[0]:
        summary["state_changes"] += 1
        _note(summary["state_change_details"], cat, unit, [
            n for n, x, y in zip(FINGERPRINT, before[1], after[1], strict=True)
            if pickle.dumps(x) != pickle.dumps(y)])
        scenario(server)
    if cat in SILENT and server.links[lid].outbuf:
        summary["unexpected_replies"] += 1
        _note(summary["unexpected_reply_details"], cat, unit,
              bytes(server.links[lid].outbuf[:64]).hex())


def _fly_and_check(server, lids: list[int], summary: dict, rescenario: bool) -> None:
    """Between units: a few physics steps, every vehicle's sanity (a fresh scenario after a
    failure, and with ``rescenario``), and the replies so far dropped."""
    _advance(server, summary)
    for j in range(len(lids)):
        if problems := _finite_problems(server, j):
            summary["sanity_failures"] += 1
            _note(summary["sanity_details"], "physics", b"", f"v{j + 1}: {problems}")
            scenario(server)
    if rescenario:
        scenario(server)
    for lid_ in lids:
        server.links[lid_].outbuf.clear()


def _advance(server, summary) -> None:
    """A few physics steps and timer ticks (what the loop does between reads)."""
    try:
        for _ in range(4):
            server._physics()
        for i, p in enumerate(server.pilots):
            out = p.tick(server.t)
            if out:
                server._broadcast(i, out)
        server._stream()  # telemetry of whatever state the vehicles are in now
    except Exception as exc:
        summary["crashes"] += 1
        _note(summary["crash_details"], "physics", b"", exc)

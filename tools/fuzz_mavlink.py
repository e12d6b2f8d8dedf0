"""Seeded MAVLink fuzzer for the simulator's vehicle endpoints (issue 10, hardening).

A plain mutator (one ``random.Random(seed)``, no fuzzing framework). Phase A throws input that
must change nothing, phase B hostile but valid input that may change a vehicle but must not
break it; the categories (``--frames`` counts frames, a flood burst counts each of its frames):

phase A, invalid
  random        random bytes, often starting with a MAVLink 1 or 2 magic byte
  junk          well-formed MAVLink 2 headers of handled message ids, random payload and CRC
  truncated     valid frames cut short
  bitflip       valid frames with 1 to 4 flipped bits
  bad_crc       valid frames with a corrupted checksum
  header        valid frames with a corrupted length, incompat_flags, message id or source
  wrong_target  valid frames for another system, or for another component of this one
  nonfinite     valid frames whose float fields are NaN or +-inf, for every command the
                autopilot handles, the setpoints, PARAM_SET and mission items
  unsigned, badsig, replay, stale   (signing on) valid frames unsigned, signed with another
                key, re-sent byte for byte, or signed with a timestamp more than a minute old
phase B, hostile
  extreme       every message type the autopilot handles, each field plausible or (one in
                three) an extreme value: NaN, +-inf, +-FLT_MAX, denormals, integer limits
  mavlink1      plausible frames as MAVLink 1
  flood         bursts of 20 to 200 cheap valid requests (heartbeats, parameter and mission
                reads, TIMESYNC, REQUEST_MESSAGE, unknown commands)
  churn         (TCP) disconnect in the middle of a frame and reconnect

Each phase A unit is first fed to a replica of the simulator's parser (same pymavlink
dialect, same ``codec.parse_frames``): a mutation that would still decode (a CRC collision,
about 1 in 65536) is drawn again, and the stream is padded to a frame boundary before every
valid frame, so a changed vehicle after phase A is always a bug.

Two runners:

* endpoints (default): starts ``python -m companion.cli simulator`` and fuzzes every vehicle's
  TCP endpoint (base_port + 10 i) and its UDP out link to a GCS. A prober process, a GCS on
  connections of its own, keeps asking every vehicle PARAM_REQUEST_READ, changes its mode and
  back, and times the heartbeats, during both phases; between the phases every vehicle's
  MAVLink-visible state (HEARTBEAT mode/armed/status, all parameters, the mission, position,
  landed state, mission current) is compared with the state before. A crash is the simulator
  exiting or resetting a connection; a hang is a probe, heartbeat or send stalled for longer
  than ``--hang-timeout``.
* in-process (``--in-process``): a :class:`SimulatorServer` without its loop, fed through
  socket pairs (the real ``_read`` path), with flying vehicles (GUIDED towards a target, AUTO on
  a mission) and one on the ground. Every phase A unit is checked against a fingerprint of
  the vehicle's full state (mode, arming, route arrays, references, parameters, mission, upload,
  guided target, stream rates) and must produce no reply (but nonfinite commands, refused
  with a COMMAND_ACK); after phase B units the state must stay finite, parameters within their
  bounds, the stream schedule bounded, and every telemetry message and mission item must
  still encode.

Usage::

    python tools/fuzz_mavlink.py --frames 1000000 --seed 1     # long run: 90 s on 2 cores
    python tools/fuzz_mavlink.py --frames 50000 --in-process
    python tools/fuzz_mavlink.py --frames 200000 --signing-key key.txt

Progress goes to stderr; the last line of stdout is a JSON summary (frames sent, per-category
frame counts, crashes, hangs, state_changes, max probe latency, ...). Exit status 1 when
anything failed.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import pickle
import random
import selectors
import socket
import struct
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink import codec, signing
from companion.mavlink.geo import DEFAULT_LAT, DEFAULT_LON
from simulator.mavlink import downlink, uplink

FLT_MAX = 3.4028234663852886e38
NAN, INF = math.nan, math.inf
FLOAT_EXTREMES = (NAN, INF, -INF, FLT_MAX, -FLT_MAX, 1.1754943508222875e-38, 1.4e-45, -0.0,
                  0.0, 1.0, -1.0, 0.5, 1e9, -1e9, 2147483648.0, 1e20, -1e20, 65535.0)
INT_RANGES = {"uint8_t": (0, 255), "int8_t": (-128, 127), "uint16_t": (0, 65535),
              "int16_t": (-32768, 32767), "uint32_t": (0, 2**32 - 1),
              "int32_t": (-(2**31), 2**31 - 1), "uint64_t": (0, 2**64 - 1),
              "int64_t": (-(2**63), 2**63 - 1)}
GCS_SYSID, GCS_COMPID = 255, 190
MODES = [int(m) for m in codec.PlaneMode]
C = mav  # MAV_CMD_* and friends
#: Commands the autopilot handles (and two it answers UNSUPPORTED).
COMMANDS = (C.MAV_CMD_COMPONENT_ARM_DISARM, C.MAV_CMD_DO_SET_MODE, C.MAV_CMD_NAV_TAKEOFF,
            C.MAV_CMD_NAV_VTOL_TAKEOFF, C.MAV_CMD_NAV_LAND, C.MAV_CMD_NAV_RETURN_TO_LAUNCH,
            C.MAV_CMD_NAV_LOITER_UNLIM, C.MAV_CMD_MISSION_START, C.MAV_CMD_DO_REPOSITION,
            C.MAV_CMD_DO_CHANGE_SPEED, C.MAV_CMD_GUIDED_CHANGE_ALTITUDE,
            C.MAV_CMD_REQUEST_MESSAGE, C.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
            C.MAV_CMD_GET_HOME_POSITION, C.MAV_CMD_SET_MESSAGE_INTERVAL,
            C.MAV_CMD_REQUEST_PROTOCOL_VERSION, 31999)
#: Commands whose effect depends on float parameters: non-finite ones must be refused.
NONFINITE_COMMANDS = (C.MAV_CMD_COMPONENT_ARM_DISARM, C.MAV_CMD_DO_SET_MODE,
                      C.MAV_CMD_NAV_TAKEOFF, C.MAV_CMD_NAV_VTOL_TAKEOFF, C.MAV_CMD_DO_REPOSITION,
                      C.MAV_CMD_DO_CHANGE_SPEED, C.MAV_CMD_GUIDED_CHANGE_ALTITUDE,
                      C.MAV_CMD_SET_MESSAGE_INTERVAL, C.MAV_CMD_REQUEST_MESSAGE)
PARAM_NAMES = ("SYSID_THISMAV", "SYSID_MYGCS", "AIRSPEED_CRUISE", "AIRSPEED_MIN", "AIRSPEED_MAX",
               "ROLL_LIMIT_DEG", "PTCH_LIM_MAX_DEG", "PTCH_LIM_MIN_DEG", "RLL2SRV_TCONST",
               "PTCH2SRV_TCONST", "TECS_TIME_CONST", "TKOFF_ALT", "RTL_ALTITUDE", "WP_RADIUS",
               "WP_LOITER_RAD", "FS_GCS_ENABL", "FS_GCS_TIMEOUT", "FS_GCS_ACTION",
               "DISARM_DELAY", "ARMING_CHECK", "BATT_CAPACITY", "SR0_POSITION", "Q_ENABLE",
               "FORMAT_VERSION")
FRAMES = (0, 2, 3, 5, 6, 10, 11, 1, 7, 8, 9, 4, 21)
MASKS = (0x0DF8, 0x09F8, 0x0DC7, 0x0DC0, 0x0C00, 0x0FFF, 0x0000, 0x0E38, 0x01F8, 0x0DFF)
STREAMED = tuple(downlink.DEFAULT_RATES_HZ)

INVALID = ("random", "junk", "truncated", "bitflip", "bad_crc", "header", "wrong_target",
           "nonfinite")
SIGNED_INVALID = ("unsigned", "badsig", "replay", "stale")
HOSTILE = ("extreme", "mavlink1", "flood", "churn")
WEIGHTS = {"random": 12, "junk": 10, "truncated": 14, "bitflip": 14, "bad_crc": 8, "header": 8,
           "wrong_target": 16, "nonfinite": 18, "unsigned": 10, "badsig": 10, "replay": 6,
           "stale": 6, "extreme": 70, "mavlink1": 6, "flood": 0.6, "churn": 0.05}
#: Categories that must not produce any reply (nonfinite commands are refused with an ACK).
SILENT = tuple(c for c in INVALID + SIGNED_INVALID if c != "nonfinite")
INVALID_SHARE = 0.6  # of --frames in phase A


class _Sink:
    def write(self, data: bytes) -> None:
        pass


def now_signing() -> int:
    """MAVLink signing timestamp of now (:func:`companion.mavlink.signing.timestamp`)."""
    return signing.timestamp()


def parser(key: bytes | None = None) -> mav.MAVLink:
    """A parser like the simulator's (robust parsing; signing as the server has it)."""
    from simulator.mavlink.server import SigningParser

    p = SigningParser(_Sink(), srcSystem=0, srcComponent=0)
    p.robust_parsing = True
    if key is not None:
        p.signing.secret_key = key
        p.signing.timestamp = now_signing()
        p.signing.allow_unsigned_callback = \
            lambda _m, msg_id: msg_id == mav.MAVLINK_MSG_ID_RADIO_STATUS
    return p


class Encoder:
    """One client identity packing frames (optionally signed with ``key``)."""

    def __init__(self, key: bytes | None = None, link_id: int = 0,
                 src: tuple[int, int] = (GCS_SYSID, GCS_COMPID)) -> None:
        self.mav = mav.MAVLink(_Sink(), srcSystem=src[0], srcComponent=src[1])
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = link_id
            self.mav.signing.timestamp = now_signing()

    def pack(self, msg, v1: bool = False, src: tuple[int, int] | None = None) -> bytes:
        if src is None:
            return bytes(msg.pack(self.mav, force_mavlink1=v1))
        keep = self.mav.srcSystem, self.mav.srcComponent
        self.mav.srcSystem, self.mav.srcComponent = src
        try:
            return bytes(msg.pack(self.mav, force_mavlink1=v1))
        finally:
            self.mav.srcSystem, self.mav.srcComponent = keep


# -- message generation ---------------------------------------------------------------------


def _cls(name: str):
    return mav.mavlink_map[getattr(mav, f"MAVLINK_MSG_ID_{name}")]


def _latlon(r: random.Random) -> tuple[int, int]:
    if r.random() < 0.1:
        return 0, 0
    return (round((DEFAULT_LAT + r.uniform(-0.01, 0.01)) * 1e7),
            round((DEFAULT_LON + r.uniform(-0.01, 0.01)) * 1e7))


def _cmd_params(r: random.Random, c: int) -> list[float]:
    p = [0.0] * 7
    if c == C.MAV_CMD_COMPONENT_ARM_DISARM:
        p[0], p[1] = r.choice((0.0, 1.0, 1.0)), r.choice((0.0, 0.0, 21196.0))
    elif c == C.MAV_CMD_DO_SET_MODE:
        p[0] = r.choice((1.0, 29.0, 217.0, 0.0))
        p[1] = float(r.choice([*MODES, 3, 99]))
    elif c in (C.MAV_CMD_NAV_TAKEOFF, C.MAV_CMD_NAV_VTOL_TAKEOFF,
               C.MAV_CMD_GUIDED_CHANGE_ALTITUDE):
        p[6] = r.choice((20.0, 50.0, 120.0, -5.0))
    elif c == C.MAV_CMD_DO_CHANGE_SPEED:
        p[0], p[1], p[2] = r.choice((0.0, 1.0)), r.choice((8.0, 15.0, 25.0, -1.0)), -1.0
    elif c == C.MAV_CMD_DO_REPOSITION:
        p[0], p[1] = r.choice((-1.0, 12.0)), r.choice((0.0, 1.0))
        p[2], p[3] = r.choice((0.0, 60.0)), r.choice((NAN, 90.0))
        p[6] = r.choice((60.0, 100.0))
    elif c == C.MAV_CMD_REQUEST_MESSAGE:
        p[0] = float(r.choice((148, 242, 33, 30, 0, 9999, 65535)))
    elif c == C.MAV_CMD_SET_MESSAGE_INTERVAL:
        p[0] = float(r.choice((*(getattr(mav, f"MAVLINK_MSG_ID_{n}") for n in STREAMED),
                               148, 242, 9999, 70000)))
        p[1] = r.choice((-1.0, 0.0, 1e5, 1e6, 2e5, 1.0))
    return p


def _targets(r: random.Random, sysid: int, wrong: bool, component: bool = True
             ) -> tuple[int, int]:
    """(target_system, target_component): for the vehicle (or broadcast), or wrong ones."""
    if not wrong:
        return (sysid if r.random() < 0.8 else 0), (1 if r.random() < 0.8 else 0)
    if r.random() < 0.6 or not component:
        return r.choice([s for s in (1, 2, 3, 7, 42, 200, 254, 255) if s != sysid]), 1
    return r.choice((sysid, 0)), r.choice((2, 100, 154, 190, 191, 250, 255))


def plausible(r: random.Random, name: str, sysid: int, wrong: bool = False) -> dict:
    """Field values of a plausible ``name`` message for vehicle ``sysid`` (or another target)."""
    ts, tc = _targets(r, sysid, wrong, component=name != "SET_MODE")
    if name in ("COMMAND_LONG", "COMMAND_INT"):
        c = r.choice(COMMANDS)
        p = _cmd_params(r, c)
        if name == "COMMAND_LONG":
            return dict(target_system=ts, target_component=tc, command=c,
                        confirmation=r.choice((0, 0, 1, 255)), param1=p[0], param2=p[1],
                        param3=p[2], param4=p[3], param5=p[4], param6=p[5], param7=p[6])
        x, y = _latlon(r)
        return dict(target_system=ts, target_component=tc, frame=r.choice(FRAMES), command=c,
                    current=0, autocontinue=0, param1=p[0], param2=p[1], param3=p[2],
                    param4=p[3], x=x, y=y, z=p[6])
    if name == "SET_POSITION_TARGET_LOCAL_NED":
        return dict(time_boot_ms=r.randrange(2**32), target_system=ts, target_component=tc,
                    coordinate_frame=r.choice((1, 7, 8, 9, 1, 0, 6)),
                    type_mask=r.choice(MASKS), x=r.uniform(-800, 800), y=r.uniform(-800, 800),
                    z=r.uniform(-120, -20), vx=r.uniform(-20, 20), vy=r.uniform(-20, 20),
                    vz=r.uniform(-3, 3), afx=0.0, afy=0.0, afz=0.0, yaw=r.uniform(-3, 3),
                    yaw_rate=0.0)
    if name == "SET_POSITION_TARGET_GLOBAL_INT":
        x, y = _latlon(r)
        return dict(time_boot_ms=r.randrange(2**32), target_system=ts, target_component=tc,
                    coordinate_frame=r.choice((5, 6, 11, 0, 3, 10, 1)),
                    type_mask=r.choice(MASKS), lat_int=x, lon_int=y, alt=r.uniform(20, 120),
                    vx=r.uniform(-20, 20), vy=r.uniform(-20, 20), vz=r.uniform(-3, 3), afx=0.0,
                    afy=0.0, afz=0.0, yaw=r.uniform(-3, 3), yaw_rate=0.0)
    if name == "PARAM_SET":
        return dict(target_system=ts, target_component=tc, param_id=_param_name(r),
                    param_value=r.choice((0.0, 1.0, 5.0, 30.0, 55.0, 120.0, -1.0)),
                    param_type=r.choice((9, 2, 4, 6)))
    if name == "PARAM_REQUEST_READ":
        return dict(target_system=ts, target_component=tc, param_id=_param_name(r),
                    param_index=r.choice((-1, -1, 0, 5, 25, 26, 32767, -32768)))
    if name in ("PARAM_REQUEST_LIST", "MISSION_REQUEST_LIST", "MISSION_CLEAR_ALL"):
        d = dict(target_system=ts, target_component=tc)
        if name != "PARAM_REQUEST_LIST":
            d["mission_type"] = r.choice((0, 0, 0, 1, 2, 255))
        return d
    if name == "MISSION_COUNT":
        return dict(target_system=ts, target_component=tc,
                    count=r.choice((0, 1, 2, 3, 5, 64, 65535)),
                    mission_type=r.choice((0, 0, 0, 1, 2, 255)))
    if name == "MISSION_ITEM_INT":
        x, y = _latlon(r)
        return dict(target_system=ts, target_component=tc, seq=r.choice((0, 0, 1, 2, 3, 9)),
                    frame=r.choice((0, 2, 3, 5, 6, 10, 11, 1)),
                    command=r.choice((16, 16, 21, 22, 20, 17, 18, 19, 178, 84, 31999)),
                    current=0, autocontinue=1, param1=0.0, param2=0.0, param3=0.0,
                    param4=r.choice((0.0, NAN)), x=x, y=y, z=r.uniform(20, 120),
                    mission_type=r.choice((0, 0, 0, 1)))
    if name == "MISSION_ITEM":
        return dict(target_system=ts, target_component=tc, seq=r.choice((0, 1)), frame=3,
                    command=16, current=0, autocontinue=1, param1=0.0, param2=0.0, param3=0.0,
                    param4=0.0, x=DEFAULT_LAT, y=DEFAULT_LON, z=50.0, mission_type=0)
    if name in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
        return dict(target_system=ts, target_component=tc, seq=r.choice((0, 1, 2, 3, 65535)),
                    mission_type=r.choice((0, 0, 1, 2)))
    if name == "MISSION_SET_CURRENT":
        return dict(target_system=ts, target_component=tc, seq=r.choice((0, 1, 2, 3, 65535)))
    if name == "MISSION_ACK":
        return dict(target_system=ts, target_component=tc, type=r.choice((0, 1, 13)),
                    mission_type=0)
    if name == "SET_MODE":
        return dict(target_system=ts, base_mode=r.choice((1, 1, 0, 129, 217)),
                    custom_mode=r.choice([*MODES, 3, 99]))
    if name == "REQUEST_DATA_STREAM":
        return dict(target_system=ts, target_component=tc,
                    req_stream_id=r.choice((0, 1, 2, 3, 6, 10, 11, 12, 99)),
                    req_message_rate=r.choice((0, 1, 4, 10, 50, 65535)),
                    start_stop=r.choice((0, 1)))
    if name == "SETUP_SIGNING":
        return dict(target_system=ts, target_component=tc,
                    secret_key=list(r.randbytes(32)), initial_timestamp=r.randrange(2**48))
    if name == "TIMESYNC":
        return dict(tc1=r.choice((0, 0, 1)), ts1=r.randrange(2**62))
    if name == "HEARTBEAT":
        return dict(type=r.choice((6, 6, 18, 1)), autopilot=8, base_mode=0, custom_mode=0,
                    system_status=4, mavlink_version=3)
    if name == "RADIO_STATUS":
        return dict(rssi=r.randrange(256), remrssi=r.randrange(256), txbuf=100, noise=0,
                    remnoise=0, rxerrors=0, fixed=0)
    raise KeyError(name)


def _param_name(r: random.Random) -> bytes:
    if r.random() < 0.85:
        return r.choice(PARAM_NAMES).encode()
    return r.choice((b"NO_SUCH_PARAM", b"", b"\xff\xfe\x80SYSID", b"SYSID_THISMAV_TOO_LONG"[:16]))


#: Message types the autopilot handles, and how often phase B draws each.
MESSAGES = {"COMMAND_LONG": 18, "COMMAND_INT": 12, "SET_POSITION_TARGET_LOCAL_NED": 8,
            "SET_POSITION_TARGET_GLOBAL_INT": 8, "PARAM_SET": 6, "PARAM_REQUEST_READ": 3,
            "PARAM_REQUEST_LIST": 1, "MISSION_COUNT": 5, "MISSION_ITEM_INT": 8,
            "MISSION_ITEM": 1, "MISSION_REQUEST_LIST": 2, "MISSION_REQUEST_INT": 2,
            "MISSION_REQUEST": 1, "MISSION_CLEAR_ALL": 2, "MISSION_SET_CURRENT": 3,
            "MISSION_ACK": 1, "SET_MODE": 4, "REQUEST_DATA_STREAM": 3, "SETUP_SIGNING": 1,
            "TIMESYNC": 2, "HEARTBEAT": 3, "RADIO_STATUS": 1}
TARGETED = tuple(n for n in MESSAGES if "target_system" in _cls(n).fieldnames)


def _extreme_value(r: random.Random, ftype: str, old):
    if ftype in ("float", "double"):
        if r.random() < 0.7:
            return r.choice(FLOAT_EXTREMES)
        return struct.unpack("<f", r.randbytes(4))[0]  # any bit pattern
    if ftype == "char":
        return r.randbytes(r.randrange(17))
    lo, hi = INT_RANGES[ftype]
    if isinstance(old, list):
        return [r.choice((lo, hi, r.randint(lo, hi))) for _ in old]
    return r.choice((lo, hi, 0, min(max(1, lo), hi), min(max(-1, lo), hi), r.randint(lo, hi)))


def build(name: str, fields: dict):
    return _cls(name)(**fields)


def extremify(r: random.Random, name: str, fields: dict, share: float = 0.35) -> dict:
    """Replace each numeric field but the targets by an extreme value with probability share."""
    cls = _cls(name)
    out = dict(fields)
    for fname, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        if fname in ("target_system", "target_component") or r.random() >= share:
            continue
        out[fname] = _extreme_value(r, ftype, out[fname])
    return out


def nonfinite(r: random.Random, name: str, fields: dict) -> dict:
    """Every float field NaN or +-inf."""
    cls = _cls(name)
    out = dict(fields)
    for fname, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        if ftype == "float":
            out[fname] = r.choice((NAN, NAN, INF, -INF))
    return out


# -- streams ----------------------------------------------------------------------------------


class Stream:
    """One connection's byte stream towards vehicle ``sysid``: draws units and keeps a replica
    of the simulator's parser for that connection."""

    def __init__(self, r: random.Random, sysid: int, key: bytes | None, link_id: int,
                 datagrams: bool = False) -> None:
        self.r = r
        self.sysid = sysid
        self.key = key
        self.link_id = link_id
        self.datagrams = datagrams  # each unit leaves the parser at a frame boundary
        self.enc = Encoder(key, link_id)
        self.plain = Encoder()
        self.other = Encoder(hashlib.sha256(b"not the key").digest(), link_id) if key else None
        self.sent_signed: list[bytes] = []
        self.reset()
        self.redrawn = 0

    def reset(self) -> None:
        self.oracle = parser(self.key)

    # oracle
    def _feed(self, data: bytes) -> list:
        return codec.parse_frames(self.oracle, data)

    def _state(self):
        o = self.oracle
        return (bytes(o.buf[o.buf_index:]), o.expected_length, o.have_prefix_error,
                dict(o.signing.stream_timestamps), o.signing.timestamp)

    def _restore(self, s) -> None:
        o = self.oracle
        o.buf, o.buf_index, o.expected_length, o.have_prefix_error = bytearray(s[0]), 0, s[1], s[2]
        o.signing.stream_timestamps, o.signing.timestamp = s[3], s[4]

    def _pad(self) -> bytes:
        """Bytes that complete (and so reject) whatever partial frame the parser holds."""
        out = b""
        for _ in range(4):
            o = self.oracle
            n = o.buf_len()
            if n == 0:
                return out
            need = max(o.expected_length - n, 1) if n >= 3 else 3 - n
            filler = bytes(need)
            s = self._state()
            if self._feed(filler):  # a CRC collision while padding: pad differently
                self._restore(s)
                filler = b"\x01" * need
                self._feed(filler)
            out += filler
        return out

    def _completes_anyway(self) -> bool:
        """Whether the partial frame held would decode whatever bytes follow (a frame with a
        matching CRC, flagged signed, waiting for a signature nobody checks without a key)."""
        o = self.oracle
        n = o.buf_len()
        if n == 0:
            return False
        s = self._state()
        need = max(o.expected_length - n, 1) if n >= 3 else 280
        hits = 0
        for filler in (b"\x00", b"\x55"):
            hits += bool(self._feed(filler * need))
            self._restore(s)
        return hits == 2

    def invalid(self, make) -> bytes:
        """A unit from ``make()`` that provably decodes to nothing here (drawn again if not)."""
        for attempt in range(50):
            s = self._state()
            # after a failed draw, first complete the partial frame held: a frame cut one byte
            # short is completed into a valid one by 1 in 256 next units starting with 0xFD
            unit = make() if attempt == 0 else self._pad() + make()
            if attempt:
                self._restore(s)
            if not self._feed(unit) and not self._completes_anyway():
                if self.datagrams:
                    unit += self._pad()
                return unit
            self._restore(s)
            self.redrawn += 1
        raise RuntimeError("no invalid unit in 50 draws")

    def valid(self, frames: list[bytes]) -> bytes:
        """Frame-aligned valid frames (padding first when the parser holds a partial frame)."""
        unit = self._pad() + b"".join(frames)
        got = self._feed(b"".join(frames))
        if len(got) != len(frames):
            raise RuntimeError(f"valid unit decoded to {len(got)} of {len(frames)} messages")
        return unit

    # frames
    def frame(self, name: str, fields: dict, v1: bool = False, src=None) -> bytes:
        data = self.enc.pack(build(name, fields), v1=v1, src=src)
        if self.key is not None and not v1:
            self.sent_signed.append(data)
            del self.sent_signed[:-64]
        return data

    def _some_valid_frame(self) -> bytes:
        name = self.r.choice(TARGETED)
        return self.enc.pack(build(name, plausible(self.r, name, self.sysid)))

    # units: (category, bytes, frames)
    def unit(self, cat: str) -> tuple[bytes, int]:
        r = self.r
        if cat == "random":
            def make():
                n = r.choice((1, 2, 5, 12, 40, 100, 280))
                data = bytearray(r.randbytes(r.randint(1, n)))
                if r.random() < 0.6:
                    data[0] = r.choice((0xFD, 0xFE))
                return bytes(data)
            return self.invalid(make), 1
        if cat == "junk":
            def make():
                cls = _cls(r.choice(list(MESSAGES)))
                size = cls.unpacker.size
                plen = r.choice((size, r.randint(0, size), r.randint(0, 255)))
                hdr = struct.pack("<BBBBBBBHB", 0xFD, plen, r.choice((0, 0, 1)), 0,
                                  r.randrange(256), GCS_SYSID, GCS_COMPID, cls.id & 0xFFFF,
                                  cls.id >> 16)
                return hdr + r.randbytes(plen + 2)
            return self.invalid(make), 1
        if cat == "truncated":
            def make():
                f = self._some_valid_frame()
                return f[:r.randint(1, len(f) - 1)]
            return self.invalid(make), 1
        if cat == "bitflip":
            def make():
                f = bytearray(self._some_valid_frame())
                for _ in range(r.randint(1, 4)):
                    f[r.randrange(len(f))] ^= 1 << r.randrange(8)
                return bytes(f)
            return self.invalid(make), 1
        if cat == "bad_crc":
            def make():
                f = bytearray(self._some_valid_frame())
                at = len(f) - 2 - (13 if self.key else 0)
                f[at + r.randrange(2)] ^= r.randint(1, 255)
                return bytes(f)
            return self.invalid(make), 1
        if cat == "header":
            def make():
                f = bytearray(self._some_valid_frame())
                k = r.randrange(5)
                if k == 0:
                    f[1] = (f[1] + r.randint(1, 255)) & 0xFF  # length
                elif k == 1:
                    f[2] = r.choice((0x02, 0x80, 0xFF, 0x01 ^ f[2]))  # incompat flags
                elif k == 2:
                    f[7] = _cls(r.choice(list(MESSAGES))).id & 0xFF  # message id
                    f[8] = r.choice((0, 0, 1, 255))
                else:
                    f[4 + k] = (f[4 + k] + r.randint(1, 255)) & 0xFF  # seq, sysid, compid
                return bytes(f)
            return self.invalid(make), 1
        if cat == "wrong_target":  # valid frames: the vehicle has to ignore them
            name = r.choice(TARGETED)
            return self.valid([self.frame(name, plausible(r, name, self.sysid, wrong=True))]), 1
        if cat == "nonfinite":
            return self._nonfinite()
        if cat == "unsigned":
            return self.invalid(lambda: self.plain.pack(self._nonsilent())), 1
        if cat == "badsig":
            return self.invalid(lambda: self.other.pack(self._nonsilent())), 1
        if cat == "replay" and self.sent_signed:
            return self.invalid(lambda: r.choice(self.sent_signed)), 1
        if cat in ("stale", "replay"):  # (a replay before anything signed was sent)
            def make():
                streams = self.oracle.signing.stream_timestamps
                key = (self.link_id, GCS_SYSID, GCS_COMPID)
                if key in streams and r.random() < 0.5:  # behind this stream's last frame
                    link_id, ts = self.link_id, streams[key] - r.choice((0, 1, 1000))
                else:  # a new stream more than a minute behind the receiver's clock
                    link_id = r.randint(100, 149)
                    ts = self.oracle.signing.timestamp - r.choice((6_000_001, 6_100_000, 10**9))
                old = Encoder(self.key, link_id)
                old.mav.signing.timestamp = max(ts, 0)
                return old.pack(self._nonsilent())
            return self.invalid(make), 1
        if cat in ("extreme", "mavlink1"):
            name = r.choices(list(MESSAGES), weights=list(MESSAGES.values()))[0]
            fields = plausible(r, name, self.sysid)
            if cat == "extreme":
                fields = extremify(r, name, fields)
            src = (r.choice((self.sysid, 1, 0, 250)), r.choice((1, 0, 191))) \
                if r.random() < 0.05 else None
            try:
                return self.valid([self.frame(name, fields, v1=cat == "mavlink1", src=src)]), 1
            except (struct.error, OverflowError):  # a field out of its range: not a frame
                return self.valid([self.frame(name, plausible(r, name, self.sysid))]), 1
        if cat == "flood":
            frames = []
            for _ in range(r.randint(20, 200)):
                name = r.choice(("HEARTBEAT", "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST",
                                 "MISSION_REQUEST_LIST", "TIMESYNC", "COMMAND_LONG",
                                 "HEARTBEAT", "PARAM_REQUEST_READ"))
                fields = plausible(r, name, self.sysid)
                if name == "COMMAND_LONG":
                    fields.update(command=r.choice((C.MAV_CMD_REQUEST_MESSAGE, 31999)),
                                  param1=148.0)
                if name == "PARAM_REQUEST_READ" and r.random() < 0.7:
                    fields.update(param_id=b"NO_SUCH_PARAM", param_index=-1)
                frames.append(self.frame(name, fields))
            return self.valid(frames), len(frames)
        raise KeyError(cat)

    def _nonsilent(self):
        """A command that would get an answer if it were accepted (a signing probe)."""
        name = self.r.choice(("COMMAND_LONG", "PARAM_REQUEST_READ", "MISSION_REQUEST_LIST",
                              "TIMESYNC", "COMMAND_LONG"))
        f = plausible(self.r, name, self.sysid)
        if name == "COMMAND_LONG":
            f.update(command=self.r.choice(NONFINITE_COMMANDS), param1=NAN, param2=NAN,
                     param7=NAN)
        if name == "PARAM_REQUEST_READ":
            f.update(param_id=b"SYSID_THISMAV", param_index=-1)
        if name == "TIMESYNC":
            f.update(tc1=0)
        return build(name, f)

    def _nonfinite(self) -> tuple[bytes, int]:
        r = self.r
        name = r.choice(("COMMAND_LONG", "COMMAND_INT", "COMMAND_LONG", "COMMAND_INT",
                         "SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT",
                         "PARAM_SET", "MISSION_ITEM_INT"))
        fields = plausible(r, name, self.sysid)
        if name.startswith("COMMAND"):
            fields["command"] = r.choice(NONFINITE_COMMANDS)
        if name == "PARAM_SET":
            fields["param_id"] = r.choice(PARAM_NAMES).encode()
        frames = []
        if name == "MISSION_ITEM_INT":  # only matters during an upload: start one, then NaN
            fields.update(seq=0, mission_type=0, frame=r.choice((0, 3, 5, 6, 10, 11)))
            frames.append(self.frame("MISSION_COUNT", dict(
                target_system=self.sysid, target_component=1, count=r.randint(1, 5),
                mission_type=0)))
        frames.append(self.frame(name, nonfinite(r, name, fields)))
        return self.valid(frames), len(frames)


def draw_category(r: random.Random, phase: str, signing: bool, tcp: bool) -> str:
    cats = list(INVALID + (SIGNED_INVALID if signing else ())) if phase == "A" else \
        [c for c in HOSTILE if not (c == "mavlink1" and signing) and not (c == "churn" and not tcp)]
    return r.choices(cats, weights=[WEIGHTS[c] for c in cats])[0]


# -- in-process runner ------------------------------------------------------------------------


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
    from simulator.mavlink.server import DEFAULT_RATES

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
    from simulator import sitl
    from simulator.mavlink import server as srv
    from simulator.mavlink.launch import default_specs

    t0 = time.monotonic()
    r = random.Random(seed)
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
                lid, (a, b), st = lids[k], pairs[k], streams[k]
                cat = draw_category(r, phase, signing_key is not None, tcp=False)
                unit, n = st.unit(cat)
                before = fingerprint(server, k, lid) if phase == "A" else None
                server.links[lid].outbuf.clear()
                b.sendall(unit)
                try:
                    while True:  # the unit may exceed one recv
                        server._read(lid)
                        try:
                            a_pending = a.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT)
                        except BlockingIOError:
                            a_pending = b""
                        if not a_pending:
                            break
                except Exception as exc:
                    summary["crashes"] += 1
                    _note(summary["crash_details"], cat, unit, exc)
                    st.reset()
                    server.links[lid].parser = server._parser(k + 1)
                if phase == "A":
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
                elif problems := _finite_problems(server, k, encode=False):  # phase B
                    summary["sanity_failures"] += 1
                    _note(summary["sanity_details"], cat, unit, f"v{k + 1}: {problems}")
                    scenario(server)
                counts[cat] = counts.get(cat, 0) + n
                sent += n
                units += 1
                if units % physics_every == 0:
                    _advance(server, summary)
                    for j in range(vehicles):
                        if problems := _finite_problems(server, j):
                            summary["sanity_failures"] += 1
                            _note(summary["sanity_details"], "physics", b"",
                                  f"v{j + 1}: {problems}")
                            scenario(server)
                    if phase == "B" and units % rescenario_every < physics_every:
                        scenario(server)
                    for lid_ in lids:
                        server.links[lid_].outbuf.clear()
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


def _note(where: list, cat: str, unit: bytes, detail) -> None:
    if len(where) >= 20:
        return
    if isinstance(detail, BaseException):
        tb = traceback.extract_tb(detail.__traceback__)[-1]
        detail = f"{detail!r} at {Path(tb.filename).name}:{tb.lineno}"
    where.append({"category": cat, "unit": unit[:400].hex(), "detail": detail})


def _summary(mode: str, seed: int, key) -> dict:
    return {"mode": mode, "seed": seed, "signing": key is not None, "frames": 0,
            "categories": {}, "crashes": 0, "crash_details": [], "hangs": 0, "hang_details": [],
            "state_changes": 0, "state_change_details": [], "unexpected_replies": 0,
            "unexpected_reply_details": [], "sanity_failures": 0, "sanity_details": []}


def _ok(s: dict) -> bool:
    return not (s["crashes"] or s["hangs"] or s["state_changes"] or s["unexpected_replies"]
                or s["sanity_failures"]) and s.get("after_fuzz_ok", True)


# -- endpoint runner (a simulator process) ------------------------------------------------------


class Client:
    """A small blocking-ish MAVLink client on TCP (prober, inspector, final checks)."""

    def __init__(self, port: int, key: bytes | None, link_id: int,
                 src: tuple[int, int] = (GCS_SYSID, GCS_COMPID)) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=10)
        self.sock.setblocking(False)
        self.enc = Encoder(key, link_id, src)
        self.mav = parser()  # replies are signed; without a key pymavlink does not check
        self.inbox: list = []
        self.last_hb: float | None = None
        self.max_hb_gap = 0.0
        self.peers: list[Client] = []  # pumped while waiting (heartbeat times stay exact)

    def send(self, msg) -> None:
        data = self.enc.pack(msg)
        end = time.monotonic() + 10
        while data:
            try:
                n = self.sock.send(data)
                data = data[n:]
            except BlockingIOError:
                if time.monotonic() > end:
                    raise TimeoutError("send stalled") from None
                time.sleep(0.001)

    def pump(self) -> None:
        while True:
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                return
            if not data:
                raise ConnectionError("simulator closed the connection")
            now = time.monotonic()
            for m in codec.parse_frames(self.mav, data):
                if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                    if self.last_hb is not None:
                        self.max_hb_gap = max(self.max_hb_gap, now - self.last_hb)
                    self.last_hb = now
                self.inbox.append(m)
            del self.inbox[:-2000]

    def wait(self, kind: str, cond=lambda _m: True, timeout: float = 5.0):
        end = time.monotonic() + timeout
        while True:
            for k, m in enumerate(self.inbox):
                if m.get_type() == kind and cond(m):
                    del self.inbox[:k + 1]
                    return m
            self.inbox.clear()
            left = end - time.monotonic()
            if left <= 0:
                return None
            sel = selectors.DefaultSelector()
            for c in (self, *self.peers):
                sel.register(c.sock, selectors.EVENT_READ)
            sel.select(min(left, 0.05))
            sel.close()
            for c in self.peers:
                c.pump()
            self.pump()

    def close(self) -> None:
        self.sock.close()


def _cmd(sysid: int, command: int, *params: float):
    p = [*params, *([0.0] * (7 - len(params)))]
    return mav.MAVLink_command_long_message(sysid, 1, command, 0, *p)


def set_mode(c: Client, sysid: int, mode: int, timeout: float = 5.0):
    c.send(_cmd(sysid, C.MAV_CMD_DO_SET_MODE, C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode))
    a = c.wait("COMMAND_ACK", lambda m: m.command == C.MAV_CMD_DO_SET_MODE, timeout)
    return None if a is None else a.result


def read_param(c: Client, sysid: int, name: str, timeout: float = 5.0):
    c.send(mav.MAVLink_param_request_read_message(sysid, 1, name.encode(), -1))
    return c.wait("PARAM_VALUE", lambda m: m.param_id == name, timeout)


def snapshot(c: Client, sysid: int, timeout: float = 10.0) -> dict:
    """What a GCS can see of a vehicle: heartbeat, parameters, mission, position, status."""
    from_v = lambda m: m.get_srcSystem() == sysid  # noqa: E731
    hb = c.wait("HEARTBEAT", lambda m: from_v(m) and m.get_srcComponent() == 1, timeout)
    c.send(mav.MAVLink_param_request_list_message(sysid, 1))
    params: dict[str, float] = {}
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        pv = c.wait("PARAM_VALUE", from_v, 2.0)
        if pv is None:
            break
        params[pv.param_id] = pv.param_value
        if len(params) >= pv.param_count:
            break
    c.send(mav.MAVLink_mission_request_list_message(sysid, 1, 0))
    count = c.wait("MISSION_COUNT", from_v, timeout)
    items = []
    for seq in range(count.count if count else 0):
        c.send(mav.MAVLink_mission_request_int_message(sysid, 1, seq, 0))
        it = c.wait("MISSION_ITEM_INT", lambda m, s=seq: from_v(m) and m.seq == s, timeout)
        items.append(None if it is None else struct.pack(
            "<HHBffffiif", it.seq, it.command, it.frame, it.param1, it.param2, it.param3,
            it.param4, it.x, it.y, it.z).hex())
    c.send(mav.MAVLink_mission_ack_message(sysid, 1, 0, 0))
    g = c.wait("GLOBAL_POSITION_INT", from_v, timeout)
    ess = c.wait("EXTENDED_SYS_STATE", from_v, timeout)
    mc = c.wait("MISSION_CURRENT", from_v, timeout)
    return {"mode": hb and hb.custom_mode,
            "armed": hb and bool(hb.base_mode & C.MAV_MODE_FLAG_SAFETY_ARMED),
            "system_status": hb and hb.system_status, "params": params,
            "mission": items if count else None,
            "position": g and (g.lat, g.lon, g.alt, g.relative_alt),
            "landed_state": ess and ess.landed_state, "mission_current": mc and mc.seq}


def upload_mission(c: Client, sysid: int, items: list[tuple[int, int, float]]) -> bool:
    c.send(mav.MAVLink_mission_count_message(sysid, 1, len(items), 0))
    for _ in items:
        req = c.wait("MISSION_REQUEST_INT", lambda m: m.get_srcSystem() == sysid, 5)
        if req is None:
            return False
        lat, lon, alt = items[req.seq]
        c.send(mav.MAVLink_mission_item_int_message(sysid, 1, req.seq, 6, 16, 0, 1, 0, 0, 0, 0,
                                                    lat, lon, alt, 0))
    ack = c.wait("MISSION_ACK", lambda m: m.get_srcSystem() == sysid, 5)
    return ack is not None and ack.type == C.MAV_MISSION_ACCEPTED


def _prober(ports: list[int], key: bytes | None, toggles: dict, hang_timeout: float,
            conn, stop) -> None:
    """Child process: a GCS probing every vehicle until ``stop`` is set; stats into ``conn``."""
    stats = {"param_reads": 0, "mode_changes": 0, "max_param_read_s": 0.0,
             "max_mode_change_s": 0.0, "hangs": 0, "hang_details": [], "max_heartbeat_gap_s": 0.0,
             "errors": []}
    clients = {}
    try:
        for k, port in enumerate(ports):
            clients[k + 1] = Client(port, key, link_id=200 + k)
        for c in clients.values():
            c.peers = [p for p in clients.values() if p is not c]
        cycle = 0
        last_hb = 0.0
        while not stop.is_set():
            cycle += 1
            for sysid, c in clients.items():
                if time.monotonic() - last_hb > 0.25:
                    last_hb = time.monotonic()
                    for c2 in clients.values():
                        c2.send(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
                t = time.monotonic()
                pv = read_param(c, sysid, "SYSID_THISMAV", hang_timeout)
                dt = time.monotonic() - t
                if pv is None or pv.param_value != sysid:
                    stats["hangs"] += 1
                    stats["hang_details"].append(f"PARAM_REQUEST_READ of vehicle {sysid}: "
                                                 f"{'no answer' if pv is None else pv}")
                else:
                    stats["param_reads"] += 1
                    stats["max_param_read_s"] = max(stats["max_param_read_s"], dt)
                if cycle % 4 == 0 and sysid in toggles:
                    for mode in (toggles[sysid][1], toggles[sysid][0]):
                        t = time.monotonic()
                        res = set_mode(c, sysid, mode, hang_timeout)
                        dt = time.monotonic() - t
                        if res != C.MAV_RESULT_ACCEPTED:
                            stats["hangs"] += 1
                            stats["hang_details"].append(
                                f"DO_SET_MODE {mode} of vehicle {sysid}: result {res}")
                        else:
                            stats["mode_changes"] += 1
                            stats["max_mode_change_s"] = max(stats["max_mode_change_s"], dt)
                c.pump()
                silent = 0.0 if c.last_hb is None else time.monotonic() - c.last_hb
                if max(c.max_hb_gap, silent) > hang_timeout:
                    stats["hangs"] += 1
                    stats["hang_details"].append(f"no heartbeat of vehicle {sysid} for "
                                                 f"{max(c.max_hb_gap, silent):.1f} s")
                    c.last_hb, c.max_hb_gap = time.monotonic(), 0.0
            time.sleep(0.02)
    except Exception as exc:
        stats["errors"].append(repr(exc))
    for c in clients.values():
        stats["max_heartbeat_gap_s"] = max(stats["max_heartbeat_gap_s"], c.max_hb_gap)
        c.close()
    stats["hang_details"] = stats["hang_details"][:20]
    conn.send(stats)


class FuzzSocket:
    """The fuzzer's side of one endpoint: a TCP connection or the UDP link of one vehicle."""

    def __init__(self, stream: Stream, port: int | None = None, udp=None, addr=None) -> None:
        self.stream = stream
        self.port = port
        self.udp = udp  # shared UDP socket (the GCS port the vehicles send to)
        self.addr = addr
        self.out = bytearray()
        self.datagrams: list[bytes] = []
        self.sock = None
        self.rx = 0
        self.last_progress = time.monotonic()
        if port is not None:
            self.connect()

    def connect(self) -> None:
        self.sock = socket.create_connection(("127.0.0.1", self.port), timeout=10)
        self.sock.setblocking(False)
        self.out.clear()
        self.stream.reset()
        self.last_progress = time.monotonic()

    def queue(self, unit: bytes) -> None:
        if self.udp is not None:
            self.datagrams.append(unit)
        else:
            self.out += unit

    def pending(self) -> int:
        return len(self.out) + sum(map(len, self.datagrams))

    def flush(self) -> None:
        if self.udp is not None:
            sent = 0
            while self.datagrams and sent < 64:
                try:
                    self.udp.sendto(self.datagrams[0], self.addr)
                except BlockingIOError:
                    return
                except ConnectionRefusedError:
                    pass  # an ICMP error from an earlier datagram
                del self.datagrams[0]
                sent += 1
            self.last_progress = time.monotonic()
            return
        while self.out:
            try:
                n = self.sock.send(self.out)
            except (BlockingIOError, InterruptedError):
                return
            del self.out[:n]
            self.last_progress = time.monotonic()

    def drain(self) -> None:
        if self.sock is None:
            while True:  # the GCS port every vehicle sends to: read and drop
                try:
                    self.rx += len(self.udp.recvfrom(65535)[0])
                except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                    return
        while True:
            try:
                data = self.sock.recv(1 << 20)
            except (BlockingIOError, InterruptedError):
                return
            if not data:
                raise ConnectionError(f"simulator closed TCP {self.port}")
            self.rx += len(data)


def run_endpoints(frames: int, seed: int, vehicles: int = 2, speedup: float = 4.0,
                  udp: bool = True, signing_key: bytes | None = None,
                  hang_timeout: float = 5.0, progress=None) -> dict:
    """Fuzz a simulator process on all its endpoints; see the module docstring."""
    import multiprocessing

    from simulator import sitl

    t0 = time.monotonic()
    r = random.Random(seed)
    summary = _summary("endpoints", seed, signing_key)
    counts = summary["categories"]
    base = sitl.free_base_port(vehicles, start=33000)
    ports = [base + 10 * i for i in range(vehicles)]
    tmp = Path(tempfile.mkdtemp(prefix="fuzz_mavlink_"))
    gcs = None
    cmd = [sys.executable, "-m", "companion.cli", "simulator", "--vehicles", str(vehicles),
           "--base-port", str(base), "--speedup", str(speedup), "--no-terrain"]
    if udp:
        gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        gcs.bind(("127.0.0.1", 0))
        gcs.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        cmd += ["--gcs", f"udp:127.0.0.1:{gcs.getsockname()[1]}"]
    if signing_key is not None:
        (tmp / "key.bin").write_bytes(signing_key)
        cmd += ["--signing-key", str(tmp / "key.bin")]
    err = open(tmp / "simulator.stderr", "w+")
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err)
    socks: list[FuzzSocket] = []
    ctx = multiprocessing.get_context("fork")
    n_invalid = int(frames * INVALID_SHARE)
    sent = units = 0
    probes: dict[str, dict] = {}

    def inspect(what):
        """``what(client, sysid)`` for every vehicle on fresh connections."""
        out = {}
        for k, port in enumerate(ports):
            c = Client(port, signing_key, link_id=150 + k)
            try:
                out[k + 1] = what(c, k + 1)
            finally:
                c.close()
        return out

    try:
        _wait_ports(proc, ports)
        for k, port in enumerate(ports):
            socks.append(FuzzSocket(Stream(r, k + 1, signing_key, link_id=1 + k), port))
        if gcs is not None:
            for addr, sysid in sorted(_udp_sources(gcs, vehicles).items()):
                socks.append(FuzzSocket(Stream(r, sysid, signing_key, link_id=50 + sysid,
                                               datagrams=True), udp=gcs, addr=addr))
        toggles = inspect(_prepare)
        before = inspect(snapshot)
        for phase, budget in (("A", n_invalid), ("B", frames - n_invalid)):
            here, there = ctx.Pipe(duplex=False)
            stop = ctx.Event()
            prober = ctx.Process(target=_prober, args=(ports, signing_key, toggles,
                                                       hang_timeout, there, stop), daemon=True)
            prober.start()
            try:
                end = sent + budget
                while sent < end:
                    fs = r.choices(socks, weights=[1.0 if s.udp is None else 0.3
                                                   for s in socks])[0]
                    cat = draw_category(r, phase, signing_key is not None,
                                        tcp=fs.udp is None)
                    if cat == "churn":  # hang up in the middle of a frame, come back
                        fs.queue(fs.stream.unit("truncated")[0])
                        _pump(socks, proc, summary, hang_timeout, until_empty=fs)
                        fs.sock.close()
                        fs.connect()
                        counts["churn"] = counts.get("churn", 0) + 1
                        continue
                    unit, n = fs.stream.unit(cat)
                    fs.queue(unit)
                    counts[cat] = counts.get(cat, 0) + n
                    sent += n
                    units += 1
                    if fs.pending() > 1 << 16 or units % 16 == 0:
                        _pump(socks, proc, summary, hang_timeout)
                    if progress and units % 20000 == 0:
                        progress(f"{sent} frames, {time.monotonic() - t0:.0f} s")
                for fs in socks:
                    _pump(socks, proc, summary, hang_timeout, until_empty=fs)
                _barrier(socks, summary, hang_timeout)
            finally:
                stop.set()
                stats = here.recv() if here.poll(hang_timeout * 3 + 10) else \
                    {"errors": ["prober sent no statistics"]}
                prober.join(10)
                if prober.is_alive():
                    prober.kill()
                probes[phase] = stats
                summary["hangs"] += stats.get("hangs", 0)
                summary["hang_details"] += stats.get("hang_details", [])
                if stats.get("errors"):
                    summary["hangs"] += 1
                    summary["hang_details"] += [f"prober: {e}" for e in stats["errors"]]
            if phase == "A":
                after = inspect(snapshot)
                for s, snap in before.items():
                    for field_, v in snap.items():
                        if after[s][field_] != v:
                            summary["state_changes"] += 1
                            summary["state_change_details"].append(
                                {"vehicle": s, "field": field_, "before": v,
                                 "after": after[s][field_]})
            else:
                for s, snap in inspect(snapshot).items():
                    for problem in _sane(snap, s):
                        summary["sanity_failures"] += 1
                        summary["sanity_details"].append(f"vehicle {s}: {problem}")
        summary["after_fuzz_ok"] = all(inspect(lambda c, s: _after(c, s, summary)).values())
    except Abort:
        summary["after_fuzz_ok"] = False
    except (ConnectionError, OSError) as exc:
        summary["crashes"] += 1
        summary["crash_details"].append(repr(exc))
        summary["after_fuzz_ok"] = False
    finally:
        for fs in socks:
            if fs.sock is not None:
                fs.sock.close()
        alive = proc.poll() is None
        proc.terminate()
        try:
            code = proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            code = proc.wait()
            summary["hangs"] += 1
            summary["hang_details"].append("simulator did not stop on SIGTERM")
        err.seek(0)
        text = err.read()
        err.close()
        if not alive or code not in (0, -15) or "Traceback" in text:
            summary["crashes"] += 1
            summary["crash_details"].append(
                {"exit": code, "alive_at_end": alive, "stderr": text[-3000:]})
        summary["simulator_exit"] = code
        if gcs is not None:
            gcs.close()
        import shutil

        shutil.rmtree(tmp, ignore_errors=True)  # (the simulator's stderr is in the summary)
    summary.update(frames=sent, units=units, redrawn=sum(s.stream.redrawn for s in socks),
                   phase_frames={"invalid": n_invalid, "hostile": frames - n_invalid},
                   endpoints={"tcp": ports, "udp": len(socks) - len(ports)},
                   bytes_received=sum(s.rx for s in socks))
    for key_ in ("param_reads", "mode_changes"):
        summary[key_] = sum(p.get(key_, 0) for p in probes.values())
    summary["max_latency_s"] = {
        kind: round(max([p.get(f"max_{kind}_s", 0.0) for p in probes.values()] or [0.0]), 3)
        for kind in ("param_read", "mode_change")}
    summary["max_heartbeat_gap_s"] = round(
        max([p.get("max_heartbeat_gap_s", 0.0) for p in probes.values()] or [0.0]), 3)
    summary["duration_s"] = round(time.monotonic() - t0, 2)
    summary["frames_per_s"] = round(sent / max(summary["duration_s"], 1e-9))
    summary["ok"] = _ok(summary)
    return summary


def _wait_ports(proc, ports: list[int]) -> None:
    end = time.monotonic() + 60
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise ConnectionError(f"simulator exited with {proc.returncode}")
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", ports[-1])) == 0:
                return
        time.sleep(0.1)
    raise ConnectionError("simulator did not start")


def _udp_sources(gcs: socket.socket, vehicles: int) -> dict:
    """The simulator's UDP source address of each vehicle, from its telemetry."""
    p = parser()
    found: dict = {}
    gcs.settimeout(1.0)
    end = time.monotonic() + 15
    while len(set(found.values())) < vehicles and time.monotonic() < end:
        try:
            data, addr = gcs.recvfrom(65535)
        except TimeoutError:
            continue
        for m in codec.parse_frames(p, data):
            found.setdefault(addr, m.get_srcSystem())
    gcs.setblocking(False)
    return found


def _prepare(c: Client, s: int) -> tuple[int, int]:
    """Non-default state: a mission and two parameters; even vehicles armed in FBWA. Returns
    the prober's mode toggle for the vehicle (its mode, another one)."""
    items = [(round(DEFAULT_LAT * 1e7), round(DEFAULT_LON * 1e7), 0.0)]
    items += [(round((DEFAULT_LAT + dn) * 1e7), round((DEFAULT_LON + de) * 1e7), alt)
              for dn, de, alt in ((0.003, 0.0, 60.0), (0.003, 0.003, 80.0))]
    if not upload_mission(c, s, items):
        raise ConnectionError(f"mission upload to vehicle {s} failed")
    for name, value in (("WP_LOITER_RAD", 55.0), ("RTL_ALTITUDE", 120.0)):
        c.send(mav.MAVLink_param_set_message(s, 1, name.encode(), value, 9))
        if c.wait("PARAM_VALUE", lambda m, n=name: m.param_id == n, 5) is None:
            raise ConnectionError(f"PARAM_SET {name} on vehicle {s} failed")
    mode = int(codec.PlaneMode.MANUAL)
    if s % 2 == 0:
        c.send(_cmd(s, C.MAV_CMD_COMPONENT_ARM_DISARM, 1))
        c.wait("COMMAND_ACK", lambda m: m.command == C.MAV_CMD_COMPONENT_ARM_DISARM, 5)
        mode = int(codec.PlaneMode.FBWA)
        set_mode(c, s, mode)
    return mode, int(codec.PlaneMode.STABILIZE)


class Abort(Exception):
    """The run cannot go on (recorded as a crash or hang before raising)."""


def _pump(socks, proc, summary, hang_timeout, until_empty=None) -> None:
    """Send what the sockets take and drain what comes back, until the backlog is small (or
    ``until_empty`` has sent everything); a dead simulator is a crash, a stall a hang."""
    while True:
        for fs in socks:
            fs.flush()
            fs.drain()
        waiting = [until_empty] if until_empty is not None else socks
        limit = 0 if until_empty is not None else 1 << 17
        if all(fs.pending() <= limit for fs in waiting):
            return
        if proc.poll() is not None:
            summary["crashes"] += 1
            summary["crash_details"].append(f"simulator exited with {proc.returncode}")
            raise Abort
        for fs in waiting:
            if fs.pending() and time.monotonic() - fs.last_progress > hang_timeout:
                summary["hangs"] += 1
                summary["hang_details"].append(f"sending to {fs.port or fs.addr} stalled for "
                                               f"{hang_timeout} s")
                raise Abort
        time.sleep(0.001)


def _barrier(socks, summary, hang_timeout) -> None:
    """Wait until the simulator has read everything (a TIMESYNC answered on each socket)."""
    for fs in socks:
        token = random.getrandbits(62)
        frame = fs.stream.enc.pack(mav.MAVLink_timesync_message(0, token))
        fs.queue(fs.stream.valid([frame]))
        p = parser()
        end = time.monotonic() + hang_timeout * 3
        last_try = time.monotonic()
        ok = False
        while time.monotonic() < end and not ok:
            fs.flush()
            data = b""
            try:
                if fs.udp is not None:
                    if time.monotonic() - last_try > 0.5:  # datagrams may be dropped
                        last_try = time.monotonic()
                        fs.queue(fs.stream.valid(
                            [fs.stream.enc.pack(mav.MAVLink_timesync_message(0, token))]))
                    data = fs.udp.recvfrom(65535)[0]
                else:
                    data = fs.sock.recv(1 << 20)
                    if not data:
                        raise ConnectionError(f"simulator closed TCP {fs.port}")
            except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                time.sleep(0.002)
                continue
            ok = any(m.get_type() == "TIMESYNC" and m.ts1 == token
                     for m in codec.parse_frames(p, data))
        if not ok:
            summary["hangs"] += 1
            summary["hang_details"].append(f"barrier on {fs.port or fs.addr} not answered")


def _sane(snap: dict, sysid: int) -> list[str]:
    bad = []
    if snap["mode"] not in MODES:
        bad.append(f"mode {snap['mode']}")
    if snap["params"].get("SYSID_THISMAV") != sysid:
        bad.append(f"SYSID_THISMAV {snap['params'].get('SYSID_THISMAV')}")
    bad += [f"param {n}={v}" for n, v in snap["params"].items() if not math.isfinite(v)]
    if len(snap["params"]) < 10:
        bad.append(f"only {len(snap['params'])} parameters")
    if snap["mission"] is None or None in snap["mission"]:
        bad.append("mission download failed")
    pos = snap["position"]
    if pos is None or not (abs(pos[0]) <= 90e7 and abs(pos[1]) <= 180e7):
        bad.append(f"position {pos}")
    return bad


def _after(c: Client, s: int, summary: dict) -> bool:
    """Valid traffic after the fuzz: heartbeat, PARAM_REQUEST_READ and a mode change."""
    c.send(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    hb = c.wait("HEARTBEAT", lambda m: m.get_srcSystem() == s, 10)
    pv = read_param(c, s, "SYSID_THISMAV", 10)
    res = set_mode(c, s, int(codec.PlaneMode.LOITER), 10)
    if hb is None or pv is None or res != C.MAV_RESULT_ACCEPTED:
        summary["hang_details"].append(f"after the fuzz, vehicle {s}: heartbeat {hb}, "
                                       f"param {pv}, mode change result {res}")
        return False
    return True


# -- command line -------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=50_000, help="frames to send (default 50000)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--vehicles", type=int, default=None,
                    help="vehicles (default 2 on endpoints, 3 in-process)")
    ap.add_argument("--in-process", action="store_true",
                    help="fuzz a server object with full state checks instead of a process")
    ap.add_argument("--speedup", type=float, default=4.0)
    ap.add_argument("--no-udp", action="store_true", help="no UDP GCS link to fuzz")
    ap.add_argument("--signing-key", type=Path, default=None,
                    help="key file (as the simulator's --signing-key): fuzz with signing on")
    ap.add_argument("--hang-timeout", type=float, default=5.0, help="seconds (default 5)")
    args = ap.parse_args(argv)
    key = None
    if args.signing_key is not None:
        from companion.mavlink.signing import read_signing_key

        key = read_signing_key(args.signing_key)

    def progress(text: str) -> None:
        print(f"fuzz_mavlink: {text}", file=sys.stderr, flush=True)

    if args.in_process:
        s = run_in_process(args.frames, args.seed, args.vehicles or 3, key, progress=progress)
    else:
        s = run_endpoints(args.frames, args.seed, args.vehicles or 2, args.speedup,
                          not args.no_udp, key, args.hang_timeout, progress=progress)
    print(json.dumps(s, default=str))
    return 0 if s["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())

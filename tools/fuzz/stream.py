"""The fuzz categories and one connection's byte stream: :class:`Stream` draws a unit of a
category and keeps a replica of the simulator's parser for that connection, so that a phase A
unit provably decodes to nothing and every valid frame starts at a frame boundary."""

from __future__ import annotations

import hashlib
import random
import struct

from companion.mavlink import codec

from .messages import (
    MESSAGES,
    NAN,
    NONFINITE_COMMANDS,
    PARAM_NAMES,
    TARGETED,
    _cls,
    build,
    extremify,
    nonfinite,
    plausible,
)
from .wire import GCS_COMPID, GCS_SYSID, C, Encoder, parser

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
#: Phase A categories whose units must decode to nothing: the :class:`Stream`
#: method drawing a candidate.
_INVALID_MAKERS = {"random": "_random_bytes", "junk": "_junk_frame",
                   "truncated": "_truncated_frame", "bitflip": "_bitflipped_frame",
                   "bad_crc": "_bad_crc_frame", "header": "_bad_header_frame",
                   "unsigned": "_unsigned_frame", "badsig": "_badsig_frame",
                   "replay": "_replayed_frame", "stale": "_stale_frame"}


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

    def unit(self, cat: str) -> tuple[bytes, int]:
        """One unit of category ``cat``: (bytes, frames it counts as)."""
        if cat == "replay" and not self.sent_signed:
            cat = "stale"  # (a replay before anything signed was sent)
        if cat in _INVALID_MAKERS:
            return self.invalid(getattr(self, _INVALID_MAKERS[cat])), 1
        r = self.r
        if cat == "wrong_target":  # valid frames: the vehicle has to ignore them
            name = r.choice(TARGETED)
            return self.valid([self.frame(name, plausible(r, name, self.sysid, wrong=True))]), 1
        if cat == "nonfinite":
            return self._nonfinite()
        if cat in ("extreme", "mavlink1"):
            return self._plausible_unit(cat)
        if cat == "flood":
            return self._flood()
        raise KeyError(cat)

    # phase A candidates (see invalid)
    def _random_bytes(self) -> bytes:
        """Random bytes, often starting with a MAVLink 1 or 2 magic byte."""
        r = self.r
        n = r.choice((1, 2, 5, 12, 40, 100, 280))
        data = bytearray(r.randbytes(r.randint(1, n)))
        if r.random() < 0.6:
            data[0] = r.choice((0xFD, 0xFE))
        return bytes(data)

    def _junk_frame(self) -> bytes:
        """A MAVLink 2 header of a handled message id, random payload and CRC."""
        r = self.r
        cls = _cls(r.choice(list(MESSAGES)))
        size = cls.unpacker.size
        plen = r.choice((size, r.randint(0, size), r.randint(0, 255)))
        hdr = struct.pack("<BBBBBBBHB", 0xFD, plen, r.choice((0, 0, 1)), 0,
                          r.randrange(256), GCS_SYSID, GCS_COMPID, cls.id & 0xFFFF,
                          cls.id >> 16)
        return hdr + r.randbytes(plen + 2)

    def _truncated_frame(self) -> bytes:
        """A valid frame cut short."""
        r = self.r
        f = self._some_valid_frame()
        return f[:r.randint(1, len(f) - 1)]

    def _bitflipped_frame(self) -> bytes:
        """A valid frame with 1 to 4 flipped bits."""
        r = self.r
        f = bytearray(self._some_valid_frame())
        for _ in range(r.randint(1, 4)):
            f[r.randrange(len(f))] ^= 1 << r.randrange(8)
        return bytes(f)

    def _bad_crc_frame(self) -> bytes:
        """A valid frame with a corrupted checksum."""
        r = self.r
        f = bytearray(self._some_valid_frame())
        at = len(f) - 2 - (13 if self.key else 0)
        f[at + r.randrange(2)] ^= r.randint(1, 255)
        return bytes(f)

    def _bad_header_frame(self) -> bytes:
        """A valid frame with a corrupted length, incompat_flags, message id or source."""
        r = self.r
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

    def _unsigned_frame(self) -> bytes:
        """(signing on) A frame that would be answered, unsigned."""
        return self.plain.pack(self._nonsilent())

    def _badsig_frame(self) -> bytes:
        """(signing on) A frame that would be answered, signed with another key."""
        return self.other.pack(self._nonsilent())

    def _replayed_frame(self) -> bytes:
        """(signing on) A signed frame sent before, byte for byte."""
        return self.r.choice(self.sent_signed)

    def _stale_frame(self) -> bytes:
        """(signing on) A frame that would be answered, signed behind its stream's last frame
        or more than a minute behind the receiver's clock."""
        r = self.r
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


    # phase B units
    def _plausible_unit(self, cat: str) -> tuple[bytes, int]:
        """An ``extreme`` (fields made extreme) or ``mavlink1`` frame of a handled message, now
        and then from another source (a plausible one where the extreme fields do not pack)."""
        r = self.r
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

    def _flood(self) -> tuple[bytes, int]:
        """A burst of 20 to 200 cheap valid requests."""
        r = self.r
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

"""MAVFTP (FILE_TRANSFER_PROTOCOL 110) as ArduPilot serves it, for one simulated vehicle.

Pure protocol logic: :meth:`FtpServer.handle` takes one request payload (the message's 251-byte
``payload`` field) and returns the reply payloads; no sockets, no clock (``now`` [s] is passed
in). The only file is ``@PARAM/param.pck``, the packed parameter table; every other path is
missing (ENOENT -> NAK FileNotFound), as on a vehicle without an SD card.

Rules, from ``libraries/GCS_MAVLink/GCS_FTP.cpp`` (summary in shared/reference/ardupilot.md §7):

- ``GCS_FTP::setup_reply``: a reply carries seq + 1, the request's session, req_opcode = the
  request's opcode.
- ``GCS_FTP::error``: a NAK is opcode 129, size 1, data[0] = the error; FailErrno adds the errno
  byte (size 2), except ENOENT -> FileNotFound 10 and EEXIST -> FileExists 8.
- ``GCS_FTP::worker``: ResetSessions is always ACKed; a repeated request (seq + 1 equal to the
  last reply's seq, same session) gets the last reply again.
- ``GCS_FTP::Session::handle_request``: None -> ACK; TerminateSession closes; OpenFileRO answers
  the file size (the param file's estimate: 12 bytes a parameter, ``AP_Filesystem_Param::stat``)
  and a second open on a session with an open file -> Fail; ReadFile/BurstReadFile without an
  open file -> FileNotFound; a read at the end -> EndOfFile; BurstReadFile streams every packet
  with seq + 1 each, burst_complete on the short last one, then the EndOfFile NAK; anything this
  vehicle does not implement (writes, directories, rename, CRC, truncate) -> Fail, as ArduPilot's
  ``default:`` branch.
- ``libraries/AP_Filesystem/AP_Filesystem_Param.cpp``: the param.pck format (header magic
  0x671b, 0x671c with defaults; num_params; total_params; per parameter a type/flags byte, a
  common-prefix/name-length byte, the name suffix and the value, little-endian), zero padding
  so that no value crosses a block of the handle's read size, ``?start=&count=&withdefaults=``,
  and one read size per handle (another size -> EINVAL).
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

# opcodes (GCS_FTP.h FTP_OP)
NONE, TERMINATE, RESET, LIST_DIR, OPEN_RO, READ, CREATE, WRITE = 0, 1, 2, 3, 4, 5, 6, 7
REMOVE, MKDIR, RMDIR, OPEN_WO, TRUNCATE, RENAME, CRC32, BURST_READ = 8, 9, 10, 11, 12, 13, 14, 15
ACK, NAK = 128, 129
# errors (GCS_FTP.h FTP_ERROR)
FAIL, FAIL_ERRNO, INVALID_DATA_SIZE, INVALID_SESSION, NO_SESSIONS, EOF = 1, 2, 3, 4, 5, 6
FILE_EXISTS, FILE_NOT_FOUND = 8, 10
ENOENT, EINVAL = 2, 22
DATA_LEN = 239  # payload bytes after the 12-byte header
PAYLOAD_LEN = 251
SESSION_TIMEOUT_S = 3.0  # GCS_FTP.cpp FTP_SESSION_TIMEOUT: an idle session may be reused
MAX_SESSIONS = 3
BURST_PACKETS = 2000  # GCS_FTP.cpp transfer_size: enough for the whole parameter file
PARAM_PATH = "@PARAM/param.pck"
MAGIC, MAGIC_DEFAULTS = 0x671B, 0x671C
#: MAV_PARAM_TYPE -> (AP_Param type of param.pck, struct format of its value)
AP_TYPES = {1: (1, "<b"), 2: (1, "<b"), 3: (2, "<h"), 4: (2, "<h"), 5: (3, "<i"), 6: (3, "<i"),
            9: (4, "<f")}


@dataclass
class Op:
    """One FTP payload, decoded (field layout of GCS_FTP::handle_file_transfer_protocol)."""

    seq: int
    session: int
    opcode: int
    size: int = 0
    req_opcode: int = 0
    burst_complete: int = 0
    offset: int = 0
    data: bytes = b""

    @classmethod
    def parse(cls, payload: Sequence[int]) -> Op:
        b = bytes(payload).ljust(PAYLOAD_LEN, b"\0")
        seq, session, opcode, size, req, burst, _pad, offset = struct.unpack_from("<HBBBBBBI", b)
        return cls(seq, session, opcode, size, req, burst, offset, b[12:PAYLOAD_LEN])

    def pack(self) -> list[int]:
        head = struct.pack("<HBBBBBBI", self.seq & 0xFFFF, self.session, self.opcode, self.size,
                           self.req_opcode, self.burst_complete, 0, self.offset & 0xFFFFFFFF)
        return list((head + self.data[:DATA_LEN]).ljust(PAYLOAD_LEN, b"\0"))


@dataclass(frozen=True)
class ParamEntry:
    """One parameter as param.pck packs it: name, MAV_PARAM_TYPE, value, default."""

    name: str
    mav_type: int
    value: float
    default: float


def _encode(mav_type: int, value: float) -> bytes:
    fmt = AP_TYPES.get(mav_type, AP_TYPES[9])[1]
    return struct.pack(fmt, float(value) if fmt == "<f" else int(value))


def pack_params(entries: Sequence[ParamEntry], read_size: int, start: int = 0, count: int = 0,
                with_defaults: bool = False) -> bytes:
    """The whole ``@PARAM/param.pck`` file as ``AP_Filesystem_Param::pack_param`` builds it for
    a handle whose reads are ``read_size`` bytes (the padding depends on it).

    ``start``/``count`` select part of the table (count 0 = to the end); ``total_params`` is
    always the whole table's size. Raises ValueError where ArduPilot answers EINVAL.
    """
    total = len(entries)
    if total <= start:
        raise ValueError("start past the last parameter")
    chosen = entries[start:start + count] if count else entries[start:]
    header = struct.pack("<HHH", MAGIC_DEFAULTS if with_defaults else MAGIC, len(chosen), total)
    body = bytearray()
    last = b""
    for e in chosen:
        name = e.name.encode()[:16]
        common = 0
        while common < min(len(name), len(last)) and name[common] == last[common]:
            common += 1
        suffix = name[common:]
        if not suffix:  # a name equal to the previous one's start: resend its last byte
            common -= 1
            suffix = name[common:]
        ap_type = AP_TYPES.get(e.mav_type, AP_TYPES[9])[0]
        value = _encode(e.mav_type, e.value)
        add_default = with_defaults and e.value != e.default
        packed_len = 2 + len(suffix) + len(value) * (2 if add_default else 1)
        pad = b""
        if len(value) > 1:  # keep the value inside one read block (re-reads stay consistent)
            end = len(body) + len(header) + packed_len
            mod = end % read_size
            if 0 < mod < len(value):
                pad = bytes(len(value) - mod)
        body += pad + bytes([ap_type | (int(add_default) << 4),
                             common | ((len(suffix) - 1) << 4)]) + suffix + value
        if add_default:
            body += _encode(e.mav_type, e.default)
        last = name
    return header + bytes(body)


def _query(path: str) -> dict[str, int] | None:
    """``param.pck?start=N&count=C&withdefaults=B`` arguments; None if malformed (EINVAL)."""
    q: dict[str, int] = {"start": 0, "count": 0, "withdefaults": 0}
    if "?" not in path:
        return q
    for part in path.split("?", 1)[1].split("&"):
        key, _, value = part.partition("=")
        if key not in q or not value.isdigit():
            continue  # ArduPilot skips what it does not recognise
        v = int(value)
        if v >= 0xFFFF or (key == "withdefaults" and v > 1):
            return None
        q[key] = v
    return q


@dataclass
class ParamFile:
    """An open ``@PARAM/param.pck`` handle: the table is packed at the first read, once the
    read size (and so the padding) is known."""

    entries: Sequence[ParamEntry]
    query: dict[str, int]
    read_size: int = 0
    content: bytes | None = None

    def read(self, offset: int, count: int) -> bytes | int:
        """Bytes at ``offset`` (empty at the end), or an errno."""
        if self.read_size == 0 and count > 0:
            self.read_size = count
        if self.read_size != count:
            return EINVAL  # one read size per handle
        if self.content is None:
            try:
                self.content = pack_params(self.entries, self.read_size, self.query["start"],
                                           self.query["count"], bool(self.query["withdefaults"]))
            except ValueError:
                return EINVAL
        return self.content[offset:offset + count]


@dataclass
class _Session:
    file: ParamFile | None = None
    last_send: float = 0.0  # [s]; 0 = idle


@dataclass
class FtpServer:
    """The MAVFTP server of one vehicle; ``params()`` gives its current parameter table.

    Sessions are keyed by the client's (sysid, compid, session id), as in ``GCS_FTP::worker``
    except that ArduPilot also keys them by channel: two links of one client id share them here.
    """

    params: Callable[[], Sequence[ParamEntry]]
    sessions: dict[tuple[int, int, int], _Session] = field(default_factory=dict)
    last_reply: tuple[tuple[int, int], Op] | None = None

    def handle(self, payload: Sequence[int], src: tuple[int, int], now: float
               ) -> tuple[list[list[int]], bool]:
        """Reply payloads to one request from ``src`` (sysid, compid), and whether the
        request opened ``@PARAM/param.pck`` (ArduPilot then sends its banner)."""
        req = Op.parse(payload)
        reply = Op(req.seq + 1, req.session, NAK, req_opcode=req.opcode)
        if req.opcode == RESET:
            for key in [k for k in self.sessions if k[:2] == src]:
                del self.sessions[key]
            reply.opcode = ACK
            self.last_reply = (src, reply)
            return [reply.pack()], False
        if req.opcode in (ACK, NAK):
            return [], False  # GCS_FTP.cpp: eaten, never answered
        session = self._session(src, req.session, now)
        if session is None:
            return [self._error(reply, NO_SESSIONS).pack()], False
        last = self.last_reply
        if last is not None and last[0] == src and last[1].session == req.session and \
                (req.seq + 1) & 0xFFFF == last[1].seq:
            return [last[1].pack()], False  # a re-request: the reply was lost
        replies, banner = self._request(req, reply, session, now)
        if replies:
            self.last_reply = (src, replies[-1])
        return [r.pack() for r in replies], banner

    def _session(self, src, sid: int, now: float) -> _Session | None:
        key = (*src, sid)
        if key in self.sessions:
            return self.sessions[key]
        if len(self.sessions) >= MAX_SESSIONS:
            oldest = min(self.sessions, key=lambda k: self.sessions[k].last_send)
            s = self.sessions[oldest]
            if s.last_send != 0 and now - s.last_send < SESSION_TIMEOUT_S:
                return None  # every session busy
            del self.sessions[oldest]
        self.sessions[key] = _Session()
        return self.sessions[key]

    @staticmethod
    def _error(reply: Op, error: int, errno: int = 0) -> Op:
        reply.opcode, reply.size, reply.data = NAK, 1, bytes([error])
        if error == FAIL_ERRNO:
            if errno == ENOENT:
                reply.data = bytes([FILE_NOT_FOUND])
            else:
                reply.size, reply.data = 2, bytes([FAIL_ERRNO, errno])
        return reply

    def _request(self, req: Op, reply: Op, s: _Session, now: float) -> tuple[list[Op], bool]:
        s.last_send = now
        if req.size > DATA_LEN:
            return [self._error(reply, INVALID_DATA_SIZE)], False
        op = req.opcode
        if op == NONE:
            reply.opcode = ACK
        elif op == TERMINATE:
            s.file, s.last_send = None, 0.0
            reply.opcode = ACK
        elif op == LIST_DIR:
            self._error(reply, FAIL_ERRNO, ENOENT)  # no directories on this vehicle
        elif op == OPEN_RO:
            return self._open(req, reply, s, now)
        elif op in (READ, BURST_READ):
            if s.file is None:
                return [self._error(reply, FILE_NOT_FOUND)], False
            if op == BURST_READ:
                return self._burst(req, reply, s.file), False
            data = s.file.read(req.offset, min(DATA_LEN, req.size))
            if isinstance(data, int):
                self._error(reply, FAIL_ERRNO, data)
            elif not data:
                self._error(reply, EOF)
            else:
                reply.opcode, reply.offset, reply.size, reply.data = ACK, req.offset, len(data), \
                    data
        else:
            self._error(reply, FAIL)  # not implemented here (ArduPilot's default: branch)
        return [reply], False

    def _open(self, req: Op, reply: Op, s: _Session, now: float) -> tuple[list[Op], bool]:
        if s.file is not None:
            return [self._error(reply, FAIL)], False  # one open file per session
        raw = req.data[:req.size]
        if req.size == 0 or b"\0" in raw.rstrip(b"\0"):
            return [self._error(reply, INVALID_DATA_SIZE)], False
        path = raw.rstrip(b"\0").decode("ascii", "replace")
        if path.split("?", 1)[0] != PARAM_PATH:
            return [self._error(reply, FAIL_ERRNO, ENOENT)], False
        query = _query(path)
        if query is None:
            return [self._error(reply, FAIL_ERRNO, EINVAL)], False
        entries = list(self.params())
        s.file, s.last_send = ParamFile(entries, query), now
        reply.opcode, reply.size = ACK, 4
        reply.data = struct.pack("<I", 12 * len(entries))  # AP_Filesystem_Param::stat estimate
        return [reply], True

    def _burst(self, req: Op, reply: Op, f: ParamFile) -> list[Op]:
        max_read = req.size or DATA_LEN
        out: list[Op] = []
        offset = req.offset  # the handle's position: reads are sequential after one seek
        for i in range(BURST_PACKETS):
            data = f.read(offset, min(DATA_LEN, max_read))
            if isinstance(data, int):
                out.append(self._error(reply, FAIL_ERRNO, data))
                break
            if not data:
                out.append(self._error(reply, EOF))
                break
            offset += len(data)
            reply.opcode, reply.offset, reply.size, reply.data = ACK, req.offset + i * max_read, \
                len(data), data
            reply.burst_complete = int(len(data) < max_read or i == BURST_PACKETS - 1)
            out.append(Op(**vars(reply)))
            if len(data) < max_read:
                reply.offset += len(data)  # the EndOfFile NAK that follows names the end
            reply.seq += 1
        return out

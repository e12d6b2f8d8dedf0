"""The simulated vehicles' links: each vehicle's TCP server (5760 + 10 i, like ArduPilot SITL)
and optional UDP outs, one :class:`Link` per client with its own parser, MAVLink 2 signing and
telemetry schedule, sending within a TCP client's write buffer, reading in bounded chunks and a
.tlog record per frame.

:class:`LinkEndpoints` is the base of :class:`simulator.mavlink.server.SimulatorServer`: what a
link receives goes to the server's ``_dispatch``, telemetry comes from its ``_telemetry``.
"""

from __future__ import annotations

import heapq
import math
import selectors
import socket
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.errors import FieldError
from companion.mavlink import codec, signing
from simulator.mavlink import downlink

#: Bytes read from one TCP client per loop turn: a client flooding requests (each a burst of
#: replies) must not hold up the other links' telemetry and replies for long
READ_CHUNK = 8192
#: A TCP link's write buffer [bytes]: AP_HAL_SITL's UARTDriver ``_writebuffer`` (16 KiB).
TX_BUFFER_BYTES = 16384


def _msg_id(name: str) -> int:
    return getattr(mav, f"MAVLINK_MSG_ID_{name}")


#: Default telemetry rates and REQUEST_DATA_STREAM groups, by message id.
DEFAULT_RATES = {_msg_id(n): hz for n, hz in downlink.DEFAULT_RATES_HZ.items()}
STREAM_GROUPS = {sid: tuple(_msg_id(n) for n in names)
                 for sid, names in downlink.STREAM_MESSAGES.items()}


class _Sink:
    """File-like object pymavlink's MAVLink wants; we send frames ourselves."""

    def write(self, data: bytes) -> None:  # pragma: no cover - never used for sending
        pass


class SigningParser(mav.MAVLink):
    """pymavlink's parser, except that a frame with a bad signature leaves its stream's
    timestamp alone: pymavlink records the timestamp before it checks the signature, so one
    forged frame stamped in the future would lock the real sender out."""

    def check_signature(self, msgbuf, src_system, src_component) -> bool:
        streams = self.signing.stream_timestamps
        key = (msgbuf[-13], src_system, src_component)
        before = streams.get(key)
        if super().check_signature(msgbuf, src_system, src_component):
            return True
        if before is None:
            streams.pop(key, None)
        else:
            streams[key] = before
        return False


@dataclass
class Link:
    """One client connection of one vehicle, with its own parser, signing and stream rates."""

    vehicle: int
    sock: socket.socket
    kind: str  # "tcp" or "udp"
    peer: tuple[str, int] | None
    parser: mav.MAVLink
    rates: dict[int, float] = field(default_factory=dict)  # msg id -> Hz
    generation: dict[int, int] = field(default_factory=dict)
    outbuf: bytearray = field(default_factory=bytearray)
    closed: bool = False


class LinkEndpoints:
    """Every socket of every vehicle of a :class:`simulator.mavlink.server.SimulatorServer`
    (its base; the vehicles, the configuration and the simulated time are the server's)."""

    def _init_links(self) -> None:
        self.sel = selectors.DefaultSelector()
        #: sysid -> signing stream timestamps, shared by all links of the vehicle (as
        #: ArduPilot's): a signed frame captured on one link cannot be replayed on another
        self.signing_streams: dict[int, dict] = {}
        self.links: list[Link] = []
        self.queue: list[tuple[float, int, int, int]] = []  # (due, link id, msg id, generation)
        self.messages_sent = 0
        self.frames_not_sent = 0  # frames a TCP client's full write buffer had no room for

    def _parser(self, sysid: int) -> mav.MAVLink:
        p = SigningParser(_Sink(), srcSystem=sysid, srcComponent=1)
        p.robust_parsing = True
        if self.config.signing_key is not None:
            p.signing.stream_timestamps = self.signing_streams.setdefault(sysid, {})
            p.signing.secret_key = self.config.signing_key
            p.signing.sign_outgoing = True
            p.signing.link_id = 0
            p.signing.timestamp = signing.timestamp()
            p.signing.allow_unsigned_callback = \
                lambda _m, msg_id: msg_id == mav.MAVLINK_MSG_ID_RADIO_STATUS
        return p

    def _open_endpoints(self) -> None:
        """Vehicle i's TCP server on base_port + 10 (fleet index), and its UDP outs."""
        c = self.config
        for i in range(len(self.pilots)):
            port = c.base_port + 10 * (self.index_offset + i)
            srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                srv.bind((c.host, port))
            except OSError as exc:
                raise FieldError("base_port", f"cannot listen on {c.host}:{port} ({exc})") \
                    from None
            srv.listen(4)
            srv.setblocking(False)
            self.sel.register(srv, selectors.EVENT_READ, ("accept", i))
            for out, step in ((c.gcs, 0), (c.companion, 1)):
                if out is None:
                    continue
                u = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                u.bind((c.host, 0))
                u.setblocking(False)
                link = self._add_link(i, u, "udp",
                                      (out[0], out[1] + step * (self.index_offset + i)))
                self.sel.register(u, selectors.EVENT_READ, ("link", link))

    def _add_link(self, i: int, sock, kind: str, peer) -> int:
        # the vehicle's own sysid (a mission may set it): it signs and stamps what we send
        link = Link(i, sock, kind, peer, self._parser(self.pilots[i].sysid))
        self.links.append(link)
        lid = len(self.links) - 1
        for msg_id, hz in DEFAULT_RATES.items():
            self._set_rate(lid, msg_id, hz)
        return lid

    def _set_rate(self, lid: int, msg_id: int, hz: float) -> None:
        link = self.links[lid]
        gen = link.generation.get(msg_id, 0) + 1
        link.generation[msg_id] = gen
        if hz > 0 and math.isfinite(hz):
            link.rates[msg_id] = min(hz, 50.0)
            heapq.heappush(self.queue, (self.t, lid, msg_id, gen))
        else:
            link.rates.pop(msg_id, None)

    # -- sending ---------------------------------------------------------------------------------

    def _send(self, lid: int, msg, stream: bool = False) -> None:
        link = self.links[lid]
        if link.closed:
            return
        try:
            data = msg.pack(link.parser)
        except Exception:  # a field out of range must never stop the loop
            return
        if stream and link.kind != "udp" and len(link.outbuf) + len(data) > TX_BUFFER_BYTES:
            # a client that does not keep up: the stream message is not sent, as ArduPilot
            # sends streams only while they fit its port's write buffer
            # (``HALSITL::UARTDriver::write`` takes at most ``txspace()``, and
            # ``GCS_MAVLINK::update_send`` checks the payload space before each message):
            # it sees gaps, never telemetry queued for minutes. (Replies, parameters and
            # acknowledgements are queued: ArduPilot defers them, ``send_queued_parameters``.)
            self.frames_not_sent += 1
            return
        # one sequence per channel, +1 a frame (the MAVLink C library ArduPilot sends with,
        # mavlink_helpers.h _mav_finalize_message_chan_send: current_tx_seq++); pymavlink's
        # pack() alone leaves it at 0, which a GCS counts as 255 frames lost per frame
        link.parser.seq = (link.parser.seq + 1) % 256
        self.messages_sent += 1
        if self.tlogs:
            self._log(link.vehicle, data)
        if link.kind == "udp":
            try:
                link.sock.sendto(data, link.peer)
            except OSError:
                pass
        else:
            link.outbuf += data

    def _broadcast(self, i: int, msgs) -> None:
        for lid, link in enumerate(self.links):
            if link.vehicle == i and not link.closed:
                for m in msgs:
                    self._send(lid, m)


    # -- receiving -------------------------------------------------------------------------------

    def _read(self, lid: int) -> None:
        link = self.links[lid]
        try:
            if link.kind == "udp":
                data, _ = link.sock.recvfrom(65535)
            else:
                data = link.sock.recv(READ_CHUNK)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            if link.kind == "tcp":
                self._close(lid)
            return
        for msg in codec.parse_frames(link.parser, data):
            if self.tlogs:  # one record per frame: a read may hold several, or half of one
                self._log(link.vehicle, msg.get_msgbuf())
            self._dispatch(lid, msg)

    def _log(self, i: int, frame: bytes) -> None:
        """One .tlog record (companion.mavlink.tlog: the project's one tlog writer)."""
        self.tlogs[i].record(frame)

    def _close(self, lid: int) -> None:
        link = self.links[lid]
        link.closed = True
        try:
            self.sel.unregister(link.sock)
        except (KeyError, ValueError):
            pass
        link.sock.close()

    def _poll(self, timeout: float) -> None:
        """Accept new TCP clients and read from every link with data, waiting up to
        ``timeout`` [s] for any."""
        for key, _ in self.sel.select(timeout=timeout):
            kind, arg = key.data
            if kind == "accept":
                self._accept(key.fileobj, arg)
            else:
                self._read(arg)

    def _accept(self, listener: socket.socket, i: int) -> None:
        """A new TCP client of vehicle i: a link of its own."""
        try:
            conn, _ = listener.accept()
        except OSError:
            return
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        lid = self._add_link(i, conn, "tcp", None)
        self.sel.register(conn, selectors.EVENT_READ, ("link", lid))

    def _stream(self) -> None:
        q = self.queue
        while q and q[0][0] <= self.t:
            due, lid, msg_id, gen = heapq.heappop(q)
            link = self.links[lid]
            if link.closed or link.generation.get(msg_id) != gen or msg_id not in link.rates:
                continue
            m = self._telemetry(link.vehicle, msg_id)
            if m is not None:
                self._send(lid, m, stream=True)
            nxt = due + 1.0 / link.rates[msg_id]
            heapq.heappush(q, (max(nxt, self.t), lid, msg_id, gen))

    def _flush(self) -> None:
        for lid, link in enumerate(self.links):
            if link.outbuf and not link.closed:
                try:
                    n = link.sock.send(link.outbuf)
                    del link.outbuf[:n]
                except (BlockingIOError, InterruptedError):
                    pass
                except OSError:
                    self._close(lid)

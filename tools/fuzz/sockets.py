"""The fuzzer's side of a simulator process's endpoints: one socket per TCP endpoint or UDP link,
pumped until the backlog is small, and a barrier that waits until the simulator has read
everything; a dead simulator is a crash and a stall a hang (:class:`Abort`)."""

from __future__ import annotations

import random
import socket
import time

from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink import codec

from .stream import Stream
from .wire import parser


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

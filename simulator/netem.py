"""A degraded-link proxy for MAVLink over TCP on loopback: frame loss, latency, jitter,
reordering and duplication, seeded.

It sits between the companion and the simulated vehicles (client -> proxy port -> vehicle
port), cuts each direction's byte stream into whole MAVLink frames and impairs every frame on
its own, as a lossy radio bridged onto a reliable link would. Times are vehicle seconds:
with a simulator running ``speedup`` times faster than the wall clock, the proxy waits
``latency / speedup`` of wall time, so the impairment means the same to the vehicles.
"""

from __future__ import annotations

import heapq
import random
import selectors
import socket
import threading
import time
from dataclasses import dataclass

from companion import checks
from companion.errors import UserError

MAGIC_V1, MAGIC_V2 = 0xFE, 0xFD
SIGNED = 0x01  # MAVLink 2 incompat flag: a 13-byte signature follows the checksum


@dataclass(frozen=True)
class Impairment:
    """What happens to each frame (probabilities in [0, 1], times in vehicle seconds).

    loss : dropped
    latency_s : one-way delay
    jitter_s : extra delay, uniform in [0, jitter_s] (frames overtake each other)
    duplicate : delivered twice
    reorder : held back by an extra ``latency_s + jitter_s`` (delivered after later frames)
    seed : random stream of the whole proxy
    """

    loss: float = 0.0
    latency_s: float = 0.0
    jitter_s: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder"):
            checks.probability(f"link_{name}", getattr(self, name))
        for name in ("latency", "jitter"):
            checks.in_range(f"link_{name}", getattr(self, f"{name}_s"), 0.0, 10.0, "s")

    @property
    def active(self) -> bool:
        return any((self.loss, self.latency_s, self.jitter_s, self.duplicate, self.reorder))


def split_frames(buf: bytearray) -> list[bytes]:
    """Remove and return the complete MAVLink frames at the start of ``buf``.

    Bytes before a start marker come out as one chunk of their own (they are not MAVLink; the
    receiver's parser will skip them). An incomplete frame stays in ``buf``.
    """
    out: list[bytes] = []
    while buf:
        if buf[0] not in (MAGIC_V1, MAGIC_V2):
            k = 1
            while k < len(buf) and buf[k] not in (MAGIC_V1, MAGIC_V2):
                k += 1
            out.append(bytes(buf[:k]))
            del buf[:k]
            continue
        if len(buf) < 3:
            break
        if buf[0] == MAGIC_V2:
            size = 12 + buf[1] + (13 if buf[2] & SIGNED else 0)
        else:
            size = 8 + buf[1]
        if len(buf) < size:
            break
        out.append(bytes(buf[:size]))
        del buf[:size]
    return out


class LinkProxy:
    """Proxies ``listen_ports[i] -> upstream_ports[i]`` on 127.0.0.1 in a background thread."""

    def __init__(self, listen_ports: list[int], upstream_ports: list[int], impair: Impairment,
                 speedup: float = 1.0) -> None:
        if len(listen_ports) != len(upstream_ports):
            raise UserError("netem: one upstream port per listening port")
        self.impair = impair
        self.scale = 1.0 / max(float(speedup), 1e-6)
        self.rng = random.Random(impair.seed)
        self.sel = selectors.DefaultSelector()
        self.queue: list[tuple[float, int, socket.socket, bytes]] = []
        self.seq = 0
        self.buffers: dict[socket.socket, bytearray] = {}
        self.peer: dict[socket.socket, socket.socket] = {}
        self.stats = {"frames": 0, "dropped": 0, "duplicated": 0, "reordered": 0}
        self.listeners = []
        for lp, up in zip(listen_ports, upstream_ports, strict=True):
            s = socket.socket()
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(("127.0.0.1", lp))
            except OSError as exc:
                raise UserError(f"netem: cannot listen on 127.0.0.1:{lp} ({exc})") from None
            s.listen(4)
            s.setblocking(False)
            self.sel.register(s, selectors.EVENT_READ, ("accept", up))
            self.listeners.append(s)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="netem", daemon=True)

    def start(self) -> LinkProxy:
        self.thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self.thread.join(timeout=5)
        for s in [*self.listeners, *self.peer]:
            try:
                s.close()
            except OSError:
                pass

    # -- loop --------------------------------------------------------------------------------

    def _schedule(self, dst: socket.socket, frame: bytes, now: float) -> None:
        imp, rng = self.impair, self.rng
        self.stats["frames"] += 1
        if rng.random() < imp.loss:
            self.stats["dropped"] += 1
            return
        copies = 2 if rng.random() < imp.duplicate else 1
        self.stats["duplicated"] += copies - 1
        for _ in range(copies):
            delay = imp.latency_s + rng.uniform(0.0, imp.jitter_s)
            if rng.random() < imp.reorder:
                delay += imp.latency_s + imp.jitter_s + 0.05
                self.stats["reordered"] += 1
            self.seq += 1
            heapq.heappush(self.queue, (now + delay * self.scale, self.seq, dst, frame))

    def _drop_pair(self, sock: socket.socket) -> None:
        other = self.peer.pop(sock, None)
        for s in (sock, other):
            if s is None:
                continue
            self.peer.pop(s, None)
            self.buffers.pop(s, None)
            try:
                self.sel.unregister(s)
            except (KeyError, ValueError):
                pass
            s.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            wait = 0.05 if not self.queue else max(0.0, min(0.05, self.queue[0][0] - now))
            for key, _ in self.sel.select(wait):
                kind, arg = key.data
                if kind == "accept":
                    self._accept(key.fileobj, arg)
                    continue
                sock = key.fileobj
                try:
                    data = sock.recv(65536)
                except OSError:
                    data = b""
                if not data:
                    self._drop_pair(sock)
                    continue
                buf = self.buffers.setdefault(sock, bytearray())
                buf.extend(data)
                dst = self.peer.get(sock)
                for frame in split_frames(buf):
                    if dst is not None:
                        self._schedule(dst, frame, time.monotonic())
            now = time.monotonic()
            while self.queue and self.queue[0][0] <= now:
                _, _, dst, frame = heapq.heappop(self.queue)
                if dst.fileno() < 0:
                    continue
                try:
                    dst.sendall(frame)
                except OSError:
                    self._drop_pair(dst)

    def _accept(self, listener: socket.socket, upstream: int) -> None:
        try:
            client, _ = listener.accept()
        except OSError:
            return
        up = socket.socket()
        try:
            up.connect(("127.0.0.1", upstream))
        except OSError:
            client.close()
            up.close()
            return
        for s in (client, up):
            s.setblocking(True)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.sel.register(s, selectors.EVENT_READ, ("data", None))
        self.peer[client], self.peer[up] = up, client


__all__ = ["Impairment", "LinkProxy", "split_frames"]

"""The companion's links on the wire: the ground-station endpoints it opens, the heartbeats it
sends, the telemetry it reads, and the frames it forwards between vehicles and ground stations.

A mixin of :class:`companion.runtime.CompanionRuntime` (its ``links``, ``gcs_links``,
``router``, ``tlog`` and the per-pass queues ``_latest`` and ``_backlog``). Reading is bounded
so that one pass of the link loop never holds up the heartbeats and guided targets; what a
message means is :mod:`companion.runtime_intake`'s.
"""

from __future__ import annotations

import math
import select
import time

from companion.mavlink.link import COMPANION_SYSID, open_link
from companion.mavlink.router import GCS, VEHICLE, Router

POLL_BUDGET_S = 0.05  # wall time one pass of the link loop spends reading telemetry
MESSAGES_PER_TURN = 16  # messages read from one link before the next link's turn
#: Telemetry that only its newest sample matters for, handled once per vehicle per pass (in
#: this order: the position's identification sample takes the attitude and airspeed of now).
LATEST_ONLY = ("ATTITUDE", "VFR_HUD", "GLOBAL_POSITION_INT")


class WireMixin:
    """Links, heartbeats, bounded reading and GCS routing of the companion's runtime."""

    def _open_gcs(self, gcs, n_links: int) -> None:
        """``gcs``: None, one (host, port) or a list of them (maybe empty). Each is a UDP
        client endpoint (mavlink-router's ``udp`` client): frames go to host:port, replies are
        read on the same (non-blocking) socket. Router endpoints 0..n_links-1 are the
        vehicle links, then the GCS endpoints."""
        addrs = [] if not gcs else [gcs] if isinstance(gcs[0], str) else list(gcs)
        self.gcs_links = [open_link(f"udpout:{h}:{p}", None, 0, self.tlog) for h, p in addrs]
        self.router = Router([VEHICLE] * n_links + [GCS] * len(self.gcs_links))

    def _route(self, e: int, msg) -> None:
        """Send the frame ``msg`` heard on endpoint ``e`` on, raw (sequence and signature as
        received, as a router does), to where the routing table says (companion.mavlink.router)."""
        if not self.gcs_links:
            return  # vehicle links only: nothing is forwarded between them untargeted
        ends = self.links + self.gcs_links
        buf = msg.get_msgbuf()
        for d in self.router.route_msg(e, msg):
            ends[d].forward(buf)

    def _send_heartbeats(self) -> None:
        from pymavlink.dialects.v20 import ardupilotmega as mav

        now = time.monotonic()
        for k, link in enumerate(self.links):
            try:
                link.mav.heartbeat_send(mav.MAV_TYPE_ONBOARD_CONTROLLER,
                                        mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)
            except OSError:  # a link being re-established: its gap keeps growing
                continue
            if not math.isnan(self._heartbeat_wall[k]):
                self.max_heartbeat_gap = max(self.max_heartbeat_gap,
                                             now - self._heartbeat_wall[k])
            self._heartbeat_wall[k] = now
        for g in self.gcs_links:  # the GCS sees the companion (router.Router.gcs_endpoints)
            g.mav.heartbeat_send(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID,
                                 0, 0, mav.MAV_STATE_ACTIVE)

    def _poll(self, timeout: float) -> None:
        """Wait up to ``timeout`` [s] for telemetry, then read the links that have some.

        Only readable links are read: each socket call releases the GIL, and taking it back
        from a computing worker costs up to a switch interval, so needless reads of idle
        links would add up to a visible stall of this loop with many vehicles.

        Reading is round-robin, MESSAGES_PER_TURN per link, for at most POLL_BUDGET_S: a
        backlog (a burst, a busy core) is worked off over several passes while heartbeats
        and guided targets go out between them. Drained to the end in one go, a backlog of
        50 planes at 4x real time held this loop for 2-3.4 s (10+ s of vehicle time)."""
        by_fd: dict[int, list] = {}
        for e, link in enumerate(self.links + self.gcs_links):  # endpoint e (router)
            try:
                fd = link.port.fileno()
            except (AttributeError, OSError, ValueError):  # reconnecting
                fd = -1
            by_fd.setdefault(fd, []).append((e, link))
        fds = [fd for fd in by_fd if fd >= 0]
        wait = 0.0 if self._backlog else timeout
        if fds:
            try:
                ready, _, _ = select.select(fds, [], [], wait)
            except (OSError, ValueError):  # a socket closed under us: read them all
                ready = fds
        else:  # every link down: wait instead of spinning
            time.sleep(wait)
            ready = []
        # links cut off last pass first: what they had parsed ahead is not on their socket
        turn = list(dict.fromkeys([*self._backlog, *(el for fd in (*ready, -1)
                                                      for el in by_fd.get(fd, ()))]))
        self._backlog = []
        deadline = time.monotonic() + POLL_BUDGET_S
        while turn:
            more = []
            for e, link in turn:
                for _ in range(MESSAGES_PER_TURN):
                    if not self._read_one(e, link):
                        break
                else:
                    more.append((e, link))
            turn = more
            if time.monotonic() >= deadline:
                self._backlog = turn
                break
        self._handle_latest()

    def _handle_latest(self) -> None:
        """Handle the newest LATEST_ONLY message of each vehicle read this pass.

        A pass reads several of one vehicle only while the loop works off a backlog; each
        handled on its own (estimator, geodetic conversion, identification) cost the loop
        more than reading them, and 50 planes at 4x then kept it 10-15 s of vehicle time
        behind the telemetry (Midtown-50: targets frozen fleet-wide for up to 16 s, planes
        circling stale carrots into buildings). The estimator takes any gap."""
        if not self._latest:
            return
        latest = sorted(self._latest.items(), key=lambda kv: LATEST_ONLY.index(kv[0][1]))
        self._latest.clear()
        for _, msg in latest:
            self._on_message(msg)

    def _read_one(self, e: int, link) -> bool:
        """Read and handle one message from endpoint ``e``; False when none was waiting."""
        try:
            msg = link.recv_msg()
        except Exception:  # a broken frame or a dropped link must not stop the loop
            msg = None
        if msg is None:
            return False
        if msg.get_type() != "BAD_DATA":
            self._route(e, msg)
        # the GCS side is routed, never flown from: only what it addresses to the
        # companion itself (ENGAGE_COMMAND) is taken, and answered on its endpoint
        if e < len(self.links) or getattr(msg, "target_system", -1) == COMPANION_SYSID:
            msg._skylane_link = link  # where a reply to it goes
            kind = msg.get_type()
            if e < len(self.links) and kind in LATEST_ONLY:
                self._latest[(msg.get_srcSystem(), kind)] = msg  # handled after the pass
            else:
                self._on_message(msg)
        return True

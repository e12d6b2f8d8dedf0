"""MAVLink routing between the companion's endpoints: the pure core, no sockets.

An *endpoint* is an index the runtime gives each of its links: the vehicle links first, then
the ``--gcs`` endpoints. The table is learned from traffic, as ArduPilot's
``libraries/GCS_MAVLink/MAVLink_routing.cpp`` (``MAVLink_routing::learn_route``) and
mavlink-router learn it: (sysid, compid) -> the endpoints it was heard on. Each message is
then sent on, as raw frame bytes, to the endpoints :meth:`Router.route` returns (never the one
it came from):

* a message with a target system goes only where that system was heard
  (``MAVLink_routing::check_and_forward``: for a target that is not this node, any route with
  the target sysid, whatever its compid); target 0 is a broadcast; an unknown target goes
  nowhere (ArduPilot's rule: a GCS talks to a system only once it has heard it);
* a message to the companion itself (target sysid 250) is processed here, never forwarded;
* a message without a target goes to every other endpoint (mavlink-router: a ``udp``
  client endpoint gets every untargeted message, heard from or not);
* HEARTBEAT also skips the endpoints where its sender is known
  (``MAVLink_routing::handle_heartbeat``); RADIO and RADIO_STATUS describe one radio link and
  are never forwarded (``check_and_forward``); the companion's own frames arriving back
  (a loop) are dropped (``check_and_forward``'s first test).

One deliberate difference: untargeted traffic is not forwarded from one vehicle link to
another. The vehicle links are the companion's fleet side, its vehicles' only GCS is the
companion, and mirroring every vehicle's telemetry onto every other link would be N^2 traffic
on the links it flies with (mavlink-router's per-endpoint ``AllowMsgIdOut`` filters are there
for the same reason). Targeted messages between vehicles still follow the table.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from companion.mavlink.link import COMPANION_COMPID, COMPANION_SYSID

VEHICLE, GCS = "vehicle", "gcs"  # endpoint kinds
MSG_HEARTBEAT = 0
MSG_RADIO_STATUS = 109
MSG_RADIO = 166
NOT_FORWARDED = frozenset({MSG_RADIO_STATUS, MSG_RADIO})  # check_and_forward


def targets(msg) -> tuple[int, int]:
    """(target_system, target_component) of a decoded pymavlink message; -1 where the
    message has no such field (``MAVLink_routing::get_targets``)."""
    return int(getattr(msg, "target_system", -1)), int(getattr(msg, "target_component", -1))


@dataclass
class Router:
    """The routing table over endpoints ``0 .. len(kinds)-1`` (``kinds[e]``: VEHICLE or GCS).

    ``routes``: (sysid, compid) -> set of endpoints it was heard on."""

    kinds: list[str]
    own: tuple[int, int] = (COMPANION_SYSID, COMPANION_COMPID)
    routes: dict[tuple[int, int], set[int]] = field(default_factory=dict)

    def learn(self, src: int, sysid: int, compid: int) -> None:
        """Remember that (sysid, compid) speaks on endpoint ``src`` (``learn_route``: never
        sysid 0, never the companion's own identity)."""
        if sysid == 0 or (sysid, compid) == self.own:
            return
        self.routes.setdefault((sysid, compid), set()).add(src)

    def heard(self, sysid: int) -> set[int]:
        """Endpoints on which any component of ``sysid`` was heard."""
        return set().union(*(e for (s, _), e in self.routes.items() if s == sysid))

    def gcs_endpoints(self) -> list[int]:
        """Where the companion's own untargeted frames (its heartbeats) go, besides the
        vehicle links it sends them on itself: every GCS endpoint, so the GCS sees it."""
        return [e for e, k in enumerate(self.kinds) if k == GCS]

    def route(self, src: int, sysid: int, compid: int, msgid: int,
              target_system: int = -1, target_component: int = -1) -> list[int]:
        """Learn the sender, then the endpoints (sorted, each once, never ``src``) a frame
        from (sysid, compid) with message id ``msgid`` and these targets (-1: no such field)
        received on ``src`` goes to."""
        if (sysid, compid) == self.own:
            return []  # our own frame looped back
        self.learn(src, sysid, compid)
        if msgid in NOT_FORWARDED:
            return []
        if target_system == self.own[0]:
            return []  # for the companion: processed locally
        if target_system > 0:
            return sorted(self.heard(target_system) - {src})
        out = [e for e in range(len(self.kinds)) if e != src and
               not (self.kinds[e] == VEHICLE and self.kinds[src] == VEHICLE)]
        if msgid == MSG_HEARTBEAT and target_system < 0:
            known = self.routes.get((sysid, compid), set())
            out = [e for e in out if e not in known]
        return out

    def route_msg(self, src: int, msg) -> list[int]:
        """:meth:`route` for a decoded pymavlink message."""
        return self.route(src, msg.get_srcSystem(), msg.get_srcComponent(), msg.get_msgId(),
                          *targets(msg))


__all__ = ["GCS", "VEHICLE", "Router", "targets"]

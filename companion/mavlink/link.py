"""MAVLink links of the companion: the only socket code on the companion side (pymavlink)."""

from __future__ import annotations

import os

from companion.errors import UserError

#: The companion's own identity on the network (one companion flies many vehicles).
COMPANION_SYSID = 250
COMPANION_COMPID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER


def open_link(url: str):
    """A pymavlink connection (``tcp:H:P``, ``udpin:H:P``, ``udpout:H:P``) speaking MAVLink 2."""
    os.environ.setdefault("MAVLINK20", "1")  # the link layer's choice, made before first use
    from pymavlink import mavutil

    kind = url.split(":", 1)[0]
    if kind not in ("tcp", "udpin", "udpout", "udp"):
        raise UserError(f"--connect: unsupported URL {url!r} (tcp:, udpin:, udpout:)")
    try:
        return mavutil.mavlink_connection(url, source_system=COMPANION_SYSID,
                                          source_component=COMPANION_COMPID, autoreconnect=True)
    except OSError as exc:
        raise UserError(f"--connect: cannot open {url} ({exc})") from None

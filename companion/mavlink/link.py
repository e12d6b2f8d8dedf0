"""MAVLink links of the companion: the only socket code on the companion side (pymavlink)."""

from __future__ import annotations

import os
import time

from companion.errors import FieldError
from companion.mavlink import signing
from companion.mavlink.endpoints import check_endpoint

#: The companion's own identity on the network (one companion flies many vehicles).
COMPANION_SYSID = 250
COMPANION_COMPID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
RECONNECT_S = 2.0  # wall time between reconnection attempts to a lost TCP peer [s]


def open_link(url: str, signing_key: bytes | None = None, link_id: int = 0, tlog=None):
    """A pymavlink connection (``tcp:H:P``, ``udpin:H:P``, ``udpout:H:P``) speaking MAVLink 2.

    With ``signing_key`` (32 bytes) everything sent is signed and incoming frames that are
    unsigned or badly signed are dropped by the parser (a spoofed vehicle is not heard).
    With ``tlog`` (:class:`companion.mavlink.tlog.TlogWriter`) every frame written to the link
    and every frame ``recv_msg`` returns is recorded: the link is the one place all of them
    pass (pymavlink's ``mav.*_send`` ends in one ``write`` per frame), so nothing the companion
    sends or hears is missed. ``conn.forward(buf)`` writes a frame routed on from another link
    without recording it again (it is in the log as received: each frame once, as
    mavlink-router logs).
    """
    conn = _connect(url)
    _pace_reconnects(conn, tlog)
    if tlog is not None:
        _log_received(conn, tlog)
    if signing_key is not None:
        conn.setup_signing(signing_key, sign_outgoing=True, link_id=link_id & 0xFF,
                           initial_timestamp=signing.timestamp())
    return conn


def _connect(url: str):
    """The pymavlink connection itself, as the companion (a bad or unopenable URL is a
    FieldError of ``connect``)."""
    os.environ.setdefault("MAVLINK20", "1")  # the link layer's choice, made before first use
    from pymavlink import mavutil

    try:
        check_endpoint(url)
    except ValueError as exc:
        raise FieldError("connect", f"{exc}") from None
    try:
        return mavutil.mavlink_connection(url, source_system=COMPANION_SYSID,
                                          source_component=COMPANION_COMPID, autoreconnect=True)
    except OSError as exc:
        raise FieldError("connect", f"cannot open {url} ({exc})") from None


def _pace_reconnects(conn, tlog) -> None:
    """Wrap ``conn.write``/``recv`` (and add ``conn.forward``): a lost TCP peer gets one
    reconnect attempt every RECONNECT_S, never pymavlink's blocking retry-and-sleep (one
    silent vehicle must not stall the loop that flies the others); every frame written is
    recorded in ``tlog``, except the ones ``forward`` routes on."""
    conn.retries = 0
    next_try = [0.0]
    raw_write, raw_recv = conn.write, conn.recv

    def write(buf: bytes, log: bool = True) -> None:
        if getattr(conn, "port", True) is None and time.monotonic() < next_try[0]:
            return
        try:
            raw_write(buf)
            if log and tlog is not None:
                tlog.record(buf)
        except OSError:  # the vehicle is gone: its silence marks the link lost
            pass
        if getattr(conn, "port", True) is None:
            next_try[0] = time.monotonic() + RECONNECT_S

    def recv(n=None) -> bytes:
        if getattr(conn, "port", True) is None and time.monotonic() < next_try[0]:
            return b""
        try:
            return raw_recv(n)
        except OSError:
            next_try[0] = time.monotonic() + RECONNECT_S
            return b""

    conn.write, conn.recv = write, recv
    # a frame routed on from another link: already in the tlog as received there
    conn.forward = lambda buf: write(buf, log=False)


def _log_received(conn, tlog) -> None:
    """Record every (good) frame ``conn.recv_msg`` returns in ``tlog``."""
    raw_recv_msg = conn.recv_msg

    def recv_msg():
        msg = raw_recv_msg()
        if msg is not None and msg.get_type() != "BAD_DATA":
            tlog.record(msg.get_msgbuf())
        return msg

    conn.recv_msg = recv_msg

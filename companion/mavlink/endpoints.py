"""MAVLink endpoint URLs as pymavlink spells them (``tcp|udpin|udpout|udp:HOST:PORT``): the one
parser, for mission files, ``--connect``/``--gcs`` and the link layer."""

from __future__ import annotations

from typing import Any

from companion.documents import show

#: pymavlink endpoint kinds a vehicle link may use.
ENDPOINT_KINDS = ("tcp", "udpin", "udpout", "udp")


def parse_endpoint(value: Any) -> tuple[str, str, int]:
    """(kind, host, port) of an endpoint URL; ValueError (a phrase for a field's error)
    when it is not one."""
    if not isinstance(value, str):
        raise ValueError(f"must be a URL like tcp:127.0.0.1:5760 (got {show(value)})")
    kind, _, rest = value.partition(":")
    host, _, port = rest.rpartition(":")
    if kind not in ENDPOINT_KINDS or not host or not port.isdigit() or \
            not 0 < int(port) < 65536:
        raise ValueError(f"must be tcp:HOST:PORT, udpin:HOST:PORT or udpout:HOST:PORT with a "
                         f"port in 1-65535 (got {show(value)})")
    return kind, host, int(port)


def check_endpoint(value: Any) -> str:
    """``value`` if it is an endpoint URL (:func:`parse_endpoint`), else ValueError."""
    parse_endpoint(value)
    return value


def check_gcs(value: Any) -> str:
    """Check a ground-station endpoint ``udp:HOST:PORT``."""
    if parse_endpoint(value)[0] != "udp":
        raise ValueError(f"must be udp:HOST:PORT (got {show(value)})")
    return value

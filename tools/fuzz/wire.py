"""The fuzzer's MAVLink identities: encoders packing frames and a replica of the simulator's
parser (same dialect, robust parsing, signing as the server has it)."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink import signing

GCS_SYSID, GCS_COMPID = 255, 190
C = mav  # MAV_CMD_* and friends


class _Sink:
    def write(self, data: bytes) -> None:
        pass


def now_signing() -> int:
    """MAVLink signing timestamp of now (:func:`companion.mavlink.signing.timestamp`)."""
    return signing.timestamp()


def parser(key: bytes | None = None) -> mav.MAVLink:
    """A parser like the simulator's (robust parsing; signing as the server has it)."""
    from simulator.mavlink.links import SigningParser

    p = SigningParser(_Sink(), srcSystem=0, srcComponent=0)
    p.robust_parsing = True
    if key is not None:
        p.signing.secret_key = key
        p.signing.timestamp = now_signing()
        p.signing.allow_unsigned_callback = \
            lambda _m, msg_id: msg_id == mav.MAVLINK_MSG_ID_RADIO_STATUS
    return p


class Encoder:
    """One client identity packing frames (optionally signed with ``key``)."""

    def __init__(self, key: bytes | None = None, link_id: int = 0,
                 src: tuple[int, int] = (GCS_SYSID, GCS_COMPID)) -> None:
        self.mav = mav.MAVLink(_Sink(), srcSystem=src[0], srcComponent=src[1])
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = link_id
            self.mav.signing.timestamp = now_signing()

    def pack(self, msg, v1: bool = False, src: tuple[int, int] | None = None) -> bytes:
        if src is None:
            return bytes(msg.pack(self.mav, force_mavlink1=v1))
        keep = self.mav.srcSystem, self.mav.srcComponent
        self.mav.srcSystem, self.mav.srcComponent = src
        try:
            return bytes(msg.pack(self.mav, force_mavlink1=v1))
        finally:
            self.mav.srcSystem, self.mav.srcComponent = keep

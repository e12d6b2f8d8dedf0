"""The degraded-link proxy: MAVLink framing on bytes, and impairment of real TCP traffic."""

from __future__ import annotations

import os
import socket
import time

os.environ.setdefault("MAVLINK20", "1")
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav

from simulator.netem import Impairment, LinkProxy, split_frames
from simulator.sitl import free_base_port


def _frames(n: int, signed: bool = False) -> list[bytes]:
    m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    if signed:
        m.signing.secret_key = bytes(range(32))
        m.signing.sign_outgoing = True
        m.signing.link_id = 0
        m.signing.timestamp = 1
    out = []
    for k in range(n):
        msg = mav.MAVLink_heartbeat_message(2, 3, 4, k, 5, 3) if k % 2 else \
            mav.MAVLink_statustext_message(6, f"text {k}".encode())
        out.append(msg.pack(m))
    return out


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 12), st.booleans(), st.lists(st.integers(1, 40), min_size=1,
                                                     max_size=30))
def test_split_frames_recovers_every_frame_whatever_the_chunking(n, signed, cuts):
    frames = _frames(n, signed)
    stream = b"\x00\x01junk" + b"".join(frames)
    buf, got, pos, k = bytearray(), [], 0, 0
    while pos < len(stream):
        step = cuts[k % len(cuts)]
        buf.extend(stream[pos:pos + step])
        pos += step
        k += 1
        got.extend(split_frames(buf))
    assert not buf and b"".join(got) == stream
    assert got[-n:] == frames  # each frame comes out whole, the junk before them apart


def test_impairment_rejects_bad_values():
    import pytest

    from companion.errors import UserError
    with pytest.raises(UserError, match="link_loss"):
        Impairment(loss=1.5)
    with pytest.raises(UserError, match="link_latency"):
        Impairment(latency_s=-1)


def _pipe(impair: Impairment, frames: list[bytes], speedup: float = 1.0):
    base = free_base_port(2, start=31000)
    server = socket.socket()
    server.bind(("127.0.0.1", base))
    server.listen(1)
    proxy = LinkProxy([base + 10], [base], impair, speedup).start()
    try:
        client = socket.create_connection(("127.0.0.1", base + 10))
        upstream, _ = server.accept()
        t0 = time.monotonic()
        for f in frames:
            client.sendall(f)
        upstream.settimeout(1.5)
        data = b""
        try:
            while True:
                chunk = upstream.recv(65536)
                if not chunk:
                    break
                data += chunk
        except TimeoutError:
            pass
        return data, time.monotonic() - t0, proxy.stats
    finally:
        proxy.close()
        server.close()


def test_proxy_loses_about_the_asked_share_of_frames():
    frames = _frames(400)
    data, _, stats = _pipe(Impairment(loss=0.3, seed=1), frames)
    parser = mav.MAVLink(None)
    got = [m for m in parser.parse_buffer(data) or []]
    assert stats["frames"] == 400 and 90 <= stats["dropped"] <= 150
    assert len(got) == 400 - stats["dropped"]  # whole frames only: none is corrupted


def test_proxy_duplicates_and_delays_in_vehicle_time():
    frames = _frames(50)
    data, _, stats = _pipe(Impairment(duplicate=0.5, seed=2), frames)
    assert len(mav.MAVLink(None).parse_buffer(data) or []) == 50 + stats["duplicated"] > 50
    base = free_base_port(2, start=32000)
    server = socket.socket()
    server.bind(("127.0.0.1", base))
    server.listen(1)
    proxy = LinkProxy([base + 10], [base], Impairment(latency_s=0.8), speedup=4.0).start()
    try:
        client = socket.create_connection(("127.0.0.1", base + 10))
        upstream, _ = server.accept()
        t0 = time.monotonic()
        client.sendall(frames[0])
        upstream.settimeout(3)
        assert upstream.recv(1024) == frames[0]
        assert 0.17 <= time.monotonic() - t0 < 0.6  # 0.8 vehicle s at 4x = 0.2 wall s
    finally:
        proxy.close()
        server.close()

"""MAVLink 2 message signing: the key file and the signing clock, for every endpoint of the
companion, the simulator and the tools (libraries/GCS_MAVLink/GCS_Signing.cpp)."""

from __future__ import annotations

import hashlib
import os
import time
from pathlib import Path

from companion.errors import UserError

#: The signing clock's epoch: 2015-01-01 00:00 UTC [Unix s]; it counts 10 us units from it.
EPOCH_S = 1420070400


def timestamp(now: float | None = None) -> int:
    """The signing timestamp of ``now`` (Unix time [s], default the wall clock): 10 us units
    since :data:`EPOCH_S`."""
    return int(((time.time() if now is None else now) - EPOCH_S) * 1e5)


def read_signing_key(path: str | os.PathLike) -> bytes:
    """32-byte key from a file: raw 32 bytes, 64 hex digits, or a passphrase (SHA-256 of it,
    MAVProxy's ``signing setup`` convention)."""
    p = Path(path)
    if p.is_dir():
        raise UserError(f"{p}: is a directory, not a signing key file")
    if not p.is_file():
        raise UserError(f"{p}: no such file")
    data = p.read_bytes()
    if len(data) == 32:
        return data
    text = data.decode("utf-8", "replace").strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    if not text:
        raise UserError(f"{p}: empty signing key file")
    return hashlib.sha256(text.encode()).digest()

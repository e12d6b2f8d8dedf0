"""The run's summary: counters, the details of the first failures, and the verdict."""

from __future__ import annotations

import traceback
from pathlib import Path


def _note(where: list, cat: str, unit: bytes, detail) -> None:
    if len(where) >= 20:
        return
    if isinstance(detail, BaseException):
        tb = traceback.extract_tb(detail.__traceback__)[-1]
        detail = f"{detail!r} at {Path(tb.filename).name}:{tb.lineno}"
    where.append({"category": cat, "unit": unit[:400].hex(), "detail": detail})


def _summary(mode: str, seed: int, key) -> dict:
    return {"mode": mode, "seed": seed, "signing": key is not None, "frames": 0,
            "categories": {}, "crashes": 0, "crash_details": [], "hangs": 0, "hang_details": [],
            "state_changes": 0, "state_change_details": [], "unexpected_replies": 0,
            "unexpected_reply_details": [], "sanity_failures": 0, "sanity_details": []}


def _ok(s: dict) -> bool:
    return not (s["crashes"] or s["hangs"] or s["state_changes"] or s["unexpected_replies"]
                or s["sanity_failures"]) and s.get("after_fuzz_ok", True)

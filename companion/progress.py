"""Live progress of a flight on the terminal (rich), as plain lines, or as JSON lines for a
parent process — always on stderr, so ``--json`` keeps stdout machine-readable.

A flight reports two things: a *stage* (a line of what it is preparing: terrain, routes,
kernels, ``ready``) and a *snapshot* (a dict: phase counts, activations, resolution failures,
vehicle and wall time). :func:`open_progress` picks the renderer:

* ``auto``: a live rich panel when stderr is a terminal, else ``plain``;
* ``plain``: stages as lines, snapshots as one line each at most every ``PLAIN_EVERY_S``;
* ``jsonl``: every stage and snapshot as one JSON line (``skylane sitl`` reads these from its
  companion and renders them itself);
* ``none``: nothing (``--quiet``).
"""

from __future__ import annotations

import json
import sys
import time
from typing import TextIO

#: Phases a vehicle goes through, in the order the panel shows them.
PHASES = ("preparing", "waiting", "climbing", "en route", "arrived", "landed", "lost", "released",
          "not launched")
PLAIN_EVERY_S = 10.0
KINDS = ("auto", "plain", "jsonl", "none")


def snapshot_line(s: dict) -> str:
    """One line of a snapshot: phase counts, avoidance counters, clocks."""
    phases = ", ".join(f"{s['phases'][p]} {p}" for p in PHASES if s["phases"].get(p))
    return (f"[{s['wall_s']:7.1f} s wall | {s['vehicle_time_s']:7.1f} s vehicle] {phases}; "
            f"{s['activations']} activations, {s['resolution_failures']} resolution failures"
            + (f", {s['deadline_misses']} deadline misses" if s.get("deadline_misses") else ""))


class NoProgress:
    """Renders nothing (``--quiet``)."""

    def stage(self, text: str) -> None:
        """A preparation step (one line of text)."""

    def update(self, snapshot: dict) -> None:
        """The flight's state now (see :func:`snapshot_line` for the keys)."""

    def close(self) -> None:
        """End of the flight: leave the terminal clean."""


class PlainProgress(NoProgress):
    """Stages as lines; a snapshot line when the phase counts change, at most every
    ``PLAIN_EVERY_S`` wall seconds (logs and CI output stay short)."""

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream
        self._printed = -float("inf")
        self._phases: dict | None = None
        self._last: dict | None = None

    def stage(self, text: str) -> None:
        print(f"skylane: {text}", file=self.stream, flush=True)

    def update(self, snapshot: dict) -> None:
        self._last = snapshot
        now = time.monotonic()
        if snapshot["phases"] != self._phases and now - self._printed >= PLAIN_EVERY_S:
            self._phases, self._printed = dict(snapshot["phases"]), now
            print(snapshot_line(snapshot), file=self.stream, flush=True)

    def close(self) -> None:
        if self._last is not None and self._last["phases"] != self._phases:
            print(snapshot_line(self._last), file=self.stream, flush=True)


class JsonLinesProgress(NoProgress):
    """Each stage and snapshot as a JSON line (``{"stage": ...}`` / ``{"progress": ...}``)."""

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream

    def stage(self, text: str) -> None:
        print(json.dumps({"stage": text}), file=self.stream, flush=True)

    def update(self, snapshot: dict) -> None:
        print(json.dumps({"progress": snapshot}), file=self.stream, flush=True)


class LiveProgress(NoProgress):
    """A rich live panel on a terminal: stages above, the phase counts refreshed in place."""

    def __init__(self, stream: TextIO) -> None:
        from rich.console import Console
        from rich.live import Live

        self.console = Console(file=stream)
        self.live = Live(console=self.console, refresh_per_second=4, transient=False)
        self.live.start()

    def stage(self, text: str) -> None:
        self.console.print(f"[bold]skylane[/bold]: {text}")

    def update(self, snapshot: dict) -> None:
        from rich.text import Text

        phases = "  ".join(f"{p} [bold]{snapshot['phases'].get(p, 0)}[/bold]" for p in PHASES)
        misses = snapshot.get("deadline_misses", 0)
        self.live.update(Text.from_markup(
            f"{phases}\n{snapshot['activations']} activations, "
            f"{snapshot['resolution_failures']} resolution failures, {misses} deadline misses"
            f"  |  vehicle {snapshot['vehicle_time_s']:.1f} s, wall {snapshot['wall_s']:.1f} s"))

    def close(self) -> None:
        self.live.stop()


def open_progress(kind: str = "auto", stream: TextIO | None = None) -> NoProgress:
    """The renderer ``kind`` (one of :data:`KINDS`) writing to ``stream`` (stderr)."""
    stream = sys.stderr if stream is None else stream
    if kind == "auto":
        kind = "live" if stream.isatty() else "plain"
    return {"live": LiveProgress, "plain": PlainProgress, "jsonl": JsonLinesProgress,
            "none": lambda s: NoProgress()}[kind](stream)


def relay(line: str, progress: NoProgress) -> bool:
    """Render one line a child wrote with :class:`JsonLinesProgress`; False if it is not one
    (the caller keeps it as the child's own output)."""
    if not line.startswith("{"):
        return False
    try:
        msg = json.loads(line)
    except ValueError:
        return False
    if not isinstance(msg, dict):
        return False
    if isinstance(msg.get("stage"), str):
        progress.stage(msg["stage"])
        return True
    if isinstance(msg.get("progress"), dict) and isinstance(msg["progress"].get("phases"),
                                                           dict):
        try:
            progress.update(msg["progress"])
        except (KeyError, TypeError, ValueError):
            return False
        return True
    return False


__all__ = ["KINDS", "PHASES", "open_progress", "relay", "snapshot_line"]

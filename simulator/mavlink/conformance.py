"""The conformance log: every command or message from a MAVLink peer that the real firmware
would refuse or silently ignore, as the simulated autopilot decided it.

An entry is a plain dict (one JSON line in ``conformance.jsonl`` next to the tlogs)::

    {"t": vehicle time [s], "sysid": the vehicle, "frame": "plane" | "quadplane" | "copter",
     "src_sysid": sender, "src_compid": sender's component, "message": MAVLink message name,
     "command": MAV_CMD id or None, "command_name": "DO_REPOSITION" or None,
     "outcome": "refused:<MAV_RESULT / MAV_MISSION_RESULT name>" | "ignored:<why>"}

Refusals are found in the replies themselves (:func:`refusals`: a COMMAND_ACK whose result is
neither ACCEPTED nor IN_PROGRESS, a MISSION_ACK other than ACCEPTED), so every one is caught at
the single place the autopilot answers; the ignores are logged where each frame decides to drop
a message (:meth:`simulator.mavlink.autopilot.Autopilot.ignored`), next to the ArduPilot source
it follows. Internal calls (failsafes, timers) never pass through ``Autopilot.handle`` and are
never logged. Pure functions; the server writes the lines.
"""

from __future__ import annotations

from collections import Counter

from pymavlink.dialects.v20 import ardupilotmega as mav

#: COMMAND_ACK results that are not a refusal (``MAV_RESULT``).
OK_RESULTS = (mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_IN_PROGRESS)
RESULT_NAMES = {k: v.name.removeprefix("MAV_RESULT_")
                for k, v in mav.enums["MAV_RESULT"].items()}
MISSION_NAMES = {k: v.name.removeprefix("MAV_")
                 for k, v in mav.enums["MAV_MISSION_RESULT"].items()}
COMMAND_NAMES = {k: v.name.removeprefix("MAV_CMD_") for k, v in mav.enums["MAV_CMD"].items()}


def entry(msg, *, t: float, sysid: int, frame: str, outcome: str,
          command: int | None = None) -> dict:
    """One log entry for ``msg`` (a decoded pymavlink message from a peer) at vehicle time
    ``t`` [s]; ``command`` defaults to the message's own (COMMAND_LONG / COMMAND_INT)."""
    if command is None:
        command = getattr(msg, "command", None)
    return {"t": round(float(t), 3), "sysid": int(sysid), "frame": frame,
            "src_sysid": int(msg.get_srcSystem()), "src_compid": int(msg.get_srcComponent()),
            "message": msg.get_type(), "command": command,
            "command_name": None if command is None else
            COMMAND_NAMES.get(command, str(command)),
            "outcome": outcome}


def refusals(msg, replies, *, t: float, sysid: int, frame: str) -> list[dict]:
    """Entries for the refusals among ``replies`` to ``msg``: COMMAND_ACK results other than
    ACCEPTED / IN_PROGRESS (``GCS_MAVLINK::handle_command_long`` / ``handle_command_int``
    answer every command with one), MISSION_ACK results other than ACCEPTED
    (``MissionItemProtocol``)."""
    out = []
    for r in replies:
        kind = r.get_type() if hasattr(r, "get_type") else None
        if kind == "COMMAND_ACK" and r.result not in OK_RESULTS:
            # a SET_MODE message is acknowledged as "command" 11, its message id
            command = r.command if msg.get_type() in ("COMMAND_LONG", "COMMAND_INT") else None
            out.append(entry(msg, t=t, sysid=sysid, frame=frame, command=command,
                             outcome=f"refused:{RESULT_NAMES.get(r.result, r.result)}"))
        elif kind == "MISSION_ACK" and r.type != mav.MAV_MISSION_ACCEPTED:
            out.append(entry(msg, t=t, sysid=sysid, frame=frame,
                             outcome=f"refused:{MISSION_NAMES.get(r.type, r.type)}"))
    return out


def kind(e: dict) -> str:
    """``"refused:DENIED DO_REPOSITION"`` / ``"ignored:not in GUIDED SET_POSITION_TARGET_..."``:
    the outcome and what it was about (the command, else the message)."""
    return f"{e['outcome']} {e['command_name'] or e['message']}"


def summarise(entries: list[dict]) -> dict:
    """``{"entries": N, "by_frame": {frame: n}, "by_kind": {kind: n}}`` (sorted keys)."""
    frames = Counter(e["frame"] for e in entries)
    kinds = Counter(kind(e) for e in entries)
    return {"entries": len(entries), "by_frame": dict(sorted(frames.items())),
            "by_kind": dict(sorted(kinds.items()))}


def merge(summaries: list[dict]) -> dict:
    """One :func:`summarise` result from several (the simulator's worker processes)."""
    frames: Counter = Counter()
    kinds: Counter = Counter()
    for s in summaries:
        frames.update(s["by_frame"])
        kinds.update(s["by_kind"])
    return {"entries": sum(s["entries"] for s in summaries),
            "by_frame": dict(sorted(frames.items())), "by_kind": dict(sorted(kinds.items()))}

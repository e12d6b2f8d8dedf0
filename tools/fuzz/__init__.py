"""Seeded MAVLink fuzzer for the simulator's vehicle endpoints (issue 10, hardening).

A plain mutator (one ``random.Random(seed)``, no fuzzing framework). Phase A throws input that
must change nothing, phase B hostile but valid input that may change a vehicle but must not
break it; the categories (``--frames`` counts frames, a flood burst counts each of its frames):

phase A, invalid
  random        random bytes, often starting with a MAVLink 1 or 2 magic byte
  junk          well-formed MAVLink 2 headers of handled message ids, random payload and CRC
  truncated     valid frames cut short
  bitflip       valid frames with 1 to 4 flipped bits
  bad_crc       valid frames with a corrupted checksum
  header        valid frames with a corrupted length, incompat_flags, message id or source
  wrong_target  valid frames for another system, or for another component of this one
  nonfinite     valid frames whose float fields are NaN or +-inf, for every command the
                autopilot handles, the setpoints, PARAM_SET and mission items
  unsigned, badsig, replay, stale   (signing on) valid frames unsigned, signed with another
                key, re-sent byte for byte, or signed with a timestamp more than a minute old
phase B, hostile
  extreme       every message type the autopilot handles, each field plausible or (one in
                three) an extreme value: NaN, +-inf, +-FLT_MAX, denormals, integer limits
  mavlink1      plausible frames as MAVLink 1
  flood         bursts of 20 to 200 cheap valid requests (heartbeats, parameter and mission
                reads, TIMESYNC, REQUEST_MESSAGE, unknown commands)
  churn         (TCP) disconnect in the middle of a frame and reconnect

Each phase A unit is first fed to a replica of the simulator's parser (same pymavlink
dialect, same ``codec.parse_frames``): a mutation that would still decode (a CRC collision,
about 1 in 65536) is drawn again, and the stream is padded to a frame boundary before every
valid frame, so a changed vehicle after phase A is always a bug.

Two runners:

* endpoints (default): starts ``python -m companion.cli simulator`` and fuzzes every vehicle's
  TCP endpoint (base_port + 10 i) and its UDP out link to a GCS. A prober process, a GCS on
  connections of its own, keeps asking every vehicle PARAM_REQUEST_READ, changes its mode and
  back, and times the heartbeats, during both phases; between the phases every vehicle's
  MAVLink-visible state (HEARTBEAT mode/armed/status, all parameters, the mission, position,
  landed state, mission current) is compared with the state before. A crash is the simulator
  exiting or resetting a connection; a hang is a probe, heartbeat or send stalled for longer
  than ``--hang-timeout``.
* in-process (``--in-process``): a :class:`SimulatorServer` without its loop, fed through
  socket pairs (the real ``_read`` path), with flying vehicles (GUIDED towards a target, AUTO on
  a mission) and one on the ground. Every phase A unit is checked against a fingerprint of
  the vehicle's full state (mode, arming, route arrays, references, parameters, mission, upload,
  guided target, stream rates) and must produce no reply (but nonfinite commands, refused
  with a COMMAND_ACK); after phase B units the state must stay finite, parameters within their
  bounds, the stream schedule bounded, and every telemetry message and mission item must
  still encode.

Modules: :mod:`.wire` (encoders and the parser replica), :mod:`.messages` (plausible, extreme
and non-finite field values), :mod:`.stream` (the categories and one connection's units),
:mod:`.in_process` and :mod:`.endpoints` (the two runners, with :mod:`.sockets` and
:mod:`.gcs`: the fuzzer's sockets and the ground station that probes and inspects),
:mod:`.report` (the summary) and :mod:`.cli` (``tools/fuzz_mavlink.py``).
"""

import os

os.environ.setdefault("MAVLINK20", "1")  # before any module of the package loads pymavlink

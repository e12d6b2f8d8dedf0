"""The companion's bookkeeping of one vehicle: its phase and what it last heard and sent.

Per-vehicle objects live only here, at the MAVLink edge; the autonomy sees the fleet as
arrays (:class:`companion.control.ControlInput`).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from companion.arrival import Exit, WayOut
from companion.mavlink.frames import Frame


class Phase(enum.StrEnum):
    """Where a vehicle is in its mission, as the companion flies it."""

    CONNECTING = "connecting"  # no heartbeat yet
    READY = "ready"  # heard; waiting for its departure time or a clear column
    CLIMBING = "climbing"  # taking off; the route takes over at the hand-over height
    ENROUTE = "enroute"  # flying its route under the autonomy
    ARRIVED = "arrived"  # at its goal: landing or holding (out of the autonomy's airspace)
    FAILED = "failed"  # disarmed in flight: crashed, or landed by someone else
    RELEASED = "released"  # taken over by a pilot, a GCS or a failsafe: traffic to avoid
    REFUSED = "not launched"  # kept on the ground: not the aircraft or heading it was planned for

    @property
    def flying_mission(self) -> bool:
        """Commanded by the companion in the air (take-off or route)."""
        return self in (Phase.CLIMBING, Phase.ENROUTE)


@dataclass
class Craft:
    """Companion-side bookkeeping of one vehicle."""

    sysid: int
    link: object
    phase: Phase = Phase.CONNECTING
    last_heard: float = -math.inf  # wall clock of the last message (link health)
    lost: bool = False
    target: np.ndarray | None = None
    sent_at: float = -math.inf
    speed_sent: float = 0.0
    home_alt: float = 0.0  # [m AMSL]
    rel_alt: float = 0.0  # height above home [m]
    latlon: tuple[float, float] | None = None  # where it is [deg]
    params: dict = field(default_factory=dict)
    mode: int = -1  # custom_mode of the last heartbeat
    mode_asked: float = -math.inf  # vehicle time of the last mode request
    params_asked: float = -math.inf  # wall clock of the parameter requests
    armed_seen: bool = False  # armed since take-off was commanded
    armed: bool = False  # as the last heartbeat says
    clock: float = -math.inf  # latest accepted time_boot_ms of its position reports [s]
    rejected: int = 0  # implausible messages ignored
    params_again: float = -math.inf  # wall clock of the last repeated parameter request
    frame: Frame | None = None  # the firmware it runs (HEARTBEAT type, Q_ENABLE)
    hb_type: int = -1  # HEARTBEAT.type
    vertical: bool = False  # its departure is a vertical climb over its start
    sent: dict = field(default_factory=dict)  # departure steps: vehicle time last sent
    acks: dict = field(default_factory=dict)  # MAV_CMD -> MAV_RESULT of its last COMMAND_ACK
    started_at: float = math.inf  # vehicle time take-off was commanded [s]
    exit: WayOut | None = None  # how it leaves the airspace at the goal (re-sent)
    exit_sent: float = -math.inf  # vehicle time it was last sent
    exit_tries: int = 0
    ground_hold: bool = False  # its departure waits for traffic over its column
    spacing_hold: bool = False  # its departure waits for a vehicle climbing near its start
    exit_acked: bool = False
    over_column: bool = False  # a VTOL hovering over its landing column (then it lands)
    approach_t: float = math.nan  # vehicle time its approach to the column was first sent
    approach_given_up: bool = False  # not over its column in time: left hovering
    exit_wall: float = -math.inf  # wall clock the way out was last sent
    carrot_wall: float = -math.inf  # wall clock the last route carrot was sent
    handoff: float = 0.0  # height above home at which the route takes over [m]
    setpoint_wall: float = math.nan  # wall clock of the last guided target while en route
    max_setpoint_gap: float = 0.0  # worst wall gap between its guided targets en route [s]
    yaw: float = math.nan  # heading of its last ATTITUDE [rad, compass]
    telemetry_trimmed: bool = False  # asked to stop the telemetry the companion never reads
    in_flight_mode: bool = False  # seen in a mode the companion flies it in, since take-off

    @property
    def traffic(self) -> bool:
        """In the air but not steered by the autonomy, which must keep clear of it: released
        (someone else flies it), still climbing to its route, or landing on its goal
        (:attr:`landing_vtol`). (Vehicles holding at their goal are left out, as the paper
        takes arrived vehicles out of the airspace and their circles are flown above the
        band: every holding and landing vehicle as traffic, Midtown-50 as QuadPlanes went
        from 29 to 271 activations, its control steps from 1.3 s to 12.7 s apart at worst,
        and 4 vehicles into buildings.)"""
        return self.phase is Phase.RELEASED or (
            self.phase is Phase.CLIMBING and self.armed and self.rel_alt > 1.0) or (
            self.landing_vtol and self.armed and self.rel_alt > 1.0)

    @property
    def landing_vtol(self) -> bool:
        """Arrived, and landing on its goal: braking for it, hovering over it or coming down.
        Unlike a holding circle (flown above the traffic), that column crosses the band the
        others cruise in, and they keep clear of it as traffic (campaign-100 as QuadPlanes:
        all five losses of separation of a run were with a vehicle over its goal)."""
        return self.phase is Phase.ARRIVED and self.exit is not None and \
            self.exit.kind is Exit.LAND


def plausible_position(msg) -> bool:
    """A GLOBAL_POSITION_INT on the globe, within 10 km of sea level and home, below 300 m/s."""
    return (abs(msg.lat) <= 900_000_000 and abs(msg.lon) <= 1_800_000_000
            and abs(msg.alt) <= 10_000_000 and abs(msg.relative_alt) <= 10_000_000
            and max(abs(msg.vx), abs(msg.vy), abs(msg.vz)) <= 30_000)

"""One simulated ArduPilot vehicle without sockets: messages go in as MAVLink bytes from a
GCS (sysid 255) and come back decoded, the airframe is stepped on simulated time."""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink import codec
from companion.mavlink.frames import Frame
from companion.model import ModelParams
from companion.terrain.mesh import Frame as MeshFrame
from companion.vehicles import FRAME_CLASSES, load_vehicle_classes
from simulator.mavlink.airframe import Airframe
from simulator.mavlink.autopilot import make_autopilot
from simulator.mavlink.params import default_params

DT = 0.05


class Vehicle:
    """A vehicle of ``frame`` at ``home`` (ENU [m]) and a GCS talking to it."""

    def __init__(self, frame: str, home=(0.0, 0.0, 0.0), gcs_sysid: int = 255) -> None:
        cls = load_vehicle_classes()[FRAME_CLASSES[frame]]
        homes = np.array([home], float)
        params = ModelParams.from_classes([cls]).array
        self.air = Airframe(homes, np.zeros(1), params, np.array([3.0]), None)
        self.geo = codec.GeoFrame.from_frame(MeshFrame())
        self.pilot = make_autopilot(0, 1, self.air, self.geo,
                                    default_params(1, cls, 1.3 * cls.v_min, Frame(frame)),
                                    homes[0], Frame(frame))
        self.t = 0.0
        self.gcs = mav.MAVLink(None, srcSystem=gcs_sysid, srcComponent=190)
        self.parser = mav.MAVLink(None)
        self.parser.robust_parsing = True
        self.out: list = []

    def send(self, msg) -> list:
        """Encode ``msg`` as the GCS would, decode it as the vehicle does; the replies."""
        data = msg.pack(self.gcs)
        decoded = self.parser.parse_buffer(data) or []
        replies = []
        for d in decoded:
            replies += [r for r in self.pilot.handle(d, self.t) if not isinstance(r, tuple)]
        return replies

    def command(self, command: int, *params: float, as_int: bool = False, frame: int = 0,
                x: int = 0, y: int = 0, z: float = 0.0) -> int:
        """COMMAND_LONG (or COMMAND_INT); the MAV_RESULT of its one COMMAND_ACK."""
        p = list(params) + [0.0] * (7 - len(params))
        if as_int:
            msg = mav.MAVLink_command_int_message(1, 1, frame, command, 0, 0, *p[:4], x, y, z)
        else:
            msg = mav.MAVLink_command_long_message(1, 1, command, 0, *p)
        acks = [r for r in self.send(msg) if r.get_type() == "COMMAND_ACK"]
        assert len(acks) == 1, acks
        return acks[0].result

    def mode(self, name: str) -> int:
        number = self.pilot.modes[name]
        return self.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                            number)

    def heartbeat(self) -> None:
        self.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID,
                                                0, 0, 0, 3))

    def fly(self, seconds: float, heartbeat: bool = True) -> None:
        for _ in range(round(seconds / DT)):
            ev = self.air.step(DT)
            self.t += DT
            for _ in ev.route_done:
                self.out += self.pilot.route_done(self.t)
            if heartbeat and round(self.t / DT) % 20 == 0:
                self.heartbeat()
            self.out += self.pilot.tick(self.t)

    @property
    def position(self) -> np.ndarray:
        return self.air.state[0, :3].copy()

    def texts(self) -> list[str]:
        return [m.text for m in self.out if m.get_type() == "STATUSTEXT"]

"""How a simulated ArduPlane flies (plain and QuadPlane): its flight state and the manoeuvres
the modes, commands and missions are built from: loiter, VTOL hover, stop and landing, straight
ahead, the GUIDED circle, the take-off climbs and the fixed-wing landing.

:class:`PlaneFlight` is the base of the plane's rule sets (:mod:`.plane_commands`,
:mod:`.plane_mission`, :mod:`.plane`); each manoeuvre only rewrites the vehicle's row of the
:class:`simulator.mavlink.airframe.Airframe`. Sources: ``ArduPlane/mode_takeoff.cpp``,
``ArduPlane/mode_guided.cpp``, ``ArduPlane/quadplane.cpp``, ``libraries/AP_L1_Control``.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion import model
from companion.mavlink.frames import Frame
from simulator.mavlink import uplink
from simulator.mavlink.autopilot import Autopilot

A = mav
#: A loiter radius of at most 1 m means this (``LOITER_RADIUS_DEFAULT``, ArduPlane defines.h).
LOITER_RADIUS_DEFAULT_M = 60.0


def _point_ahead(p: np.ndarray, heading: float, distance: float) -> np.ndarray:
    """(3,) the point ``distance`` [m] from ``p`` along compass ``heading`` [rad], same z."""
    return p + distance * np.array([math.sin(heading), math.cos(heading), 0.0])


class PlaneFlight(Autopilot):
    """ArduPlane's flight state and manoeuvres; a QuadPlane when its frame is
    :attr:`Frame.QUADPLANE` (Q_ENABLE=1)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.takeoff_stage = False  # ModeTakeoff's TAKEOFF flight stage (or an AUTO take-off)
        self.takeoff_alt: float | None = None  # [m ENU] end of the take-off climb
        self.takeoff_centre: np.ndarray | None = None  # loiter point after a TAKEOFF departure
        self.vtol_takeoff = False  # QuadPlane vertical climb (GUIDED NAV_TAKEOFF or AUTO item)
        self.failsafe_pending = False  # long failsafe waiting for the take-off stage to end
        self.new_airspeed: float | None = None  # DO_CHANGE_SPEED override [m/s]
        self.alt_override: float | None = None  # GUIDED_CHANGE_ALTITUDE target [m ENU]
        self.guided_radius: float | None = None  # DO_REPOSITION param3 [m]
        self.guided_reached = False  # the GUIDED loiter has started (MISSION_ITEM_REACHED)
        self.vtol_land_after: bool = False  # QRTL / LOITER_ALT_QLAND: descend when there
        self.auto_item: int | None = None  # the AUTO item being flown (take-off or landing)

    @property
    def quadplane(self) -> bool:
        return self.frame is Frame.QUADPLANE

    def cruise(self) -> float:
        return self.new_airspeed if self.new_airspeed is not None else self.p("AIRSPEED_CRUISE")

    def landed_state(self) -> int:
        if self.flying and self.takeoff_stage:
            return A.MAV_LANDED_STATE_TAKEOFF
        return super().landed_state()

    # -- flying ----------------------------------------------------------------------------------

    def loiter_here(self, centre: np.ndarray | None = None, altitude: float | None = None,
                    radius: float | None = None) -> None:
        """Circle ``centre`` (default: here) at ``radius`` (default WP_LOITER_RAD) in fixed-wing
        flight (``Plane::update_loiter``); a QuadPlane in VTOL flight transitions first."""
        c = self.position if centre is None else np.asarray(centre, float)
        alt = self.position[2] if altitude is None else altitude
        r = abs(self.p("WP_LOITER_RAD")) if radius is None else radius
        self.air.loiter(self.i, c, r, alt, self.cruise())

    def hover(self, xy: np.ndarray, altitude: float) -> None:
        """VTOL flight to ``xy`` (ENU [m]) at Q_WP_SPEED, vertically to ``altitude`` [m] at
        Q_WP_SPEED_UP / Q_WP_SPEED_DN (``QuadPlane`` position controller, Q_ prefixed AC_WPNav)."""
        self.air.hover_at(self.i, xy, altitude, self.p("Q_WP_SPEED_UP") / 100.0,
                          self.p("Q_WP_SPEED_DN") / 100.0, self.p("Q_WP_SPEED") / 100.0)

    def stop_point(self) -> np.ndarray:
        """Where a QuadPlane stops on its rotors from forward flight: v²/(2 Q_TRANS_DECEL)
        ahead (``QuadPlane::stopping_distance``)."""
        p = self.position
        if self.hovering:
            return p
        v = float(self.air.state[self.i, model.V])
        return _point_ahead(p, float(self.air.state[self.i, model.PSI]),
                            v * v / (2.0 * self.p("Q_TRANS_DECEL")))

    def start_vtol_landing(self, centre: np.ndarray | None = None) -> None:
        """QLAND: stop on the rotors (or over ``centre``), then descend vertically to the ground
        at Q_WP_SPEED_DN / Q_LAND_SPEED (``QuadPlane::init_qland``,
        ``vtol_position_controller``)."""
        c = self.stop_point() if centre is None else np.asarray(centre, float)
        self.hover(c, self.home[2] - 1.0)
        self.landing = True

    def fly_heading(self, heading: float, altitude: float, speed: float | None = None) -> None:
        """Fly straight along compass ``heading`` [rad] at ``altitude`` [m ENU] and ``speed``
        [m/s] (default: the cruise speed): a leg from here long enough never to end."""
        p = self.position
        self.air.set_route(self.i, np.stack([p, _point_ahead(p, heading, 5000.0)]), altitude,
                           self.cruise() if speed is None else speed)

    def straight_ahead(self, altitude: float | None = None, speed: float | None = None) -> None:
        """Hold the current heading, and the altitude unless given (stick-free pilot modes)."""
        self.fly_heading(float(self.air.state[self.i, model.PSI]),
                         self.position[2] if altitude is None else altitude, speed)

    def fly_to(self, target: np.ndarray, radius: float | None = None) -> None:
        """GUIDED to ``target``: circle it at ``radius`` (default WP_LOITER_RAD) from the start.

        ``Plane::set_guided_WP`` turns cross-track off, and GUIDED then runs
        ``Plane::update_loiter``, which with cross-track off always calls
        ``AP_L1_Control::update_loiter``: outside the circle the L1 capture heads for it,
        inside it the plane turns out onto it (a target nearer than the loiter radius is
        circled, not reached). MISSION_ITEM_REACHED(0) comes once the circle is reached
        (``reached_loiter_target``: see :meth:`frame_tick`)."""
        target = np.asarray(target, float)
        self.guided_target = uplink.Target(target, loiter_radius=radius)
        self.guided_reached = False
        alt = float(target[2]) if self.alt_override is None else self.alt_override
        r = abs(self.p("WP_LOITER_RAD")) if radius is None else radius
        self.air.loiter(self.i, target, r if r > 1.0 else LOITER_RADIUS_DEFAULT_M, alt,
                        self.cruise())

    def start_takeoff(self) -> None:
        """TAKEOFF mode on the ground (``ModeTakeoff::update``): climb along the heading it has
        on entry to TKOFF_ALT, at most TKOFF_DIST, then loiter round the point TKOFF_DIST
        along that bearing."""
        self.air.launch(self.i)
        psi = float(self.air.state[self.i, model.PSI])
        self.takeoff_alt = self.home[2] + self.p("TKOFF_ALT")
        self.takeoff_centre = _point_ahead(self.position, psi, self.p("TKOFF_DIST"))
        self.takeoff_stage = True
        self.straight_ahead(self.takeoff_alt)

    def start_vtol_takeoff(self, top: float) -> None:
        """Straight up on the rotors to ``top`` [m ENU] (``QuadPlane::do_user_takeoff``)."""
        self.air.launch(self.i)
        self.takeoff_alt = top
        self.hover(self.position, top)
        self.vtol_takeoff = True
        self.takeoff_stage = True

    def fixed_wing_landing(self) -> None:
        """NAV_LAND on a plane: glide down straight ahead at the descent limit to touch-down."""
        self.straight_ahead(self.home[2] - 20.0, self.p("AIRSPEED_MIN"))
        self.landing = True

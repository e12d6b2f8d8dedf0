"""What each ArduPilot frame is on the wire: plain ArduPlane (Q_ENABLE=0), QuadPlane
(Q_ENABLE=1) and ArduCopter. Pure tables and functions shared by the simulator (which must
answer like that firmware) and the companion (which must only ask what it accepts).

Sources (``ArduPilot/ardupilot``; summary in ``shared/reference/ardupilot.md`` §1, §7):
mode numbers ``ArduPlane/mode.h`` / ``ArduCopter/mode.h``; base_mode
``ArduPlane/GCS_MAVLink_Plane.cpp`` ``GCS_MAVLINK_Plane::base_mode`` and
``ArduCopter/GCS_MAVLink_Copter.cpp`` ``GCS_MAVLINK_Copter::base_mode``; capabilities
``GCS_MAVLINK_Plane::capabilities``, ``GCS_MAVLINK_Copter::capabilities``,
``libraries/GCS_MAVLink/GCS_Common.cpp`` ``GCS_MAVLINK::capabilities``; the AVAILABLE_MODES
order ``GCS_MAVLINK_Plane::send_available_mode`` / ``GCS_MAVLINK_Copter::send_available_mode``.
"""

from __future__ import annotations

import enum

from pymavlink.dialects.v20 import common as m2

from companion.mavlink.codec import CopterMode, PlaneMode


class Frame(enum.Enum):
    """The firmware a vehicle runs: how it must be flown."""

    PLANE = "plane"
    QUADPLANE = "quadplane"
    COPTER = "copter"

    @property
    def modes(self) -> type[enum.IntEnum]:
        """Its custom_mode numbering."""
        return CopterMode if self is Frame.COPTER else PlaneMode

    @property
    def mav_type(self) -> int:
        """HEARTBEAT type: FIXED_WING for both plane frames (``QuadPlane::get_mav_type`` with
        Q_MAV_TYPE 0), QUADROTOR for the copter (``GCS_Copter::frame_type``, a quad frame)."""
        return m2.MAV_TYPE_QUADROTOR if self is Frame.COPTER else m2.MAV_TYPE_FIXED_WING

    @property
    def wing(self) -> bool:
        """It cruises on a wing (ArduPlane, QuadPlane included): never slower than
        AIRSPEED_MIN in forward flight, steered by L1 round GUIDED's loiter circle."""
        return self is not Frame.COPTER

    @property
    def vtol(self) -> bool:
        """It can take off, hover and land vertically."""
        return self is not Frame.PLANE


def frame_of(heartbeat_type: int, q_enable: float | None) -> Frame | None:
    """The frame a vehicle reports: HEARTBEAT.type, and Q_ENABLE for a fixed-wing (None while
    unknown: a fixed-wing whose Q_ENABLE has not been read yet). None for other types too."""
    if heartbeat_type in (m2.MAV_TYPE_QUADROTOR, m2.MAV_TYPE_HEXAROTOR, m2.MAV_TYPE_OCTOROTOR,
                          m2.MAV_TYPE_TRICOPTER, m2.MAV_TYPE_COAXIAL, m2.MAV_TYPE_HELICOPTER,
                          m2.MAV_TYPE_DODECAROTOR, m2.MAV_TYPE_DECAROTOR):
        return Frame.COPTER
    if heartbeat_type == m2.MAV_TYPE_FIXED_WING and q_enable is not None:
        return Frame.QUADPLANE if q_enable >= 1 else Frame.PLANE
    return None


#: Plane modes a GCS may select, in ArduPlane's AVAILABLE_MODES order (the build's optional
#: AVOID_ADSB, THERMAL and AUTOLAND left out: the simulator does not fly them), then the Q
#: modes only a QuadPlane lists.
PLANE_MODE_ORDER = (PlaneMode.MANUAL, PlaneMode.CIRCLE, PlaneMode.STABILIZE, PlaneMode.TRAINING,
                    PlaneMode.ACRO, PlaneMode.FBWA, PlaneMode.FBWB, PlaneMode.CRUISE,
                    PlaneMode.AUTOTUNE, PlaneMode.AUTO, PlaneMode.RTL, PlaneMode.LOITER,
                    PlaneMode.GUIDED, PlaneMode.INITIALISING, PlaneMode.TAKEOFF)
Q_MODE_ORDER = (PlaneMode.QSTABILIZE, PlaneMode.QHOVER, PlaneMode.QLOITER, PlaneMode.QLAND,
                PlaneMode.QRTL, PlaneMode.QACRO, PlaneMode.LOITER_ALT_QLAND)
#: Copter's order lists AUTO twice, as AUTO_RTL first (``GCS_MAVLINK_Copter::send_available_mode``);
#: only the modes the simulated copter flies are listed.
COPTER_MODE_ORDER = (CopterMode.AUTO_RTL, CopterMode.AUTO, CopterMode.STABILIZE,
                     CopterMode.ALT_HOLD, CopterMode.GUIDED, CopterMode.LOITER, CopterMode.RTL,
                     CopterMode.CIRCLE, CopterMode.LAND, CopterMode.POSHOLD, CopterMode.BRAKE)


def available_modes(frame: Frame) -> tuple[enum.IntEnum, ...]:
    """The modes AVAILABLE_MODES lists for ``frame``, index 1 first."""
    if frame is Frame.COPTER:
        return COPTER_MODE_ORDER
    return PLANE_MODE_ORDER + (Q_MODE_ORDER if frame is Frame.QUADPLANE else ())


def selectable(frame: Frame, mode: enum.IntEnum) -> bool:
    """A mode a GCS can switch ``frame`` into (Plane: never INITIALISING; the Q modes only on
    a QuadPlane)."""
    return mode in available_modes(frame) and mode != PlaneMode.INITIALISING if \
        frame is not Frame.COPTER else mode in COPTER_MODE_ORDER


_PLANE_MANUAL = {PlaneMode.MANUAL, PlaneMode.TRAINING, PlaneMode.ACRO, PlaneMode.QACRO}
_PLANE_AUTO = {PlaneMode.AUTO, PlaneMode.RTL, PlaneMode.LOITER, PlaneMode.CIRCLE,
               PlaneMode.GUIDED, PlaneMode.TAKEOFF, PlaneMode.THERMAL, PlaneMode.AVOID_ADSB,
               PlaneMode.AUTOLAND, PlaneMode.QRTL, PlaneMode.LOITER_ALT_QLAND}


def base_mode(frame: Frame, mode: int, armed: bool, position_control: bool = False,
              stick_mixing: bool = True) -> int:
    """HEARTBEAT.base_mode as ArduPilot computes it.

    Plane (``GCS_MAVLINK_Plane::base_mode``): MANUAL_INPUT for the manual modes, GUIDED for
    the automatic ones; STABILIZE unless the training axes are manual (every mode but
    TRAINING); MANUAL_INPUT when STICK_MIXING (default on) except in INITIALISING;
    SAFETY_ARMED when armed; CUSTOM always. Armed GUIDED = 217, armed MANUAL or QHOVER = 209,
    disarmed 89 / 81.
    Copter (``GCS_MAVLINK_Copter::base_mode``): STABILIZE + MANUAL_INPUT + CUSTOM always, GUIDED
    while the horizontal position controller runs (``position_control``), SAFETY_ARMED when armed.
    """
    f = m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if frame is Frame.COPTER:
        f |= m2.MAV_MODE_FLAG_STABILIZE_ENABLED | m2.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if position_control:
            f |= m2.MAV_MODE_FLAG_GUIDED_ENABLED
    else:
        if mode in _PLANE_MANUAL:
            f |= m2.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        elif mode in _PLANE_AUTO:
            f |= m2.MAV_MODE_FLAG_GUIDED_ENABLED
        # "not training_manual_pitch or not training_manual_roll": only TRAINING flies without
        # stabilisation, so every mode sets it (MANUAL included)
        if mode != PlaneMode.TRAINING:
            f |= m2.MAV_MODE_FLAG_STABILIZE_ENABLED
        if stick_mixing and mode != PlaneMode.INITIALISING:
            f |= m2.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    if armed:
        f |= m2.MAV_MODE_FLAG_SAFETY_ARMED
    return f


_COMMON_CAPABILITIES = (m2.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
                        | m2.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                        | m2.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                        | m2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                        | m2.MAV_PROTOCOL_CAPABILITY_FTP
                        | m2.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                        | m2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
                        | m2.MAV_PROTOCOL_CAPABILITY_TERRAIN
                        | m2.MAV_PROTOCOL_CAPABILITY_COMPASS_CALIBRATION
                        | m2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                        | m2.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
                        | m2.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY)


def capabilities(frame: Frame) -> int:
    """AUTOPILOT_VERSION.capabilities: Plane 62319, Copter 64495 (the copter adds
    SET_POSITION_TARGET_LOCAL_NED and FLIGHT_TERMINATION). No PARAM_ENCODE_C_CAST."""
    if frame is Frame.COPTER:
        return (_COMMON_CAPABILITIES | m2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | m2.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION)
    return _COMMON_CAPABILITIES


#: Mode names where ArduPilot's ``Mode::name()`` differs from the enum name
#: (``ArduPlane/mode.h``, ``ArduCopter/mode.h``; Copter's AUTO_RTL is AUTO's "AUTO RTL").
_NAMES = {(False, PlaneMode.FBWA): "FLY_BY_WIRE_A", (False, PlaneMode.FBWB): "FLY_BY_WIRE_B",
          (False, PlaneMode.LOITER_ALT_QLAND): "Loiter to QLAND",
          (True, CopterMode.AUTO_RTL): "AUTO RTL"}


def mode_name(frame: Frame, mode: enum.IntEnum) -> str:
    """The name ArduPilot gives ``mode`` of ``frame`` (AVAILABLE_MODES.mode_name)."""
    return _NAMES.get((frame is Frame.COPTER, mode), mode.name)

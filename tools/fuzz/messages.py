"""Field values of the messages the autopilot handles: plausible ones (for the vehicle, or for
another target), extreme ones (NaN, +-inf, +-FLT_MAX, denormals, integer limits) and
non-finite ones, drawn from one ``random.Random``."""

from __future__ import annotations

import math
import random
import struct

from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink import codec
from companion.mavlink.geo import DEFAULT_LAT, DEFAULT_LON
from simulator.mavlink import downlink

from .wire import C

FLT_MAX = 3.4028234663852886e38
NAN, INF = math.nan, math.inf
FLOAT_EXTREMES = (NAN, INF, -INF, FLT_MAX, -FLT_MAX, 1.1754943508222875e-38, 1.4e-45, -0.0,
                  0.0, 1.0, -1.0, 0.5, 1e9, -1e9, 2147483648.0, 1e20, -1e20, 65535.0)
INT_RANGES = {"uint8_t": (0, 255), "int8_t": (-128, 127), "uint16_t": (0, 65535),
              "int16_t": (-32768, 32767), "uint32_t": (0, 2**32 - 1),
              "int32_t": (-(2**31), 2**31 - 1), "uint64_t": (0, 2**64 - 1),
              "int64_t": (-(2**63), 2**63 - 1)}
MODES = [int(m) for m in codec.PlaneMode]
#: Commands the autopilot handles (and two it answers UNSUPPORTED).
COMMANDS = (C.MAV_CMD_COMPONENT_ARM_DISARM, C.MAV_CMD_DO_SET_MODE, C.MAV_CMD_NAV_TAKEOFF,
            C.MAV_CMD_NAV_VTOL_TAKEOFF, C.MAV_CMD_NAV_LAND, C.MAV_CMD_NAV_RETURN_TO_LAUNCH,
            C.MAV_CMD_NAV_LOITER_UNLIM, C.MAV_CMD_MISSION_START, C.MAV_CMD_DO_REPOSITION,
            C.MAV_CMD_DO_CHANGE_SPEED, C.MAV_CMD_GUIDED_CHANGE_ALTITUDE,
            C.MAV_CMD_REQUEST_MESSAGE, C.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
            C.MAV_CMD_GET_HOME_POSITION, C.MAV_CMD_SET_MESSAGE_INTERVAL,
            C.MAV_CMD_REQUEST_PROTOCOL_VERSION, 31999)
#: Commands whose effect depends on float parameters: non-finite ones must be refused.
NONFINITE_COMMANDS = (C.MAV_CMD_COMPONENT_ARM_DISARM, C.MAV_CMD_DO_SET_MODE,
                      C.MAV_CMD_NAV_TAKEOFF, C.MAV_CMD_NAV_VTOL_TAKEOFF, C.MAV_CMD_DO_REPOSITION,
                      C.MAV_CMD_DO_CHANGE_SPEED, C.MAV_CMD_GUIDED_CHANGE_ALTITUDE,
                      C.MAV_CMD_SET_MESSAGE_INTERVAL, C.MAV_CMD_REQUEST_MESSAGE)
PARAM_NAMES = ("SYSID_THISMAV", "SYSID_MYGCS", "AIRSPEED_CRUISE", "AIRSPEED_MIN", "AIRSPEED_MAX",
               "ROLL_LIMIT_DEG", "PTCH_LIM_MAX_DEG", "PTCH_LIM_MIN_DEG", "RLL2SRV_TCONST",
               "PTCH2SRV_TCONST", "TECS_TIME_CONST", "TKOFF_ALT", "RTL_ALTITUDE", "WP_RADIUS",
               "WP_LOITER_RAD", "FS_GCS_ENABL", "FS_GCS_TIMEOUT", "FS_GCS_ACTION",
               "DISARM_DELAY", "ARMING_CHECK", "BATT_CAPACITY", "SR0_POSITION", "Q_ENABLE",
               "FORMAT_VERSION")
FRAMES = (0, 2, 3, 5, 6, 10, 11, 1, 7, 8, 9, 4, 21)
MASKS = (0x0DF8, 0x09F8, 0x0DC7, 0x0DC0, 0x0C00, 0x0FFF, 0x0000, 0x0E38, 0x01F8, 0x0DFF)
STREAMED = tuple(downlink.DEFAULT_RATES_HZ)


def _cls(name: str):
    return mav.mavlink_map[getattr(mav, f"MAVLINK_MSG_ID_{name}")]


def _latlon(r: random.Random) -> tuple[int, int]:
    if r.random() < 0.1:
        return 0, 0
    return (round((DEFAULT_LAT + r.uniform(-0.01, 0.01)) * 1e7),
            round((DEFAULT_LON + r.uniform(-0.01, 0.01)) * 1e7))


def _cmd_params(r: random.Random, c: int) -> list[float]:
    p = [0.0] * 7
    if c == C.MAV_CMD_COMPONENT_ARM_DISARM:
        p[0], p[1] = r.choice((0.0, 1.0, 1.0)), r.choice((0.0, 0.0, 21196.0))
    elif c == C.MAV_CMD_DO_SET_MODE:
        p[0] = r.choice((1.0, 29.0, 217.0, 0.0))
        p[1] = float(r.choice([*MODES, 3, 99]))
    elif c in (C.MAV_CMD_NAV_TAKEOFF, C.MAV_CMD_NAV_VTOL_TAKEOFF,
               C.MAV_CMD_GUIDED_CHANGE_ALTITUDE):
        p[6] = r.choice((20.0, 50.0, 120.0, -5.0))
    elif c == C.MAV_CMD_DO_CHANGE_SPEED:
        p[0], p[1], p[2] = r.choice((0.0, 1.0)), r.choice((8.0, 15.0, 25.0, -1.0)), -1.0
    elif c == C.MAV_CMD_DO_REPOSITION:
        p[0], p[1] = r.choice((-1.0, 12.0)), r.choice((0.0, 1.0))
        p[2], p[3] = r.choice((0.0, 60.0)), r.choice((NAN, 90.0))
        p[6] = r.choice((60.0, 100.0))
    elif c == C.MAV_CMD_REQUEST_MESSAGE:
        p[0] = float(r.choice((148, 242, 33, 30, 0, 9999, 65535)))
    elif c == C.MAV_CMD_SET_MESSAGE_INTERVAL:
        p[0] = float(r.choice((*(getattr(mav, f"MAVLINK_MSG_ID_{n}") for n in STREAMED),
                               148, 242, 9999, 70000)))
        p[1] = r.choice((-1.0, 0.0, 1e5, 1e6, 2e5, 1.0))
    return p


def _targets(r: random.Random, sysid: int, wrong: bool, component: bool = True
             ) -> tuple[int, int]:
    """(target_system, target_component): for the vehicle (or broadcast), or wrong ones."""
    if not wrong:
        return (sysid if r.random() < 0.8 else 0), (1 if r.random() < 0.8 else 0)
    if r.random() < 0.6 or not component:
        return r.choice([s for s in (1, 2, 3, 7, 42, 200, 254, 255) if s != sysid]), 1
    return r.choice((sysid, 0)), r.choice((2, 100, 154, 190, 191, 250, 255))


def plausible(r: random.Random, name: str, sysid: int, wrong: bool = False) -> dict:
    """Field values of a plausible ``name`` message for vehicle ``sysid`` (or another target)."""
    ts, tc = _targets(r, sysid, wrong, component=name != "SET_MODE")
    for fields_of in (_command_fields, _setpoint_fields, _parameter_fields,
                      _mission_fields, _link_fields):
        fields = fields_of(r, name, ts, tc)
        if fields is not None:
            return fields
    raise KeyError(name)


def _command_fields(r: random.Random, name: str, ts: int, tc: int) -> dict | None:
    """COMMAND_LONG and COMMAND_INT (None for another message)."""
    if name in ("COMMAND_LONG", "COMMAND_INT"):
        c = r.choice(COMMANDS)
        p = _cmd_params(r, c)
        if name == "COMMAND_LONG":
            return dict(target_system=ts, target_component=tc, command=c,
                        confirmation=r.choice((0, 0, 1, 255)), param1=p[0], param2=p[1],
                        param3=p[2], param4=p[3], param5=p[4], param6=p[5], param7=p[6])
        x, y = _latlon(r)
        return dict(target_system=ts, target_component=tc, frame=r.choice(FRAMES), command=c,
                    current=0, autocontinue=0, param1=p[0], param2=p[1], param3=p[2],
                    param4=p[3], x=x, y=y, z=p[6])
    return None


def _setpoint_fields(r: random.Random, name: str, ts: int, tc: int) -> dict | None:
    """The two SET_POSITION_TARGET messages (None for another one)."""
    if name == "SET_POSITION_TARGET_LOCAL_NED":
        return dict(time_boot_ms=r.randrange(2**32), target_system=ts, target_component=tc,
                    coordinate_frame=r.choice((1, 7, 8, 9, 1, 0, 6)),
                    type_mask=r.choice(MASKS), x=r.uniform(-800, 800), y=r.uniform(-800, 800),
                    z=r.uniform(-120, -20), vx=r.uniform(-20, 20), vy=r.uniform(-20, 20),
                    vz=r.uniform(-3, 3), afx=0.0, afy=0.0, afz=0.0, yaw=r.uniform(-3, 3),
                    yaw_rate=0.0)
    if name == "SET_POSITION_TARGET_GLOBAL_INT":
        x, y = _latlon(r)
        return dict(time_boot_ms=r.randrange(2**32), target_system=ts, target_component=tc,
                    coordinate_frame=r.choice((5, 6, 11, 0, 3, 10, 1)),
                    type_mask=r.choice(MASKS), lat_int=x, lon_int=y, alt=r.uniform(20, 120),
                    vx=r.uniform(-20, 20), vy=r.uniform(-20, 20), vz=r.uniform(-3, 3), afx=0.0,
                    afy=0.0, afz=0.0, yaw=r.uniform(-3, 3), yaw_rate=0.0)
    return None


def _parameter_fields(r: random.Random, name: str, ts: int, tc: int) -> dict | None:
    """PARAM_SET and PARAM_REQUEST_READ (None for another message)."""
    if name == "PARAM_SET":
        return dict(target_system=ts, target_component=tc, param_id=_param_name(r),
                    param_value=r.choice((0.0, 1.0, 5.0, 30.0, 55.0, 120.0, -1.0)),
                    param_type=r.choice((9, 2, 4, 6)))
    if name == "PARAM_REQUEST_READ":
        return dict(target_system=ts, target_component=tc, param_id=_param_name(r),
                    param_index=r.choice((-1, -1, 0, 5, 25, 26, 32767, -32768)))
    return None


def _mission_fields(r: random.Random, name: str, ts: int, tc: int) -> dict | None:
    """The mission protocol's messages, and PARAM_REQUEST_LIST (shaped like
    MISSION_REQUEST_LIST); None for another message."""
    if name in ("PARAM_REQUEST_LIST", "MISSION_REQUEST_LIST", "MISSION_CLEAR_ALL"):
        d = dict(target_system=ts, target_component=tc)
        if name != "PARAM_REQUEST_LIST":
            d["mission_type"] = r.choice((0, 0, 0, 1, 2, 255))
        return d
    if name == "MISSION_COUNT":
        return dict(target_system=ts, target_component=tc,
                    count=r.choice((0, 1, 2, 3, 5, 64, 65535)),
                    mission_type=r.choice((0, 0, 0, 1, 2, 255)))
    if name == "MISSION_ITEM_INT":
        x, y = _latlon(r)
        return dict(target_system=ts, target_component=tc, seq=r.choice((0, 0, 1, 2, 3, 9)),
                    frame=r.choice((0, 2, 3, 5, 6, 10, 11, 1)),
                    command=r.choice((16, 16, 21, 22, 20, 17, 18, 19, 178, 84, 31999)),
                    current=0, autocontinue=1, param1=0.0, param2=0.0, param3=0.0,
                    param4=r.choice((0.0, NAN)), x=x, y=y, z=r.uniform(20, 120),
                    mission_type=r.choice((0, 0, 0, 1)))
    if name == "MISSION_ITEM":
        return dict(target_system=ts, target_component=tc, seq=r.choice((0, 1)), frame=3,
                    command=16, current=0, autocontinue=1, param1=0.0, param2=0.0, param3=0.0,
                    param4=0.0, x=DEFAULT_LAT, y=DEFAULT_LON, z=50.0, mission_type=0)
    if name in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
        return dict(target_system=ts, target_component=tc, seq=r.choice((0, 1, 2, 3, 65535)),
                    mission_type=r.choice((0, 0, 1, 2)))
    if name == "MISSION_SET_CURRENT":
        return dict(target_system=ts, target_component=tc, seq=r.choice((0, 1, 2, 3, 65535)))
    if name == "MISSION_ACK":
        return dict(target_system=ts, target_component=tc, type=r.choice((0, 1, 13)),
                    mission_type=0)
    return None


def _link_fields(r: random.Random, name: str, ts: int, tc: int) -> dict | None:
    """Mode, stream, signing, time and radio messages (None for another message)."""
    if name == "SET_MODE":
        return dict(target_system=ts, base_mode=r.choice((1, 1, 0, 129, 217)),
                    custom_mode=r.choice([*MODES, 3, 99]))
    if name == "REQUEST_DATA_STREAM":
        return dict(target_system=ts, target_component=tc,
                    req_stream_id=r.choice((0, 1, 2, 3, 6, 10, 11, 12, 99)),
                    req_message_rate=r.choice((0, 1, 4, 10, 50, 65535)),
                    start_stop=r.choice((0, 1)))
    if name == "SETUP_SIGNING":
        return dict(target_system=ts, target_component=tc,
                    secret_key=list(r.randbytes(32)), initial_timestamp=r.randrange(2**48))
    if name == "TIMESYNC":
        return dict(tc1=r.choice((0, 0, 1)), ts1=r.randrange(2**62))
    if name == "HEARTBEAT":
        return dict(type=r.choice((6, 6, 18, 1)), autopilot=8, base_mode=0, custom_mode=0,
                    system_status=4, mavlink_version=3)
    if name == "RADIO_STATUS":
        return dict(rssi=r.randrange(256), remrssi=r.randrange(256), txbuf=100, noise=0,
                    remnoise=0, rxerrors=0, fixed=0)
    return None


def _param_name(r: random.Random) -> bytes:
    if r.random() < 0.85:
        return r.choice(PARAM_NAMES).encode()
    return r.choice((b"NO_SUCH_PARAM", b"", b"\xff\xfe\x80SYSID", b"SYSID_THISMAV_TOO_LONG"[:16]))


#: Message types the autopilot handles, and how often phase B draws each.
MESSAGES = {"COMMAND_LONG": 18, "COMMAND_INT": 12, "SET_POSITION_TARGET_LOCAL_NED": 8,
            "SET_POSITION_TARGET_GLOBAL_INT": 8, "PARAM_SET": 6, "PARAM_REQUEST_READ": 3,
            "PARAM_REQUEST_LIST": 1, "MISSION_COUNT": 5, "MISSION_ITEM_INT": 8,
            "MISSION_ITEM": 1, "MISSION_REQUEST_LIST": 2, "MISSION_REQUEST_INT": 2,
            "MISSION_REQUEST": 1, "MISSION_CLEAR_ALL": 2, "MISSION_SET_CURRENT": 3,
            "MISSION_ACK": 1, "SET_MODE": 4, "REQUEST_DATA_STREAM": 3, "SETUP_SIGNING": 1,
            "TIMESYNC": 2, "HEARTBEAT": 3, "RADIO_STATUS": 1}
TARGETED = tuple(n for n in MESSAGES if "target_system" in _cls(n).fieldnames)


def _extreme_value(r: random.Random, ftype: str, old):
    if ftype in ("float", "double"):
        if r.random() < 0.7:
            return r.choice(FLOAT_EXTREMES)
        return struct.unpack("<f", r.randbytes(4))[0]  # any bit pattern
    if ftype == "char":
        return r.randbytes(r.randrange(17))
    lo, hi = INT_RANGES[ftype]
    if isinstance(old, list):
        return [r.choice((lo, hi, r.randint(lo, hi))) for _ in old]
    return r.choice((lo, hi, 0, min(max(1, lo), hi), min(max(-1, lo), hi), r.randint(lo, hi)))


def build(name: str, fields: dict):
    return _cls(name)(**fields)


def extremify(r: random.Random, name: str, fields: dict, share: float = 0.35) -> dict:
    """Replace each numeric field but the targets by an extreme value with probability share."""
    cls = _cls(name)
    out = dict(fields)
    for fname, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        if fname in ("target_system", "target_component") or r.random() >= share:
            continue
        out[fname] = _extreme_value(r, ftype, out[fname])
    return out


def nonfinite(r: random.Random, name: str, fields: dict) -> dict:
    """Every float field NaN or +-inf."""
    cls = _cls(name)
    out = dict(fields)
    for fname, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        if ftype == "float":
            out[fname] = r.choice((NAN, NAN, INF, -INF))
    return out

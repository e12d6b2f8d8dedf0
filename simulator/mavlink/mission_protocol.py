"""The MAVLink mission protocol of a simulated ArduPilot vehicle (mission_type 0 only; fence
and rally are answered empty): uploads (MISSION_COUNT, MISSION_ITEM_INT / float MISSION_ITEM,
requests retried, one owner per upload), downloads, MISSION_CLEAR_ALL, MISSION_SET_CURRENT and
the guided MISSION_ITEM_INTs (current=2/3) the frame handles.

Sources: ``libraries/GCS_MAVLink/MissionItemProtocol.cpp``, ``GCS_Common.cpp``
(``handle_mission_item``), ``libraries/AP_Mission/AP_Mission.cpp``
(``mavlink_int_to_mission_cmd``, ``convert_MISSION_ITEM_to_MISSION_ITEM_INT``).
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mav

from simulator.mavlink import downlink, uplink

A = mav
UPLOAD_RETRY_S = 1.5  # an unanswered MISSION_REQUEST_INT is sent again after this [s]
UPLOAD_TRIES = 5  # requests retried this many times before the upload is given up


class MissionProtocol:
    """The mission half of :class:`simulator.mavlink.autopilot.Autopilot` (its base): the
    mission, the upload in progress and the hooks it calls (:meth:`guided_item`,
    ``fly_mission``) are the autopilot's."""

    def _retry_upload(self, now: float) -> None:
        """An upload waiting for an item: ask again every UPLOAD_RETRY_S, give up after
        UPLOAD_TRIES retries."""
        u = self.upload
        if u is not None and now - u["asked"] > UPLOAD_RETRY_S:
            u["tries"] += 1
            u["asked"] = now
            if u["tries"] > UPLOAD_TRIES:
                self.upload = None
                self.say(A.MAV_SEVERITY_WARNING, "Mission upload timed out")
            else:
                self.outbox.append(self._request(len(u["items"])))

    def _on_mission_count(self, msg, now):
        kind = getattr(msg, "mission_type", 0)
        if kind != 0:
            return [mav.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                    A.MAV_MISSION_UNSUPPORTED, kind)]
        if not self._upload_owner(msg):
            return [self._mission_ack(msg, A.MAV_MISSION_DENIED)]
        if msg.count == 0:
            self.mission = []
            self.upload = None
            return [self._mission_ack(msg, A.MAV_MISSION_ACCEPTED)]
        self.upload = {"count": msg.count, "items": [], "sys": msg.get_srcSystem(),
                       "comp": msg.get_srcComponent(), "asked": now, "tries": 0}
        return [self._request(0)]

    def _request(self, seq: int):
        u = self.upload
        return mav.MAVLink_mission_request_int_message(u["sys"], u["comp"], seq, 0)

    def _mission_ack(self, msg, result: int):
        return mav.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                               result, getattr(msg, "mission_type", 0))

    @staticmethod
    def _altitude_unfit(msg) -> bool:
        """AP_Mission::mavlink_int_to_mission_cmd, run on every MISSION_ITEM_INT (a guided
        one too) before it is used: a location's altitude must fit Location.alt (int32 cm,
        LOCATION_ALT_MAX_M), else MAV_MISSION_INVALID_PARAM7."""
        return msg.frame != A.MAV_FRAME_MISSION and not (
            math.isfinite(msg.z) and abs(msg.z) < uplink.LOCATION_ALT_MAX_M)

    def _on_mission_item_int(self, msg, now):
        if msg.current in (2, 3) and self.upload is None:
            if self._altitude_unfit(msg):
                return [self._mission_ack(msg, A.MAV_MISSION_INVALID_PARAM7)]
            return self.guided_item(msg, now)
        u = self.upload
        if u is None:  # ``MissionItemProtocol::handle_mission_item``: no upload running
            self.ignored(msg, now, "no mission upload")
            return []
        expected = len(u["items"])
        if msg.seq != expected:  # out of sequence: asked for again
            self.ignored(msg, now, "mission item out of sequence")
            return [self._request(expected)]
        if not self._upload_owner(msg):  # another system's item: refused, the upload goes on
            return [self._mission_ack(msg, A.MAV_MISSION_DENIED)]
        if self._altitude_unfit(msg):  # the upload is abandoned
            self.upload = None
            return [self._mission_ack(msg, A.MAV_MISSION_INVALID_PARAM7)]
        item = uplink.decode_mission_item_int(msg, self.geo, self.home_alt)
        if item is None:
            self.upload = None
            return [self._mission_ack(msg, A.MAV_MISSION_INVALID)]
        u["items"].append(item)
        u["asked"], u["tries"] = now, 0
        if len(u["items"]) < u["count"]:
            return [self._request(len(u["items"]))]
        self.mission = u["items"]
        self.upload = None
        self.mission_current = 1 if len(self.mission) > 1 else 0
        return [self._mission_ack(msg, A.MAV_MISSION_ACCEPTED)]

    def _on_mission_item(self, msg, now):
        # a float MISSION_ITEM is converted, then stored like a MISSION_ITEM_INT
        # (GCS_MAVLINK::handle_mission_item, AP_Mission::convert_MISSION_ITEM_to_MISSION_ITEM_INT)
        if self.upload is None:
            self.ignored(msg, now, "no mission upload")
            return []
        item = uplink.mission_item_to_int(msg)
        if isinstance(item, int):
            self.upload = None
            return [self._mission_ack(msg, item)]
        item._header = msg._header  # the ACK and the next request go back to the sender
        return self._on_mission_item_int(item, now)

    def guided_item(self, msg, now) -> list:
        """MISSION_ITEM_INT with current=2 (a guided target) or 3 (an altitude change)
        (``GCS_MAVLINK::handle_mission_item``): the frame decides."""
        return [self._mission_ack(msg, A.MAV_MISSION_ERROR)]

    def _on_mission_request_list(self, msg, now):
        kind = getattr(msg, "mission_type", 0)
        n = len(self.mission) if kind == 0 else 0
        return [mav.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                  n, kind)]

    def _on_mission_request_int(self, msg, now):
        if getattr(msg, "mission_type", 0) != 0 or not 0 <= msg.seq < len(self.mission):
            return [self._mission_ack(msg, A.MAV_MISSION_INVALID_SEQUENCE)]
        return [uplink.encode_mission_item_int(self.mission[msg.seq], self.geo, self.home_alt,
                                               msg.get_srcSystem(), msg.get_srcComponent())]

    _on_mission_request = _on_mission_request_int  # legacy request: answered with ITEM_INT

    def _upload_owner(self, msg) -> bool:
        """Whether ``msg`` may act on the mission: no upload is running, or the system and
        component that opened it sent it (``MissionItemProtocol::handle_mission_count``,
        ``handle_mission_item``, ``cancel_upload``: any other gets MAV_MISSION_DENIED)."""
        u = self.upload
        return u is None or (msg.get_srcSystem(), msg.get_srcComponent()) == (u["sys"],
                                                                               u["comp"])

    def _on_mission_clear_all(self, msg, now):
        if not self._upload_owner(msg):
            return [self._mission_ack(msg, A.MAV_MISSION_DENIED)]
        if getattr(msg, "mission_type", 0) in (0, A.MAV_MISSION_TYPE_ALL):  # not fence/rally
            self.upload = None
            self.mission = []
        return [self._mission_ack(msg, A.MAV_MISSION_ACCEPTED)]

    def _on_mission_set_current(self, msg, now):
        if 0 <= msg.seq < len(self.mission):
            self.mission_current = msg.seq
            if self.mode == self.modes["AUTO"] and self.flying:
                self.fly_mission(max(msg.seq, 1))
        return [downlink.mission_current(self.mission_current, len(self.mission))]

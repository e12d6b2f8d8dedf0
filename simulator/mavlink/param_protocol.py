"""Parameters of a simulated ArduPilot vehicle on the wire: PARAM_REQUEST_LIST /
PARAM_REQUEST_READ / PARAM_SET answered with PARAM_VALUE, and the same table over MAVFTP
(``@PARAM/param.pck``, :mod:`simulator.mavlink.ftp`).

Sources: ``libraries/GCS_MAVLink/GCS_Param.cpp`` (``handle_param_set``, ``param_io_timer``),
``libraries/GCS_MAVLink/GCS_FTP.cpp``.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from simulator.mavlink import downlink, ftp

A = mav


class ParameterProtocol:
    """The parameter half of :class:`simulator.mavlink.autopilot.Autopilot` (its base): the
    table, its names and defaults and the MAVFTP server are the autopilot's."""

    def _param_msg(self, name: str):
        p = self.params[name]
        return downlink.param_value(name, p.value, p.type, len(self.params),
                                    self.param_names.index(name))

    @staticmethod
    def _param_name(msg) -> str:
        """The param_id of ``msg`` without its NUL padding (bytes or str, as pymavlink gives
        it)."""
        return msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else \
            msg.param_id.decode(errors="replace").rstrip("\x00")

    def _on_param_request_list(self, msg, now):
        return [self._param_msg(n) for n in self.param_names]

    def _on_param_request_read(self, msg, now):
        # ``GCS_MAVLINK::param_io_timer``: an index or name it has not → no PARAM_VALUE
        if msg.param_index >= 0:
            if msg.param_index < len(self.param_names):
                return [self._param_msg(self.param_names[msg.param_index])]
            self.ignored(msg, now, "unknown parameter index")
            return []
        name = self._param_name(msg)
        if name not in self.params:
            self.ignored(msg, now, f"unknown parameter {name}")
            return []
        return [self._param_msg(name)]

    def _on_param_set(self, msg, now):
        name = self._param_name(msg)
        if name not in self.params or not math.isfinite(msg.param_value):
            # ``GCS_MAVLINK::handle_param_set``: unknown name (or NaN) → no PARAM_VALUE
            self.ignored(msg, now, f"unknown parameter {name}" if name not in self.params
                         else f"{name} value not finite")
            return []
        p = self.params[name]
        value = float(np.clip(msg.param_value, p.lo, p.hi))
        if p.type != 9:
            value = float(round(value))
        if name == "SYSID_THISMAV":
            value = float(self.sysid)  # identity is fixed for the process' lifetime
        p.value = value
        self.apply_param(name, value)
        return [self._param_msg(name)]

    def apply_param(self, name: str, value: float) -> None:
        """A parameter changed: push what the truth model reads (subclasses extend)."""

    # MAVFTP (simulator/mavlink/ftp.py; libraries/GCS_MAVLink/GCS_FTP.cpp)
    def _ftp_params(self) -> list[ftp.ParamEntry]:
        return [ftp.ParamEntry(n, p.type, p.value, self.param_defaults.get(n, p.value))
                for n, p in self.params.items()]

    def _on_file_transfer_protocol(self, msg, now):
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        payloads, opened_params = self.ftp.handle(msg.payload, src, now)
        out = [mav.MAVLink_file_transfer_protocol_message(0, src[0], src[1], p)
               for p in payloads]
        if opened_params:  # GCS_FTP.cpp: opening @PARAM/param.pck sends the banner
            out.append(downlink.statustext(A.MAV_SEVERITY_INFO, self.banner()))
        return out

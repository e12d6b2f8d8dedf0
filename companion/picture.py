"""The companion's picture of traffic it does not control, on vehicle time.

ADS-B reports are kept by ICAO address and dropped once nothing new was heard for
``ADSB_TIMEOUT_S`` (ArduPilot drops an aircraft after 5 s: ``AP_ADSB`` ``VEHICLE_TIMEOUT_MS``);
several vehicles forwarding the same aircraft give one entry. Its turn rate comes from the
change of heading between successive reports. Positions are extrapolated to the time asked
for (a report is a second or two old by the time the autonomy uses it).
"""

from __future__ import annotations

import math

import numpy as np

from companion.avoidance.traffic import Traffic
from companion.mavlink.adsb import AdsbReport

ADSB_TIMEOUT_S = 5.0
#: Exclusion radius of an ADS-B aircraft [m]: a light aircraft's span plus the report's
#: position error (GNSS, latency) ...
ADSB_RADIUS_M = 20.0
#: ... and of one that reports no motion (where it goes is anyone's guess).
ADSB_UNKNOWN_MOTION_RADIUS_M = 60.0
#: Turn rates from heading differences are believed up to this [rad/s] (a rate-one turn is
#: 0.05 rad/s; more is noise between two close reports).
MAX_TURN_RATE = 0.5


class AdsbPicture:
    """The latest report of each ADS-B aircraft (``update`` with the vehicle time of receipt,
    ``traffic`` at a vehicle time)."""

    def __init__(self) -> None:
        self._latest: dict[int, tuple[float, AdsbReport, float]] = {}  # icao -> t, report, rate

    def update(self, report: AdsbReport, t: float) -> None:
        prev = self._latest.get(report.icao)
        rate = 0.0
        if prev is not None and report.heading is not None and prev[1].heading is not None:
            dt = t - prev[0]
            if dt <= 0.05:  # the same aircraft forwarded by another vehicle: keep its rate
                rate = prev[2]
            elif dt <= ADSB_TIMEOUT_S:
                turn = (report.heading - prev[1].heading + math.pi) % (2 * math.pi) - math.pi
                rate = float(np.clip(turn / dt, -MAX_TURN_RATE, MAX_TURN_RATE))
        self._latest[report.icao] = (t, report, rate)

    def __len__(self) -> int:
        return len(self._latest)

    def traffic(self, t: float) -> Traffic:
        """The aircraft heard within ADSB_TIMEOUT_S before ``t`` [s], extrapolated to t."""
        for icao in [k for k, (seen, _, _) in self._latest.items()
                     if t - seen > ADSB_TIMEOUT_S]:
            del self._latest[icao]
        if not self._latest:
            return Traffic.none()
        pos, vel, rate, radius, ids = [], [], [], [], []
        for icao, (seen, rep, w) in self._latest.items():
            v = rep.velocity if rep.velocity is not None else np.zeros(3)
            pos.append(rep.position + v * max(0.0, t - seen))
            vel.append(v)
            rate.append(w if rep.velocity is not None else 0.0)
            radius.append(ADSB_RADIUS_M if rep.velocity is not None
                          else ADSB_UNKNOWN_MOTION_RADIUS_M)
            ids.append(f"ADS-B {icao:06X} {rep.callsign}".rstrip())
        return Traffic(np.array(pos), np.array(vel), np.array(rate), np.array(radius),
                       tuple(ids))

"""Departure release: a vehicle due to take off is held on the ground while its first t_hor of
flight would meet the traffic already in the air (ground delay, as a traffic manager gives it).

The paper starts every UAV at its departure time and discards the missions that meet another
UAV within t_hor of starting; the in-process simulator's campaigns and ``skylane bench sim``
keep that rule by default. A fleet flown for real holds such a departure instead
(``companion.runtime``: "departure held: traffic over its column"), and so does
``skylane bench sim --hold-departures``. At 500 UAVs over Manhattan two of the three losses of
separation the benchmark counts began within 0.2 s of a departure into a vehicle's path, too
soon for any manoeuvre; held, the same seeds give 1 (and at 1000 UAVs 4 -> 1, with 251 -> 304
resolution failures: the held vehicles take off later, into denser traffic).
"""

from __future__ import annotations

import numpy as np

from companion.avoidance.conflicts import (
    first_conflict_with,
    first_conflicts_near,
    trajectory_boxes,
)


def release_departures(candidates: np.ndarray, radius: np.ndarray, traffic: np.ndarray,
                       traffic_radius: np.ndarray, margin: float) -> np.ndarray:
    """(C,) which of the vehicles due to depart may go now.

    ``candidates`` (C, K + 1, 3) [m]: each due vehicle's predicted flight from its start along
    its route (no manoeuvre), in priority order; ``radius`` (C,) [m]; ``traffic`` (M, K + 1, 3)
    the airborne vehicles' predicted trajectories over the same times, radii
    ``traffic_radius`` (M,) [m]; ``margin`` [m] as the conflict detection's. A candidate is
    released when it meets neither the traffic nor a candidate released before it within the
    horizon; the others wait (checked again at the next cycle).
    """
    traffic = np.ascontiguousarray(traffic, dtype=np.float64)
    traffic_radius = np.ascontiguousarray(traffic_radius, dtype=np.float64)
    lo, hi = trajectory_boxes(traffic, traffic_radius + 0.5 * margin)
    everyone = np.ones(len(traffic), dtype=bool)
    out = np.zeros(len(candidates), dtype=bool)
    for c in range(len(candidates)):
        own = np.ascontiguousarray(candidates[c:c + 1], dtype=np.float64)
        if len(traffic) and first_conflicts_near(own, float(radius[c]), traffic,
                                                 traffic_radius, everyone, lo, hi,
                                                 float(margin))[0] >= 0:
            continue
        mates = np.flatnonzero(out)  # released before it, this time
        if len(mates) and first_conflict_with(
                own[0], float(radius[c]), np.ascontiguousarray(candidates[mates]),
                np.ascontiguousarray(radius[mates], dtype=np.float64), float(margin)) >= 0:
            continue
        out[c] = True
    return out


__all__ = ["release_departures"]

"""The in-process simulator's side of the fleet view: ground truth into a
:class:`companion.telemetry.rerun_view.FleetView` (or anything with its methods).

:class:`SimView` is what :func:`simulator.fleet.simulate` calls each step when given a view;
:func:`companion.telemetry.static.log_scene` logs the static scene before the flight.
This module never imports rerun itself: the view object does.
"""

from __future__ import annotations

import numpy as np

from companion.autonomy import Autonomy, CycleRecord
from companion.model import PSI
from companion.routes import Routes
from companion.telemetry import scene


class SimView:
    """Feeds one simulation's truth, autonomy cycles and ground-truth events to a view.

    Status per vehicle: waiting (before departure), in resolution (an avoidance manoeuvre in
    force), failsafe (its last resolution found no conflict-free sequence, while that
    manoeuvre lasts), collided (touched terrain at least once), arrived, else nominal.
    """

    def __init__(self, view, routes: Routes, autonomy: Autonomy) -> None:
        self.view = view
        self.routes = routes
        self.autonomy = autonomy
        n = len(routes)
        self._index = {name: i for i, name in enumerate(routes.ids)}
        self._failsafe = np.zeros(n, dtype=bool)
        self._collided = np.zeros(n, dtype=bool)
        self._arrived = np.zeros(n, dtype=bool)
        self._n_arrived = 0
        self._conflicts = 0
        self._n_collisions = 0
        self._n_los = 0
        self._departures = np.unique(routes.departure)
        self._status = np.zeros(n, dtype=np.uint8)
        self._status_until = -np.inf  # the status holds until then (or the next change)
        self._active = 0

    def cycle(self, record: CycleRecord) -> None:
        """A new autonomy cycle: log it and update the failsafe marks."""
        self._conflicts = len(record.conflicts)
        self._failsafe[record.replanned] = False
        self._failsafe[record.failed] = True
        self._status_until = -np.inf
        self.view.log_autonomy_cycle(record)

    def step(self, t: float, state: np.ndarray, arrived: np.ndarray, crashed: np.ndarray,
             collisions: list[dict], conflicts: list[dict]) -> None:
        """After a step to time t [s]: new ground-truth events, then the tick (if due).

        state (N, 7) true states; arrived, crashed (N,) bool; collisions / conflicts the
        simulator's event lists so far. Cheap when nothing happened: the status is recomputed
        only after an event, a cycle, a departure or a manoeuvre's start or end.
        """
        view = self.view
        if len(collisions) > self._n_collisions:
            for e in collisions[self._n_collisions:]:
                i = self._index[e["id"]]
                self._collided[i] = True
                view.log_event(e["t"], "terrain_collision",
                               f"at {e['position']} (face {e['face']})", (i,),
                               position=e["position"])
            self._n_collisions = len(collisions)
            self._status_until = -np.inf
        if len(conflicts) > self._n_los:
            for e in conflicts[self._n_los:]:
                a, b = (self._index[x] for x in e["ids"])
                view.log_event(e["t"], "loss_of_separation", f"{e['distance']} m apart", (a, b),
                               position=0.5 * (state[a, :3] + state[b, :3]))
            self._n_los = len(conflicts)
        n_arrived = np.count_nonzero(arrived)
        if n_arrived != self._n_arrived:
            for i in np.flatnonzero(arrived & ~self._arrived):
                view.log_event(t, "arrival", "reached its goal", (int(i),))
            self._arrived[:] = arrived
            self._n_arrived = n_arrived
            self._status_until = -np.inf
        if not view.due(t):
            return
        if t >= self._status_until - 1e-9:
            self._update_status(t, arrived, crashed)
        view.log_fleet(t, state[:, :3], state[:, PSI], self._status, self.routes.radius)
        if not view.stats_due(t):
            return
        stats = self.autonomy.stats
        view.log_stats(t, {"active_uavs": int(self._active),
                           "predicted_conflicts": self._conflicts,
                           "activations": stats.activations,
                           "resolution_failures": stats.failures,
                           "losses_of_separation": self._n_los,
                           "terrain_collisions": self._n_collisions})

    def _update_status(self, t: float, arrived: np.ndarray, crashed: np.ndarray) -> None:
        r = self.routes
        moving = self.autonomy.manoeuvring(t)
        waiting = r.departure > t + 1e-9
        self._status = scene.fleet_status(
            len(r), waiting=waiting, resolving=moving, failsafe=self._failsafe & moving,
            collided=crashed | self._collided, arrived=arrived)
        self._active = int((~(waiting | arrived | crashed)).sum())
        later = self._departures[self._departures > t + 1e-9]
        self._status_until = min(later[0] if len(later) else np.inf,
                                 self.autonomy.next_manoeuvre_change(t))

    def finish(self) -> None:
        """Send whatever the view still buffers (closing it is the caller's business)."""
        self.view.flush()

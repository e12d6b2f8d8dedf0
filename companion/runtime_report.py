"""What the runtime tells: progress snapshots, the end-of-run summary (timing, counters, what
identification learnt, the events), the loop's stall times and the optional fleet view.

A mixin of :class:`companion.runtime.CompanionRuntime`.
"""

from __future__ import annotations

import math
import time

import numpy as np

from companion import model
from companion.craft import Phase
from companion.progress import PHASES


class ReportMixin:
    """Snapshots, summary and view logging of the runtime."""

    def _timed(self, stage: str, since: float) -> None:
        """Keep the longest wall time [s] a link-loop iteration took up to the end of
        ``stage`` (summary ``loop_stall_s``: what kept the loop from the vehicles)."""
        took = time.monotonic() - since
        if took > self.loop_stall.get(stage, 0.0):
            self.loop_stall[stage] = took

    def _snapshot(self, wall0: float) -> dict:
        phases = dict.fromkeys(PHASES, 0)
        landing = {e["sysid"] for e in self.events if e["event"] == "landing"}
        for c in self.crafts:
            if c.phase is Phase.FAILED or c.lost:
                phases["lost"] += 1
            elif c.phase is Phase.CONNECTING:  # no heartbeat or parameters yet
                phases["preparing"] += 1
            elif c.phase is Phase.READY:  # before its departure time, or held on the ground
                phases["waiting"] += 1
            elif c.phase is Phase.ARRIVED:
                phases["landed" if c.sysid in landing and not c.armed else "arrived"] += 1
            elif c.phase in (Phase.RELEASED, Phase.REFUSED):
                phases[c.phase.value] += 1
            else:
                phases["en route" if c.phase is Phase.ENROUTE else c.phase] += 1
        s = self._stats
        return {"phases": phases, "activations": s.activations,
                "resolution_failures": s.failures, "deadline_misses": self.deadline_misses,
                "vehicle_time_s": round(self.t, 1), "wall_s": round(time.monotonic() - wall0, 1)}

    def _summary(self, wall0: float) -> dict:
        s = self._stats
        late = sorted(set(self._first_used()) | set(self._compute_first_used))
        gaps = [c.max_setpoint_gap for c in self.crafts]
        cycles = np.array(self.cycle_ms) if self.cycle_ms else np.zeros(1)
        return {"uavs": len(self.crafts), "cpu_s": round(time.process_time(), 2),
                "arrived": sum(c.phase is Phase.ARRIVED for c in self.crafts),
                "vehicle_time_s": round(self.t, 2),
                "wall_s": round(time.monotonic() - wall0, 2),
                "ready_s": round(self.ready_s, 2),
                "max_heartbeat_gap_s": round(self.max_heartbeat_gap, 3),
                "loop_stall_s": {k: round(v, 3) for k, v in self.loop_stall.items()},
                "max_setpoint_gap_s": round(max(gaps, default=0.0), 3),
                "autonomy_cycle_ms_p50": round(float(np.percentile(cycles, 50)), 2),
                "autonomy_cycle_ms_p99": round(float(np.percentile(cycles, 99)), 2),
                "autonomy_cycles": len(self.cycle_ms),
                "deadline_misses": self.deadline_misses,
                "autonomy_period_s_max": round(self.max_cycle_period, 2),
                "fallback_steps": self.fallback_steps,
                "kernels_first_used_in_flight": late,
                "activations": s.activations, "resolution_failures": s.failures,
                "links_lost": sum(e["event"] == "link lost" for e in self.events),
                "vehicles_lost": sum(c.phase is Phase.FAILED for c in self.crafts),
                "messages_rejected": sum(c.rejected for c in self.crafts),
                "landed_at_goal": sum(e["event"] == "landing" for e in self.events),
                "holding_at_goal": sum(e["event"] == "holding" for e in self.events),
                "released": sum(c.phase is Phase.RELEASED for c in self.crafts),
                "released_why": {k: v for k, v in self.released.items()
                                 if self.crafts[self.routes.ids.index(k)].phase is Phase.RELEASED},
                "not_launched": len(self.not_launched), "not_launched_why": self.not_launched,
                "adsb_aircraft": len(self.adsb_seen),
                "stopped_by": self.stopped_by, "left_safe": self.left_safe,
                "identified": self._identified_summary(),
                "events": self.events}

    def _identified_summary(self) -> dict:
        """{sysid: what identification learnt}: wind [m/s ENU], climb/sink limits [deg],
        speed limit [m/s], bank limit [deg], tracking margin [m]."""
        p, w, m = self.ident.params(), self.ident.wind(), self.ident.margin()
        return {str(c.sysid): {"wind_mps": np.round(w[i, :2], 2).tolist(),
                               "gamma_max_deg": round(math.degrees(p[i, model.GAMMA_MAX]), 1),
                               "gamma_min_deg": round(math.degrees(p[i, model.GAMMA_MIN]), 1),
                               "v_max_mps": round(float(p[i, model.V_MAX]), 1),
                               "phi_max_deg": round(math.degrees(p[i, model.PHI_MAX]), 1),
                               "margin_m": round(float(m[i]), 1)}
                for i, c in enumerate(self.crafts)}

    def _log_view(self, state: np.ndarray) -> None:
        from companion.telemetry import scene

        view, cycle, stats = self.view, self._last_cycle, self._stats
        if cycle is not None and cycle.t != self._viewed_cycle:  # outputs arrive as copies
            self._viewed_cycle = cycle.t
            view.log_autonomy_cycle(cycle)
        for e in self.events[self._viewed_events:]:
            i = self.index.get(e["sysid"])
            view.log_event(e["t"], e["event"].split(":")[0].replace(" ", "_"),
                           f"sysid {e['sysid']}: {e['event']}", () if i is None else (i,))
        self._viewed_events = len(self.events)
        if not view.due(self.t):
            return
        phase = np.array([c.phase.value for c in self.crafts])
        lost = np.array([c.lost for c in self.crafts])
        status = scene.fleet_status(
            len(self.crafts), waiting=np.isin(phase, ("connecting", "ready")),
            resolving=self._intents.manoeuvring(self.t), failsafe=lost, collided=phase == "failed",
            arrived=phase == "arrived")
        view.log_fleet(self.t, state[:, :3], state[:, model.PSI], status, self.routes.radius)
        if view.stats_due(self.t):
            view.log_stats(self.t, {
                "active_uavs": int(np.isin(phase, ("climbing", "enroute")).sum()),
                "predicted_conflicts": len(cycle.conflicts) if cycle else 0,
                "activations": stats.activations, "resolution_failures": stats.failures,
                "links_lost": int(lost.sum())})

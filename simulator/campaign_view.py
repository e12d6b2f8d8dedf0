"""A Rerun recording of a Monte Carlo campaign database: the report's metrics per band.

Reads what ``skylane report`` reads (:func:`simulator.campaign.store.band_metrics`, the
snapshots) and logs, per mode, one time series per metric over the timeline
``band_altitude_m`` (each band at its lower altitude, whole metres: the paper's Fig. 19 as
plots), the Tables 1-2 as a Markdown document, and each band's snapshot (the first stored
simulation's positions, Fig. 18) as points on ``sim_time``.
"""

from __future__ import annotations

import os
import sqlite3
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from companion.errors import UserError
from companion.telemetry.rerun_view import open_recording
from simulator.campaign import store

BAND_TIMELINE = "band_altitude_m"
#: Logged per band and mode: rates [%] then counts.
METRICS = ("replan_rate", "failure_rate", "resolution_failure_rate", "decoupled_failure_rate",
           "sims", "attempts", "replans", "failures", "activations", "resolution_failures",
           "decoupled_failures", "losses_of_separation", "terrain_collisions", "uavs_flown",
           "arrived")


def read_campaign(db: str | os.PathLike) -> tuple[list[dict], dict]:
    """Band metrics and snapshots {(band, mode): (T, N, 3) float32} of a campaign database.

    Raises
    ------
    UserError
        Missing file, not a campaign database, or one without simulations.
    """
    p = Path(db)
    if not p.is_file():
        raise UserError(f"{p}: no such file")
    try:
        con = sqlite3.connect(f"file:{p}?mode=ro", uri=True)
        try:
            metrics = store.band_metrics(con)
            snaps = {}
            for m in metrics:
                snap = store.snapshot(con, float(m["band"].split("-")[0]), m["mode"])
                if snap is not None:
                    snaps[(m["band"], m["mode"])] = snap
        finally:
            con.close()
    except sqlite3.DatabaseError as exc:
        raise UserError(f"{p}: not a Skylane campaign database ({exc})") from None
    if not metrics:
        raise UserError(f"{p}: holds no simulations")
    return metrics, snaps


def campaign_blueprint(modes: list[str]) -> rrb.Blueprint:
    """Rates and ground truth per mode, the tables, the snapshots."""
    plots = [rrb.TimeSeriesView(origin=f"campaign/{mode}", name=f"{mode}: rates [%]",
                                contents=[f"campaign/{mode}/{k}" for k in METRICS[:4]])
             for mode in modes]
    return rrb.Blueprint(rrb.Horizontal(
        rrb.Vertical(*plots), rrb.Vertical(rrb.TextDocumentView(origin="campaign/tables"),
                                           rrb.Spatial3DView(origin="snapshots"))),
        collapse_panels=True)


def log_campaign(rec: rr.RecordingStream, metrics: list[dict], snapshots: dict) -> None:
    """Log band metrics (from :func:`read_campaign`) and snapshots into ``rec``."""
    for m in metrics:
        lo = float(m["band"].split("-")[0])
        rec.set_time(BAND_TIMELINE, sequence=round(lo))
        for key in METRICS:
            value = m.get(key)
            if value is not None:
                rec.log(f"campaign/{m['mode']}/{key}", rr.Scalars(float(value)))
    rec.log("campaign/tables", rr.TextDocument(tables_markdown(metrics),
                                               media_type=rr.MediaType.MARKDOWN), static=True)
    for (band, mode), snap in snapshots.items():
        path = f"snapshots/{mode}/{band}"
        ok = np.isfinite(snap).all(axis=2)
        for k in range(len(snap)):
            rec.set_time("sim_time", duration=float(k))  # snapshots are 1 s apart
            rec.log(path, rr.Points3D(snap[k][ok[k]], radii=rr.Radius.ui_points(3.0)))


def tables_markdown(metrics: list[dict]) -> str:
    """The paper's Tables 1 and 2 as Markdown, one row per band and mode."""
    t1 = ["## Table 1. Route planner", "",
          "| band (m) | mode | attempts | replans | failures | RR_RP (%) | FR_RP (%) |",
          "|---|---|---|---|---|---|---|"]
    t2 = ["## Table 2. Collision resolution", "",
          "| band (m) | mode | activations | failures | FR_CR (%) | fixed-order failures | "
          "losses of separation | terrain collisions |", "|---|---|---|---|---|---|---|---|"]
    for m in metrics:
        t1.append(f"| {m['band']} | {m['mode']} | {m['attempts']} | {m['replans']} | "
                  f"{m['failures']} | {m['replan_rate']:.3g} | {m['failure_rate']:.3g} |")
        t2.append(f"| {m['band']} | {m['mode']} | {m['activations']} | "
                  f"{m['resolution_failures']} | {m['resolution_failure_rate']:.3g} | "
                  f"{m['decoupled_failures']} | {m['losses_of_separation']} | "
                  f"{m['terrain_collisions']} |")
    return "\n".join([*t1, "", *t2]) + "\n"


def view_campaign(db: str | os.PathLike, *, record: str | os.PathLike | None = None,
                  spawn: bool = False, connect: str | None = None) -> dict:
    """Build the recording of a campaign database: to a ``.rrd`` and/or a viewer.

    Returns a JSON-ready summary (bands, modes, snapshots, the recording's path).
    """
    metrics, snaps = read_campaign(db)
    modes = sorted({m["mode"] for m in metrics})
    recording = open_recording(record=record, spawn=spawn, connect=connect,
                               blueprint=campaign_blueprint(modes))
    with recording:
        log_campaign(recording.stream, metrics, snaps)
    path = recording.path
    return {"db": str(db), "bands": sorted({m["band"] for m in metrics}), "modes": modes,
            "rows": len(metrics), "snapshots": len(snaps),
            "recording": None if path is None else str(path)}

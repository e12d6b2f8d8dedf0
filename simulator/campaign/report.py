"""Campaign report: the paper's Tables 1 and 2 (Markdown and CSV), Fig. 19 and a Fig. 18-like
snapshot, from a campaign database. Columns side by side when several modes are stored."""

from __future__ import annotations

import csv
import os
import sqlite3
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only
import matplotlib.pyplot as plt
import numpy as np

from companion.errors import FieldError, UserError
from companion.files import atomic_path
from simulator.campaign import store

#: The paper's columns first (its counting: eqs 11-13), then what that counting leaves out
TABLE1 = ("Attempts", "Replans", "Failures", "Replan rate (%)", "Failure rate (%)",
          "Attempts replanned (%)", "Unreachable goals", "Timed out", "Failures at the limit",
          "Discarded: short", "Discarded: departure conflict")
TABLE2 = ("Activations", "Failures", "Failure rate (%)", "Per-UAV failure rate (%)",
          "Fixed-order failures", "Losses of separation", "Terrain collisions",
          "Unreported truth collisions")


#: The sensitivity table: what the paper leaves open (the turn radius) against its rates
SENSITIVITY = ("Replan rate (%)", "Failure rate (%)", "Resolution failure rate (%)",
               "Per-UAV resolution failure rate (%)")


def _row(metrics: list[dict]):
    """Row label of a band's metrics: the band, prefixed by the campaign's variant (or key)
    when the database holds several campaigns."""
    several = len({m["campaign"] for m in metrics}) > 1
    return lambda m: f"{m['variant'] or m['campaign']} {m['band']}" if several else m["band"]


def _side_by_side(metrics: list[dict], columns, values) -> tuple[list[str], list[tuple]]:
    """One row per band (and campaign); with several modes each column appears once per
    mode."""
    modes = sorted({m["mode"] for m in metrics}, key=lambda m: (m != "paper", m))
    header = ["Altitude range (m)"] + [c if len(modes) == 1 else f"{c} [{mode}]"
                                       for c in columns for mode in modes]
    rows = []
    label = _row(metrics)
    for band in dict.fromkeys(label(m) for m in metrics):
        by_mode = {m["mode"]: m for m in metrics if label(m) == band}
        row = [band]
        for k in range(len(columns)):
            row += [values(by_mode[mode])[k] if mode in by_mode else "" for mode in modes]
        rows.append(tuple(row))
    return header, rows


def _rate(x: float) -> str:
    return "0" if x == 0 else (f"{x:.2f}" if x >= 0.01 else f"{x:.2e}")


def write_report(db: str | os.PathLike, out: str | os.PathLike) -> dict:
    """Write table1.md/.csv, table2.md/.csv, fig19.png and fig18.png into ``out``.

    Raises
    ------
    UserError
        Missing or foreign database, or one without simulations.
    """
    p = Path(db)
    if p.is_dir():
        raise UserError(f"{p}: is a directory, not a campaign database")
    if not p.is_file():
        raise UserError(f"{p}: no such file")
    if Path(out).exists() and not Path(out).is_dir():
        raise FieldError("out", f"{out} is not a directory")
    con, metrics = _open(p)
    if not metrics:
        raise UserError(f"{p}: holds no simulations")
    out_dir = Path(out)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise FieldError("out", f"cannot create {out_dir} ({exc.strerror})") from None
    files = {}
    for name, header, rows, title in _tables(metrics):
        files[f"{name}.md"] = _write_md(out_dir / f"{name}.md", title, header, rows)
        files[f"{name}.csv"] = _write_csv(out_dir / f"{name}.csv", header, rows)
    # the figures show one campaign: the class's own parameters when stored, else the first
    base = [m for m in metrics if not m["variant"]] or \
        [m for m in metrics if m["campaign"] == metrics[0]["campaign"]]
    files["fig19.png"] = _fig19(out_dir / "fig19.png", base)
    snap = _fig18(out_dir / "fig18.png", con, base)
    if snap:
        files["fig18.png"] = snap
    con.close()
    return {"out": str(out_dir), "files": sorted(files), "bands": metrics}


def _open(p: Path) -> tuple[sqlite3.Connection, list[dict]]:
    """The campaign database at ``p`` (checked) and its metrics per band."""
    try:
        try:  # read-only; a WAL left by a killed or running campaign is read as it is
            con = sqlite3.connect(f"file:{p}?mode=ro", uri=True)
            store.check_schema(con, p)
            return con, store.band_metrics(con)
        except sqlite3.OperationalError:
            # a rollback journal left by a campaign killed while committing (databases made
            # before WAL mode) must be rolled back first, which read-only cannot do
            con = sqlite3.connect(p)
            store.check_schema(con, p)
            return con, store.band_metrics(con)
    except sqlite3.DatabaseError as exc:
        raise UserError(f"{p}: not a Skylane campaign database ({exc})") from None


def _tables(metrics: list[dict]) -> list[tuple[str, list[str], list[tuple], str]]:
    """(file name, header, rows, title) of Tables 1 and 2, and of the sensitivity table when
    the database holds several variants."""
    h1, t1 = _side_by_side(metrics, TABLE1, lambda m: (
        m["attempts"], m["replans"], m["failures"], _rate(m["replan_rate"]),
        _rate(m["failure_rate"]), _rate(m["attempts_replanned_share"]), m["unreachable"],
        m["timed_out"], m["failures_at_the_limit"], m["discarded_short"],
        m["discarded_departure_conflict"]))
    h2, t2 = _side_by_side(metrics, TABLE2, lambda m: (
        m["activations"], m["resolution_failures"], _rate(m["resolution_failure_rate"]),
        _rate(m["resolution_failure_rate_per_uav"]), m["decoupled_failures"],
        m["losses_of_separation"], m["terrain_collisions"], m["truth_collisions_unreported"]))
    tables = [("table1", h1, t1, "Table 1. Route planner numerical results."),
              ("table2", h2, t2, "Table 2. Collision resolution numerical results.")]
    study = [m for m in metrics if m["variant"]]
    if len({m["variant"] for m in study}) > 1:
        tables.append(("sensitivity", *_sensitivity(study),
                       "Sensitivity to the turn radius R = v^2 / (g tan phi_max), the vehicle "
                       "parameters the paper leaves open: the same missions at each bank limit "
                       "and speed."))
    return tables


def _sensitivity(study: list[dict]) -> tuple[list[str], list[tuple]]:
    """Rows of the sensitivity table: per band, then turn radius, one row per variant with
    phi_max, speed, R and SENSITIVITY once per mode."""
    modes = sorted({m["mode"] for m in study}, key=lambda m: (m != "paper", m))
    header = ["Altitude range (m)", "phi_max (deg)", "Speed (m/s)", "R (m)"] + [
        c if len(modes) == 1 else f"{c} [{mode}]" for c in SENSITIVITY for mode in modes]
    keys = sorted({(float(m["band"].split("-")[0]), m["band"], m["turn_radius_m"],
                    m["variant"]) for m in study})
    rows = []
    for _, band, radius, variant in keys:
        by_mode = {m["mode"]: m for m in study if m["band"] == band and m["variant"] == variant}
        first = next(iter(by_mode.values()))
        lo, hi = first["speed_mps"]
        row = [band, f"{first['phi_max_deg']:g}", f"{lo:g}" if lo == hi else f"{lo:g}-{hi:g}",
               f"{radius:.1f}"]
        for k in ("replan_rate", "failure_rate", "resolution_failure_rate",
                  "resolution_failure_rate_per_uav"):
            row += [_rate(by_mode[mode][k]) if mode in by_mode else "" for mode in modes]
        rows.append(tuple(row))
    return header, rows


def _atomic(path: Path, text: str) -> str:
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return str(path)


def _write_md(path: Path, title: str, header, rows) -> str:
    lines = [title, "", "| " + " | ".join(header) + " |",
             "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return _atomic(path, "\n".join(lines) + "\n")


def _write_csv(path: Path, header, rows) -> str:
    with atomic_path(path) as tmp, tmp.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)
    return str(path)


def _fig19(path: Path, metrics: list[dict]) -> str:
    """Fig. 19: RR_RP, FR_RP and FR_CR per altitude band (one line per mode)."""
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8))
    for mode in sorted({m["mode"] for m in metrics}):
        ms = [m for m in metrics if m["mode"] == mode]
        bands = [m["band"] for m in ms]
        for ax, key, label in zip(axes, ("replan_rate", "failure_rate",
                                         "resolution_failure_rate"),
                                  ("Route planner replan rate RR_RP (%)",
                                   "Route planner failure rate FR_RP (%)",
                                   "Collision resolution failure rate FR_CR (%)"), strict=True):
            ax.plot(bands, [m[key] for m in ms], "o-", label=mode)
            ax.set_title(label, fontsize=9)
            ax.set_xlabel("altitude range (m)")
    axes[0].legend()
    return _save(fig, path)


def _fig18(path: Path, con: sqlite3.Connection, metrics: list[dict]) -> str | None:
    """Fig. 18-like snapshot 50 s into the lowest band's first simulation."""
    lo = min(float(m["band"].split("-")[0]) for m in metrics)
    mode = "paper" if any(m["mode"] == "paper" for m in metrics) else metrics[0]["mode"]
    snap = store.snapshot(con, lo, mode)
    if snap is None:
        return None
    k = min(50, len(snap) - 1)
    fig, ax = plt.subplots(figsize=(7, 5))
    for i in range(snap.shape[1]):
        xy = snap[: k + 1, i, :2]
        xy = xy[np.isfinite(xy).all(axis=1)]
        ax.plot(xy[:, 0], xy[:, 1], "-", lw=0.8, color="tab:blue")
    ax.plot(snap[k, :, 0], snap[k, :, 1], "o", mfc="none", mec="tab:red", ms=7)
    ax.set_aspect("equal")
    ax.set_title(f"{k} s into a simulation at {metrics[0]['band']} m ({mode}): positions (red) "
                 "and tracks", fontsize=9)
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    return _save(fig, path)


def _save(fig, path: Path) -> str:
    """Write a figure atomically (temporary file, then rename) and close it."""
    fig.tight_layout()
    try:
        with atomic_path(path, suffix=".png") as tmp:
            fig.savefig(tmp, dpi=110)
    finally:
        plt.close(fig)
    return str(path)

"""Run a campaign: tasks -> workers (local processes or a Dask cluster) -> the one database.

Workers only compute; the coordinating process is the single writer of the SQLite file, saving
each simulation as it finishes. Results are independent of worker count and backend because
every simulation derives its randomness from its own seed.
"""

from __future__ import annotations

import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from companion.errors import UserError
from simulator.campaign import store
from simulator.campaign.runner import run_simulation
from simulator.campaign.spec import CampaignConfig, SimTask


def tasks(config: CampaignConfig, terrain: str | None) -> list[SimTask]:
    """Every simulation of the campaign (the first of each band and mode keeps a snapshot)."""
    return [SimTask(b, i, mode, config, terrain, snapshot=i == 0)
            for b in range(len(config.bands)) for i in range(config.sims)
            for mode in config.modes]


def check_bands(config: CampaignConfig, terrain: str | None) -> None:
    """Refuse bands above the terrain's top: there is nothing to plan around or count."""
    from companion.terrain.terrain import load_raw_mesh

    top = float(load_raw_mesh(terrain).vertices[:, 2].max())
    for lo, hi in config.bands:
        if lo >= top:
            raise UserError(f"--band: {lo:g}-{hi:g} m is above the terrain's top ({top:.1f} m)")


def run_campaign(config: CampaignConfig, db: str | os.PathLike, *, terrain: str | None = None,
                 workers: int = 1, dask_address: str | None = None, resume: bool = False,
                 allow_mixed: bool = False, progress: bool = False) -> dict:
    """Run (or resume) a campaign into ``db``; returns metrics per band and run timing.

    Raises
    ------
    UserError
        Bad configuration or database, a database with results but no ``resume``, or an
        unreachable Dask scheduler. Nothing is written before these checks pass.
    """
    if workers < 1:
        raise UserError(f"--workers: must be >= 1, got {workers}")
    terrain = None if terrain is None else str(Path(terrain))
    check_bands(config, terrain)
    client = _dask_client(dask_address) if dask_address else None
    con = store.open_store(db, config, allow_mixed)
    try:
        done = store.finished(con)
        if done and not resume:
            raise UserError(f"{db}: already holds {len(done)} simulations; pass --resume to "
                            "continue the campaign (or use another --db)")
        todo = [t for t in tasks(config, terrain) if t.sim_id not in done]
        t0 = time.perf_counter()
        records = []
        bar = _Progress(len(todo), enabled=progress)
        for rec in _results(todo, workers, client):
            store.save(con, config, rec)
            records.append(rec)
            bar.advance()
        bar.close()
        wall = time.perf_counter() - t0
        uav_s = sum(r.uavs_flown * r.sim_s for r in records)
        return {"bands": store.band_metrics(con), "simulations_run": len(records),
                "simulations_skipped": len(done), "wall_s": round(wall, 3),
                "sims_per_s": round(len(records) / wall, 4) if wall > 0 else 0.0,
                "uav_s_per_wall_s": round(uav_s / wall, 1) if wall > 0 else 0.0,
                "workers": workers if client is None else f"dask:{dask_address}",
                "campaign": config.key()}
    finally:
        con.close()
        if client is not None:
            client.close()


def _results(todo: list[SimTask], workers: int, client):
    if not todo:
        return
    if client is not None:
        from distributed import as_completed as dask_completed

        futures = [client.submit(run_simulation, t, pure=False) for t in todo]
        for fut in dask_completed(futures):
            yield fut.result()
    elif workers == 1:
        for t in todo:
            yield run_simulation(t)
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = [pool.submit(run_simulation, t) for t in todo]
            for fut in as_completed(futures):
                yield fut.result()


def _dask_client(address: str):
    try:
        from distributed import Client

        return Client(address, timeout="10s")
    except (OSError, TimeoutError) as exc:
        raise UserError(f"--dask: cannot reach the Dask scheduler at {address} ({exc})") \
            from None


class _Progress:
    """A progress bar with ETA on stderr (rich), only when asked and stderr is a terminal."""

    def __init__(self, total: int, enabled: bool) -> None:
        self._bar = None
        if enabled and total and sys.stderr.isatty():
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._bar = Progress(TextColumn("simulations"), BarColumn(), MofNCompleteColumn(),
                                 TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                                 transient=True)
            self._bar.start()
            self._task = self._bar.add_task("run", total=total)

    def advance(self) -> None:
        if self._bar is not None:
            self._bar.advance(self._task)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()

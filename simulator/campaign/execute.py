"""Run a campaign: tasks -> workers (local processes or a Dask cluster) -> the one database.

Workers only compute; the coordinating process is the single writer of the SQLite file, saving
each simulation as it finishes. Results are independent of worker count and backend because
every simulation derives its randomness from its own seed.

Process faults:

* the coordinator is killed (any signal, any moment, even mid-commit): the database holds
  exactly the simulations committed so far and ``--resume`` runs the rest; pool workers notice
  their coordinator is gone and exit (no orphans); a Dask scheduler drops the dead client's work.
* a local worker process dies (OOM killer, SIGKILL): the pool is rebuilt and the unfinished
  simulations resubmitted; those that were in flight are rerun one at a time at the end, so a
  simulation that kills its worker every time is found and given up after
  :data:`MAX_TASK_DEATHS` tries while all the others are run and saved; the campaign then ends
  with a :class:`UserError` naming it (``--resume`` retries it). Pools that die
  :data:`MAX_BARREN_BREAKS` times in a row before any simulation finishes stop the campaign
  (same error, how much is saved, ``--resume``).
* a simulation hangs on a local worker (``sim_timeout_s``, judged by the worker's CPU time,
  not by wall time: see :class:`_Watchdog`): its worker is stopped and it is treated like a
  worker death (rerun alone, given up after :data:`MAX_TASK_DEATHS` tries), so a campaign never
  waits forever on one simulation, and a busy machine does not make a healthy simulation look
  hung.
* a Dask worker dies: the scheduler reruns its tasks elsewhere; a task that killed
  ``distributed.scheduler.allowed-failures`` workers is given up, the others are still run and
  saved, then the campaign ends with a :class:`UserError` naming it (``--resume`` retries it).
* the Dask scheduler goes away: the campaign stops with a :class:`UserError` (``--resume``).
* Ctrl-C: the coordinator stops its workers at once; everything saved stays saved.
"""

from __future__ import annotations

import logging
import multiprocessing
import multiprocessing.connection
import os
import signal
import sys
import threading
import time
from collections import Counter
from concurrent.futures import (
    FIRST_COMPLETED,
    CancelledError,
    ProcessPoolExecutor,
    wait,
)
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import psutil  # a dependency of distributed

from companion.errors import FieldError, UserError
from simulator.campaign import store
from simulator.campaign.runner import run_simulation
from simulator.campaign.spec import CampaignConfig, SimTask

log = logging.getLogger("skylane.campaign")

MAX_TASK_DEATHS = 3  # a simulation whose worker died this often, running alone, is given up
MAX_BARREN_BREAKS = 10  # worker deaths in a row with no simulation finished: stop the campaign
MIN_CPU_SHARE = 0.001  # a worker below this share of one CPU for sim_timeout_s makes no progress


class WorkersFailed(Exception):
    """Workers died too often to go on (raised by the result stream, becomes a UserError)."""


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
            raise FieldError("band", f"{lo:g}-{hi:g} m is above the terrain's top ({top:.1f} m)")


def sensitivity_variants(config: CampaignConfig, phi_max_deg=(30.0, 45.0, 60.0),
                         speeds_mps=(10.0, 15.0)) -> list[CampaignConfig]:
    """The sensitivity study of ``config``: the same campaign (seed, bands, missions) once per
    bank limit and cruise speed, i.e. per turn radius R = v^2 / (g tan phi_max)."""
    import dataclasses

    return [dataclasses.replace(config, phi_max_deg=float(phi), speed_mps=(float(v), float(v)))
            for v in speeds_mps for phi in phi_max_deg]


def run_campaign(config: CampaignConfig | list[CampaignConfig], db: str | os.PathLike, *,
                 terrain: str | None = None, workers: int = 1, dask_address: str | None = None,
                 resume: bool = False, allow_mixed: bool = False, progress: bool = False,
                 sim_timeout_s: float | None = None) -> dict:
    """Run (or resume) a campaign into ``db``; returns metrics per band and run timing.

    ``config`` may be a list of variants of one campaign (:func:`sensitivity_variants`): their
    simulations run together, each stored under its own configuration key.

    ``sim_timeout_s``: S, when a simulation on a local worker counts as hung, judged by its
    worker process's CPU time (user + system, all threads) rather than by wall time: hung once
    it has used S CPU seconds (since it started on its worker: a simulation spinning forever),
    or once its worker has gained less than :data:`MIN_CPU_SHARE` of one CPU over the last S
    wall seconds (a sleep, a deadlock, a blocked read, a stopped process: no progress). A
    worker slowed down by a busy machine still gets its share of a CPU, so it is neither judged
    hung by the second rule nor charged for the wait by the first. CPU time spent compiling
    the numba kernels on a worker's first simulation (tens of seconds with an empty cache)
    counts towards the first rule: S must exceed it plus a simulation's own CPU time. None: no
    limit; with ``workers`` = 1 the simulations still run on one worker process when a limit
    is given, so a hung one can be stopped. See :class:`_Watchdog`.

    Raises
    ------
    UserError
        Bad configuration or database, a database with results but no ``resume``, another
        coordinator running on ``db``, or an unreachable Dask scheduler: nothing is written
        before these checks pass. Also, after saving every simulation it could: workers that
        kept dying (see the module docstring); ``resume`` then continues the campaign.
    """
    if workers < 1:
        raise FieldError("workers", f"must be >= 1, got {workers}")
    if sim_timeout_s is not None and not (1.0 <= sim_timeout_s < float("inf")):
        raise FieldError("sim_timeout", f"must be at least 1 s (a simulation's own CPU time "
                        f"and first-use compilation count against it), got {sim_timeout_s}")
    if sim_timeout_s is not None and dask_address:
        raise FieldError("sim_timeout", "applies to local workers; a Dask cluster keeps its own "
                        "(distributed's task timeouts)")
    configs = [config] if isinstance(config, CampaignConfig) else list(config)
    terrain = None if terrain is None else str(Path(terrain))
    for c in configs:
        check_bands(c, terrain)
    client = _dask_client(dask_address) if dask_address else None
    try:
        with store.CampaignLock(db):
            con = store.open_store(db, configs, allow_mixed, check=resume)
            try:
                return _run(configs, db, con, terrain, workers, client, dask_address, resume,
                            progress, sim_timeout_s)
            finally:
                con.close()
    finally:
        if client is not None:
            client.close()


def _run(configs, db, con, terrain, workers, client, dask_address, resume, progress,
         sim_timeout_s) -> dict:
    done = store.finished(con)
    if done and not resume:
        raise UserError(f"{db}: already holds {len(done)} simulations; pass --resume to "
                        "continue the campaign (or use another --db)")
    todo = [t for c in configs for t in tasks(c, terrain) if t.sim_id not in done]
    config_of = {t.sim_id: t.config for t in todo}
    t0 = time.perf_counter()
    records = []
    given_up: list[str] = []
    bar = _Progress(len(todo), enabled=progress)
    results = _results(todo, workers, client, given_up, sim_timeout_s)
    try:
        for rec in results:
            store.save(con, config_of[rec.sim_id], rec)
            records.append(rec)
            bar.advance()
    except WorkersFailed as exc:
        raise UserError(f"{exc}; {len(done) + len(records)} of {len(done) + len(todo)} "
                        f"simulations are saved in {db}: run again with --resume to finish"
                        ) from None
    finally:
        # a Ctrl-C while a result is being saved leaves the generator suspended, its pool
        # running until the traceback lets go of it: stop the workers now
        results.close()
        bar.close()
    if given_up:
        n = len(given_up)
        who = f"{n} simulations killed their" if n > 1 else "1 simulation killed its"
        raise UserError(f"{who} worker or hung every time (out of memory?): "
                        f"{', '.join(given_up[:5])}"
                        f"{' ...' if len(given_up) > 5 else ''}; the other "
                        f"{len(done) + len(records)} are saved in {db}: run again with "
                        "--resume to retry them")
    wall = time.perf_counter() - t0
    uav_s = sum(r.uavs_flown * r.sim_s for r in records)
    return {"bands": store.band_metrics(con), "simulations_run": len(records),
            "simulations_skipped": len(done), "wall_s": round(wall, 3),
            "sims_per_s": round(len(records) / wall, 4) if wall > 0 else 0.0,
            "uav_s_per_wall_s": round(uav_s / wall, 1) if wall > 0 else 0.0,
            "workers": workers if client is None else f"dask:{dask_address}",
            "campaign": configs[0].key() if len(configs) == 1 else [c.key() for c in configs]}


def _results(todo: list[SimTask], workers: int, client, given_up: list[str],
             sim_timeout_s: float | None = None):
    """Records of ``todo`` as they finish (each exactly once), whatever the backend."""
    if not todo:
        return
    if client is not None:
        yield from _dask_results(todo, client, given_up)
    elif workers == 1 and sim_timeout_s is None:
        for t in todo:
            yield run_simulation(t)
    else:
        yield from _pool_results(todo, workers, given_up, sim_timeout_s)


#: The coordinator wakes at least this often while simulations run [s] (see _pool_batch).
WAKE_S = 0.25

def _pool_results(todo: list[SimTask], workers: int, given_up: list[str],
                  sim_timeout_s: float | None = None):
    """Run ``todo`` on local worker processes, rebuilding the pool whenever a worker dies.

    The simulations in flight when a pool broke become suspects; they are run one at a time
    on a single worker once everything else is done, so a simulation that kills its worker
    is identified (and given up after :data:`MAX_TASK_DEATHS` deaths) while the rest of the
    campaign still finishes. Pools that keep dying before any simulation finishes stop the
    campaign (:data:`MAX_BARREN_BREAKS`).
    """
    queue = {t.sim_id: t for t in todo}  # unfinished, in submission order
    strikes: Counter[str] = Counter()  # pool deaths while the simulation was in flight
    deaths: Counter[str] = Counter()  # ... while it ran alone
    barren = 0
    while queue:
        batch = [t for s, t in queue.items() if not strikes[s]]
        alone = not batch  # only suspects left
        batch = batch or list(queue.values())
        width = 1 if alone else min(workers, len(batch))
        finished, how = yield from _pool_batch(batch, width, alone, sim_timeout_s)
        for s in finished:
            del queue[s]
        if how is None:
            continue
        barren = 0 if finished else barren + 1
        left = [t for t in batch if t.sim_id in queue]
        if alone:  # exactly one was running: the culprit
            culprit = left[0].sim_id
            deaths[culprit] += 1
            if deaths[culprit] >= MAX_TASK_DEATHS:
                given_up.append(culprit)
                del queue[culprit]
        else:  # the running ones are the oldest unfinished (FIFO), give or take one
            strikes.update(t.sim_id for t in left[:width + 1])
        if barren >= MAX_BARREN_BREAKS:
            raise WorkersFailed(f"worker processes died {barren} times in a row without "
                                f"finishing a simulation ({how}; out of memory? try fewer "
                                "--workers)")
        log.warning("montecarlo: a worker process was lost (%s); %d simulations left, %d of them "
                    "to be run one at a time", how, len(queue), sum(strikes[s] > 0 for s in queue))


def _pool_batch(batch: list[SimTask], width: int, alone: bool,
                sim_timeout_s: float | None = None):
    """Run ``batch`` on a new pool of ``width`` workers (``alone``: one task at a time).

    Yields records as they finish; returns (ids finished, None) or, when a worker died or a
    simulation hung (``sim_timeout_s``, see :class:`_Watchdog`; its pool is then stopped), (ids
    finished before, what happened).
    """
    watch = None if sim_timeout_s is None else _Watchdog(sim_timeout_s)
    pool = ProcessPoolExecutor(max_workers=width, initializer=_worker_init,
                               initargs=(None if watch is None else watch.sender,))
    finished: set[str] = set()
    clean = False
    try:
        for group in ([t] for t in batch) if alone else [batch]:
            futures = {pool.submit(_run_reporting, run_simulation, t): t for t in group}
            pending = set(futures)
            broken = None
            while pending and broken is None:
                # never an untimed wait: the kernel may deliver Ctrl-C to one of the pool's
                # threads, and the main thread raises it only when it next runs Python
                done, pending = wait(pending, timeout=WAKE_S if watch is None else
                                     min(watch.poll_s, WAKE_S), return_when=FIRST_COMPLETED)
                for fut in done:
                    try:
                        rec = fut.result()
                    except BrokenProcessPool:
                        broken = _deaths(pool)
                        break
                    finished.add(rec.sim_id)
                    if watch is not None:
                        watch.finished(rec.sim_id)
                    yield rec
                if broken is None and watch is not None:
                    broken = watch.hung()
            if broken is not None:
                for fut, t in futures.items():  # results that came in before it broke are good
                    if t.sim_id not in finished and fut.done() and not fut.cancelled() and \
                            fut.exception() is None:
                        finished.add(t.sim_id)
                        yield fut.result()
                return finished, broken
        clean = True
        return finished, None
    finally:
        _stop(pool, clean)
        if watch is not None:
            watch.close()


def _cpu_s(proc: psutil.Process) -> float:
    """CPU seconds a process has used so far (user + system, all its threads)."""
    t = proc.cpu_times()
    return t.user + t.system


class _Watchdog:
    """Tells, from the coordinator, when a simulation on a pool's workers hangs.

    Each worker announces every simulation it starts (sim id, pid, monotonic time and its own
    CPU time then) on :attr:`sender`; :meth:`hung` then reads every running simulation's
    worker CPU time (``/proc/<pid>/stat`` through psutil) and calls the simulation hung when

    * it has used ``limit_s`` CPU seconds since it started (it computes without end), or
    * its worker gained less than ``MIN_CPU_SHARE * w`` CPU seconds over the last
      ``w >= limit_s`` wall seconds (it waits without end: asleep, deadlocked, blocked, stopped).

    Wall time alone never decides: a worker that is computing, compiling kernels or starved by
    a busy machine keeps gaining CPU time (a runnable process gets its fair share, e.g. about
    half a core next to one busy process on one core, and far more than 0.1 % next to a
    thousand of them), while an idle one gains almost none (its parent-watch thread wakes
    twice a second for microseconds).
    """

    def __init__(self, limit_s: float) -> None:
        self.limit_s = limit_s
        self.poll_s = min(0.5, limit_s / 4)
        self._receiver, self.sender = multiprocessing.Pipe(duplex=False)
        # sim id -> (worker, its CPU s at the start, [(monotonic s, worker CPU s), ...])
        self._running: dict[str, tuple[psutil.Process, float, list[tuple[float, float]]]] = {}

    def finished(self, sim_id: str) -> None:
        self._running.pop(sim_id, None)

    def hung(self) -> str | None:
        """Why a running simulation counts as hung, or None."""
        while self._receiver.poll():
            sim_id, pid, t0, cpu0 = self._receiver.recv()
            for other, (proc, *_) in list(self._running.items()):
                if proc.pid == pid:  # that worker is done with what it ran before
                    del self._running[other]
            try:
                self._running[sim_id] = (psutil.Process(pid), cpu0, [(t0, cpu0)])
            except psutil.NoSuchProcess:  # died already: the pool reports that
                pass
        now = time.monotonic()
        for sim_id, (proc, cpu0, samples) in self._running.items():
            try:
                cpu = _cpu_s(proc)
            except psutil.Error:  # gone: the pool reports that
                continue
            if cpu - cpu0 >= self.limit_s:
                return (f"simulation {sim_id} hung: it used {cpu - cpu0:.1f} CPU s "
                        f"(--sim-timeout {self.limit_s:g})")
            # the newest sample at least limit_s old starts the window
            while len(samples) > 1 and now - samples[1][0] >= self.limit_s:
                samples.pop(0)
            t_then, cpu_then = samples[0]
            if now - t_then >= self.limit_s and cpu - cpu_then < MIN_CPU_SHARE * (now - t_then):
                return (f"simulation {sim_id} hung: no progress, its worker used "
                        f"{cpu - cpu_then:.3f} CPU s in {now - t_then:.1f} s "
                        f"(--sim-timeout {self.limit_s:g})")
            samples.append((now, cpu))
        return None

    def close(self) -> None:
        self._receiver.close()
        self.sender.close()


_progress: multiprocessing.connection.Connection | None = None  # in a worker: see _Watchdog


def _run_reporting(run, task: SimTask):
    """In a worker: announce ``task`` to the coordinator's :class:`_Watchdog`, then run it."""
    if _progress is not None:  # one small write (< PIPE_BUF): atomic among the workers
        _progress.send((task.sim_id, os.getpid(), time.monotonic(), _cpu_s(psutil.Process())))
    return run(task)


def _deaths(pool: ProcessPoolExecutor) -> str:
    """How the pool's workers ended, e.g. "killed by SIGKILL" (best effort)."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    for p in procs:  # the pool may see its pipe close before the dead worker can be reaped
        p.join(timeout=2.0)
    codes = [p.exitcode for p in procs]
    codes = [c for c in codes if c not in (None, 0, -signal.SIGTERM)]  # SIGTERM: the pool's own
    if not codes:
        return "terminated abruptly"
    if codes[0] > 0:
        return f"exit status {codes[0]}"
    try:
        return f"killed by {signal.Signals(-codes[0]).name}"
    except ValueError:
        return f"killed by signal {-codes[0]}"


def _stop(pool: ProcessPoolExecutor, clean: bool) -> None:
    """Shut a pool down: wait for it when its work is done, else stop its workers now."""
    if clean:
        pool.shutdown(wait=True)
        return
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        if p.is_alive():
            p.terminate()
    for p in procs:
        p.join(timeout=5.0)


def _worker_init(progress: multiprocessing.connection.Connection | None = None) -> None:
    """In each pool worker: leave Ctrl-C to the coordinator, exit when it dies, and keep the
    connection on which to announce each simulation started (``progress``, or None)."""
    global _progress
    _progress = progress
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent = os.getppid()  # the coordinator (with forkserver: the server, which dies with it)
    if parent == 1:
        os._exit(1)
    threading.Thread(target=_exit_with_parent, args=(parent,), daemon=True,
                     name="skylane-parent-watch").start()


def _exit_with_parent(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(0.5)
    os._exit(1)  # orphaned: nobody is left to read the result


def _dask_results(todo: list[SimTask], client, given_up: list[str]):
    """Run ``todo`` on a Dask cluster; tasks that keep killing workers are given up."""
    from distributed import as_completed as dask_completed
    from distributed.scheduler import KilledWorker

    futures = {client.submit(run_simulation, t, pure=False): t for t in todo}
    pending = set(futures)
    try:
        for fut in dask_completed(list(futures)):
            pending.discard(fut)
            try:
                rec = fut.result()
            except KilledWorker:
                given_up.append(futures[fut].sim_id)
                continue
            except CancelledError as exc:  # e.g. the scheduler died
                why = (str(exc).strip().splitlines() or ["cancelled"])[0]
                raise WorkersFailed(f"the Dask cluster dropped the campaign ({why})") from None
            finally:
                fut.release()  # the record is here now: free the cluster's copy
            yield rec
    finally:
        if pending:  # stopped early (error, Ctrl-C): the cluster need not finish them
            client.cancel(list(pending))


def _dask_client(address: str):
    try:
        from distributed import Client

        return Client(address, timeout="10s")
    except (OSError, TimeoutError, ValueError) as exc:  # ValueError: a malformed address
        raise FieldError("dask", f"cannot reach the Dask scheduler at {address} ({exc})") \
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

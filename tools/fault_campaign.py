"""Fault campaign: SIGKILL a Monte Carlo campaign again and again, resume, compare.

    python tools/fault_campaign.py --kills 20 --seed 1
    python tools/fault_campaign.py --kills 10 --seed 2 --backend dask --sims 6

First an uninterrupted reference campaign is run (``skylane montecarlo`` as a subprocess, via
``python -m companion.cli``). Then the same campaign is run into a fresh database with
``--resume`` and, until ``--kills`` kills are done, one of these faults is injected at a random
moment (seeded by ``--seed``):

* ``coordinator``: SIGKILL the coordinator at a random time (starting up, planning, saving...);
* ``mid-write``: SIGKILL the coordinator inside a save transaction, after uncommitted pages were
  forced out to the WAL file (this script's ``child`` mode pauses the k-th save there);
* ``worker``: SIGKILL one worker process (a local pool worker, or a Dask LocalCluster worker
  with ``--backend dask``); the coordinator must carry on by itself.

After each coordinator kill: ``PRAGMA integrity_check`` must say ok, and every worker of the
dead coordinator must exit by itself within a few seconds (no orphans). A killed coordinator is
simply started again with ``--resume``. When a campaign completes, its database is compared
with the reference (per simulation, keyed by band/mode/index, all tables, wall times excepted)
and another round starts in a new database, so any number of kills can be applied.

The last line of stdout is a JSON summary; the exit status is 0 when no result was lost,
duplicated or changed, no database was damaged and no process was orphaned.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sqlite3
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
PAUSE_ENV = "SKYLANE_FAULT_PAUSE_AT"  # child mode: pause inside the k-th save (1-based)
MARKER_ENV = "SKYLANE_FAULT_MARKER"  # ... after writing this file


# -- child mode: the real CLI, with a save that can stop half-way ---------------------------------


def child(argv: list[str]) -> int:
    """``skylane montecarlo ARGV`` whose k-th save stops inside its transaction (then waits to
    be killed) once uncommitted pages are on disk, in the WAL file."""
    from companion.cli import main
    from simulator.campaign import store

    pause_at = int(os.environ.get(PAUSE_ENV, "0"))
    marker = os.environ.get(MARKER_ENV)
    real_save = store.save
    calls = [0]

    class Pausing:
        """A connection whose transaction stops after the simulation's rows are written."""

        def __init__(self, con: sqlite3.Connection, wal: Path) -> None:
            self.con, self.wal = con, wal

        def __enter__(self):
            return self.con.__enter__()

        def __exit__(self, *exc):
            return self.con.__exit__(*exc)

        def execute(self, *a):
            return self.con.execute(*a)

        def executemany(self, sql, rows):
            out = self.con.executemany(sql, rows)
            if "INTO uavs" in sql:
                before = self.wal.stat().st_size if self.wal.exists() else 0
                self.con.execute("PRAGMA cache_size=1")
                for table in ("simulations", "uavs", "los_events", "snapshots"):
                    self.con.execute(f"SELECT * FROM {table}").fetchall()  # forces a spill
                after = self.wal.stat().st_size if self.wal.exists() else 0
                Path(marker).write_text(json.dumps({"wal_before": before, "wal_after": after}))
                while True:
                    time.sleep(60)  # until SIGKILL
            return out

    def save(con, config, rec):
        calls[0] += 1
        if calls[0] == pause_at and marker:
            db = con.execute("PRAGMA database_list").fetchone()[2]
            return real_save(Pausing(con, Path(db + "-wal")), config, rec)
        return real_save(con, config, rec)

    store.save = save
    return main(["montecarlo", *argv])


# -- database comparison ----------------------------------------------------------------------


def load(db: Path) -> dict:
    """Per table, a Counter of rows (wall_s left out), plus integrity and per-sim keys."""
    con = sqlite3.connect(db)
    try:
        out = {"integrity": con.execute("PRAGMA integrity_check").fetchone()[0]}
        cols = [r[1] for r in con.execute("PRAGMA table_info(simulations)") if r[1] != "wall_s"]
        out["simulations"] = Counter(con.execute(f"SELECT {', '.join(cols)} FROM simulations"))
        for table in ("uavs", "los_events", "terrain_events", "snapshots"):
            out[table] = Counter(con.execute(f"SELECT * FROM {table}"))
        out["campaign"] = Counter(con.execute("SELECT * FROM campaign"))
    finally:
        con.close()
    return out


def compare(ref: dict, got: dict) -> dict:
    """Results lost, duplicated, changed or extra in ``got`` relative to ``ref``."""
    ref_ids = {r[0] for r in ref["simulations"]}
    got_ids = Counter(r[0] for r in got["simulations"].elements())
    lost = ref_ids - set(got_ids)
    extra = set(got_ids) - ref_ids
    duplicated = sum(n - 1 for n in got_ids.values() if n > 1)
    changed = set()
    for table in ("simulations", "uavs", "los_events", "terrain_events", "snapshots"):
        surplus, missing = got[table] - ref[table], ref[table] - got[table]
        duplicated += sum(n for row, n in surplus.items() if row in ref[table])
        changed |= {row[0] for row in list(surplus) + list(missing)
                    if row[0] in ref_ids and row[0] in got_ids and row not in ref[table]}
        changed |= {row[0] for row in missing if row[0] in got_ids}
    return {"lost": len(lost), "duplicated": duplicated, "changed": len(changed - lost),
            "extra": len(extra), "campaign_rows_equal": got["campaign"] == ref["campaign"]}


# -- the fault loop ---------------------------------------------------------------------------


def _children(pid: int) -> list:
    import psutil

    try:
        return psutil.Process(pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []


def _count(db: Path) -> int:
    if not db.exists():
        return 0
    con = sqlite3.connect(db, timeout=30)
    try:
        return con.execute("SELECT COUNT(*) FROM simulations").fetchone()[0]
    except sqlite3.OperationalError:  # no table yet
        return 0
    finally:
        con.close()


class Fleet:
    """Backend handle: Dask LocalCluster (or nothing for the local pool) and worker lookup."""

    def __init__(self, backend: str, workers: int) -> None:
        self.backend, self.cluster, self.client = backend, None, None
        if backend == "dask":
            from distributed import Client, LocalCluster

            self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                        dashboard_address=None)
            self.client = Client(self.cluster)

    def flags(self, workers: int) -> list[str]:
        if self.backend == "dask":
            return ["--dask", self.cluster.scheduler_address]
        return ["--workers", str(workers)]

    def worker_pids(self, coordinator: int) -> list[int]:
        if self.backend == "dask":
            return sorted(self.client.run(os.getpid).values())
        return [p.pid for p in _children(coordinator)
                if "resource_tracker" not in " ".join(_cmdline(p))]

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
            self.cluster.close()


def _alive(p) -> bool:
    import psutil

    try:
        return p.is_running() and p.status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def _cmdline(p) -> list[str]:
    try:
        return p.cmdline()
    except Exception:  # gone already
        return []


def run(args: argparse.Namespace) -> dict:
    """The whole fault campaign (see the module docstring); its JSON summary."""
    campaign = _FaultCampaign(args)
    t_start = time.perf_counter()
    try:
        campaign.run_reference()
        while campaign.stats["kills"] < args.kills:
            campaign.inject_fault()
        campaign.finish()
    finally:
        campaign.fleet.close()
    return campaign.summary(time.perf_counter() - t_start)


class _FaultCampaign:
    """One run of this script: the reference campaign, then rounds of the same campaign into
    fresh databases (``round<N>.sqlite``), each resumed after every kill until complete."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.rng = np.random.default_rng(args.seed)
        self.work = Path(args.workdir or tempfile.mkdtemp(prefix="skylane-faults-"))
        self.work.mkdir(parents=True, exist_ok=True)
        for old in [*self.work.glob("reference.sqlite*"), *self.work.glob("round*.sqlite*")]:
            old.unlink()  # databases of an earlier run of this script
        self.mc = ["--sims", str(args.sims), "--uavs", str(args.uavs), "--seed",
                   str(args.campaign_seed), "--mode", args.mode, "--json"]
        for band in args.band:
            self.mc += ["--band", band]
        self.fleet = Fleet(args.backend, args.workers)
        self.mc += self.fleet.flags(args.workers)
        self.stats = Counter()
        self.problems: list[str] = []
        self.rounds = 0
        self.db = self.work / "round0.sqlite"  # the round being run
        self.proc = None  # its coordinator, while one runs

    # -- the reference, and the coordinators of the rounds ---------------------------------------

    def run_reference(self) -> None:
        """The uninterrupted campaign, and the times the fault schedule is scaled by: start-up
        (a resume with nothing to do) and one simulation."""
        ref_db = self.work / "reference.sqlite"
        t0 = time.perf_counter()
        subprocess.run(_cli(*self.mc, "--db", str(ref_db)), check=True, capture_output=True,
                       timeout=3600)
        t_ref = time.perf_counter() - t0
        t0 = time.perf_counter()
        subprocess.run(_cli(*self.mc, "--db", str(ref_db), "--resume"), check=True,
                       capture_output=True, timeout=600)
        self.t_boot = time.perf_counter() - t0
        self.reference = load(ref_db)
        self.n_total = sum(self.reference["simulations"].values())
        self.per_sim = max(0.05, (t_ref - self.t_boot) / self.n_total)
        print(f"reference: {self.n_total} simulations in {t_ref:.1f} s (start-up "
              f"{self.t_boot:.1f} s, {self.per_sim:.2f} s per simulation)", flush=True)

    def start(self, pause_at: int = 0) -> subprocess.Popen:
        """A coordinator resuming the current round (in child mode, pausing inside its
        ``pause_at``-th save)."""
        env = dict(os.environ)
        marker = self.work / "paused.json"
        marker.unlink(missing_ok=True)
        if pause_at:
            env[PAUSE_ENV], env[MARKER_ENV] = str(pause_at), str(marker)
            cmd = [sys.executable, str(Path(__file__).resolve()), "child", *self.mc]
        else:
            cmd = _cli(*self.mc)
        self.stats["coordinator_starts"] += 1
        # a round's first coordinator starts the campaign: --resume refuses a database that
        # does not exist yet (the montecarlo command's rule)
        resume = ["--resume"] if self.db.is_file() else []
        with open(self.work / "coordinator.err", "w") as err:
            return subprocess.Popen([*cmd, "--db", str(self.db), *resume], env=env, cwd=REPO,
                                    stdout=subprocess.DEVNULL, stderr=err)

    def finished(self, p: subprocess.Popen) -> None:
        """A coordinator ended by itself: a round is complete (or it gave up)."""
        err = (self.work / "coordinator.err").read_text()
        if p.returncode != 0:
            self.stats["coordinator_errors"] += 1
            last = (err.strip().splitlines() or ["?"])[-1]
            print(f"  coordinator exited {p.returncode}: {last}", flush=True)
            return  # resumed next
        verdict = compare(self.reference, load(self.db))
        self.rounds += 1
        for k in ("lost", "duplicated", "changed", "extra"):
            self.stats[f"results_{k}"] += verdict[k]
        if not verdict["campaign_rows_equal"]:
            self.problems.append(f"{self.db.name}: campaign row differs")
        print(f"  round {self.rounds} complete: {json.dumps(verdict)}", flush=True)
        self.db = self.work / f"round{self.rounds}.sqlite"

    def kill_coordinator(self, p: subprocess.Popen, kind: str) -> None:
        """SIGKILL it; then the database must pass its integrity check and every worker of
        the dead coordinator must exit by itself within 10 s (else it counts as an orphan)."""
        kids = _children(p.pid)
        os.kill(p.pid, signal.SIGKILL)
        p.wait()
        self.stats["kills"] += 1
        self.stats[f"{kind}_kills"] += 1
        if self.db.exists():
            con = sqlite3.connect(self.db, timeout=30)
            ok = con.execute("PRAGMA integrity_check").fetchone()[0]
            con.close()
            if ok != "ok":
                self.stats["integrity_failures"] += 1
                self.problems.append(f"{self.db.name} after kill {self.stats['kills']}: {ok}")
        deadline = time.time() + 10
        alive = kids
        while alive and time.time() < deadline:
            time.sleep(0.2)
            alive = [k for k in alive if _alive(k)]
        if alive:
            self.stats["orphan_processes"] += len(alive)
            self.problems.append(f"orphans after kill {self.stats['kills']}: "
                                 f"{[k.pid for k in alive]}")
            for k in alive:
                k.kill()

    # -- the faults ------------------------------------------------------------------------------

    def inject_fault(self) -> None:
        """One fault of a kind drawn at random (a round that completed meanwhile is checked
        first); the seeded schedule draws in the same order whatever happens."""
        if self.proc is not None and self.proc.poll() is not None:
            self.finished(self.proc)
            self.proc = None
        kinds = ["coordinator", "mid-write"] + (["worker"] if self.args.workers > 1 or
                                                self.args.backend == "dask" else [])
        kind = str(self.rng.choice(kinds, p=_weights(kinds)))
        if kind == "mid-write" and self.proc is not None:
            kind = "coordinator"  # one is running already (a worker was killed)
        before = _count(self.db)
        if kind == "mid-write":
            remaining = self.n_total - before
            if remaining >= 1:
                self._kill_mid_write(before, remaining)
                return
            kind = "coordinator"
        self._kill_at_random_moment(kind, before)

    def _kill_mid_write(self, before: int, remaining: int) -> None:
        """A coordinator paused inside one of its next saves (uncommitted pages in the WAL),
        killed there: exactly the saves before it must be stored."""
        k = int(self.rng.integers(1, min(3, remaining) + 1))
        self.proc = self.start(pause_at=k)
        marker = self.work / "paused.json"
        deadline = time.time() + 600
        while not marker.exists() and self.proc.poll() is None and time.time() < deadline:
            time.sleep(0.05)
        if not marker.exists():
            self.problems.append(f"mid-write pause at save {k} never reached")
            if self.proc.poll() is None:
                self.kill_coordinator(self.proc, "coordinator")
            else:
                self.finished(self.proc)
            self.proc = None
            return
        time.sleep(0.05)
        spill = json.loads(marker.read_text())
        self.stats["mid_write_uncommitted_on_disk"] += spill["wal_after"] > spill["wal_before"]
        self.kill_coordinator(self.proc, "mid_write")
        self.proc = None
        after = _count(self.db)
        if after != before + k - 1:
            self.problems.append(f"mid-write kill: {after} stored, expected {before + k - 1}")
        print(f"kill {self.stats['kills']}: mid-write in save {k}: {after} stored", flush=True)

    def _kill_at_random_moment(self, kind: str, before: int) -> None:
        """Kill the coordinator or one worker after 0-3 more saves, then a random part of a
        simulation's time (0 saves: anywhere in start-up, before the first result)."""
        if self.proc is None:
            self.proc = self.start()
        saves = int(self.rng.integers(0, 4))
        t0 = time.time()
        while _count(self.db) < before + saves and self.proc.poll() is None:
            time.sleep(0.05)
        delay = float(self.rng.uniform(0, self.t_boot + self.per_sim if saves == 0
                                       else 2 * self.per_sim))
        t_wait = time.time() + delay
        while time.time() < t_wait and self.proc.poll() is None:
            time.sleep(0.02)
        delay = time.time() - t0
        if self.proc.poll() is not None:
            self.stats["campaign_done_before_kill"] += 1
            return
        if kind == "coordinator":
            self.kill_coordinator(self.proc, "coordinator")
            self.proc = None
            print(f"kill {self.stats['kills']}: coordinator after {delay:.1f} s: "
                  f"{_count(self.db)} stored", flush=True)
            return
        pids = self.fleet.worker_pids(self.proc.pid)
        if not pids:
            return
        victim = int(self.rng.choice(pids))
        try:
            os.kill(victim, signal.SIGKILL)
        except ProcessLookupError:
            return
        self.stats["kills"] += 1
        self.stats["worker_kills"] += 1
        print(f"kill {self.stats['kills']}: worker {victim} after {delay:.1f} s: "
              f"{_count(self.db)} stored", flush=True)

    # -- the end ---------------------------------------------------------------------------------

    def finish(self) -> None:
        """Finish the last round without faults, and check a further resume has nothing to
        do."""
        if self.proc is None and self.db.exists():
            self.proc = self.start()
        while self.proc is not None:
            self.proc.wait(timeout=3600)
            self.finished(self.proc)
            self.proc = self.start() if self.proc.returncode != 0 and \
                self.stats["coordinator_errors"] < 10 else None
        last = self.work / f"round{max(self.rounds - 1, 0)}.sqlite"
        again = subprocess.run(_cli(*self.mc, "--db", str(last), "--resume"),
                               capture_output=True, text=True, timeout=600)
        rerun = json.loads(again.stdout.strip().splitlines()[-1])["simulations_run"]
        if rerun:
            self.problems.append(f"a resume of the finished {last.name} ran {rerun} simulations")

    def summary(self, wall_s: float) -> dict:
        """The JSON summary; ``ok`` when no result was lost, duplicated, changed or extra and
        nothing else went wrong."""
        stats, args = self.stats, self.args
        ok = not self.problems and all(stats[f"results_{k}"] == 0 for k in
                                       ("lost", "duplicated", "changed", "extra"))
        return {
            "ok": ok, "backend": args.backend, "workers": args.workers, "seed": args.seed,
            "kills_survived": stats["kills"], "coordinator_kills": stats["coordinator_kills"],
            "mid_write_kills": stats["mid_write_kills"],
            "mid_write_uncommitted_on_disk": stats["mid_write_uncommitted_on_disk"],
            "worker_kills": stats["worker_kills"],
            "coordinator_starts": stats["coordinator_starts"],
            "coordinator_errors": stats["coordinator_errors"], "rounds_completed": self.rounds,
            "simulations_per_round": self.n_total, "results_lost": stats["results_lost"],
            "results_duplicated": stats["results_duplicated"],
            "results_changed": stats["results_changed"], "results_extra": stats["results_extra"],
            "integrity_failures": stats["integrity_failures"],
            "orphan_processes": stats["orphan_processes"], "problems": self.problems,
            "wall_s": round(wall_s, 1), "workdir": str(self.work),
        }


def _weights(kinds: list[str]) -> list[float]:
    w = {"coordinator": 0.45, "mid-write": 0.25, "worker": 0.30}
    total = sum(w[k] for k in kinds)
    return [w[k] / total for k in kinds]


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "companion.cli", "montecarlo", *args]


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["child"]:
        return child(argv[1:])
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kills", type=int, default=20, help="faults to inject (default 20)")
    ap.add_argument("--seed", type=int, default=1, help="seed of the fault schedule")
    ap.add_argument("--backend", choices=("pool", "dask"), default="pool")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--sims", type=int, default=8, help="simulations per band and mode")
    ap.add_argument("--uavs", type=int, default=10)
    ap.add_argument("--band", action="append", default=None,
                    help="LO-HI, repeatable (default 40-50 100-110)")
    ap.add_argument("--mode", default="both")
    ap.add_argument("--campaign-seed", type=int, default=5)
    ap.add_argument("--workdir", default=None, help="keep databases here (default: a temp dir)")
    args = ap.parse_args(argv)
    args.band = args.band or ["40-50", "100-110"]
    summary = run(args)
    print(json.dumps(summary))
    return 0 if summary["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())

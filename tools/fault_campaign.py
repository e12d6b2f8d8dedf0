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
    rng = np.random.default_rng(args.seed)
    work = Path(args.workdir or tempfile.mkdtemp(prefix="skylane-faults-"))
    work.mkdir(parents=True, exist_ok=True)
    for old in [*work.glob("reference.sqlite*"), *work.glob("round*.sqlite*")]:
        old.unlink()  # databases of an earlier run of this script
    mc = ["--sims", str(args.sims), "--uavs", str(args.uavs), "--seed", str(args.campaign_seed),
          "--mode", args.mode, "--json"]
    for band in args.band:
        mc += ["--band", band]
    fleet = Fleet(args.backend, args.workers)
    stats = Counter()
    problems: list[str] = []
    t_start = time.perf_counter()
    try:
        mc += fleet.flags(args.workers)
        ref_db = work / "reference.sqlite"
        t0 = time.perf_counter()
        subprocess.run(_cli(*mc, "--db", str(ref_db)), check=True, capture_output=True,
                       timeout=3600)
        t_ref = time.perf_counter() - t0
        t0 = time.perf_counter()
        subprocess.run(_cli(*mc, "--db", str(ref_db), "--resume"), check=True,
                       capture_output=True, timeout=600)
        t_boot = time.perf_counter() - t0
        reference = load(ref_db)
        n_total = sum(reference["simulations"].values())
        per_sim = max(0.05, (t_ref - t_boot) / n_total)
        print(f"reference: {n_total} simulations in {t_ref:.1f} s (start-up {t_boot:.1f} s, "
              f"{per_sim:.2f} s per simulation)", flush=True)

        rounds = 0
        db = work / "round0.sqlite"
        proc = None

        def start(pause_at: int = 0):
            env = dict(os.environ)
            marker = work / "paused.json"
            marker.unlink(missing_ok=True)
            if pause_at:
                env[PAUSE_ENV], env[MARKER_ENV] = str(pause_at), str(marker)
                cmd = [sys.executable, str(Path(__file__).resolve()), "child", *mc]
            else:
                cmd = _cli(*mc)
            stats["coordinator_starts"] += 1
            with open(work / "coordinator.err", "w") as err:
                return subprocess.Popen([*cmd, "--db", str(db), "--resume"], env=env, cwd=REPO,
                                        stdout=subprocess.DEVNULL, stderr=err)

        def finished(p) -> None:
            """A coordinator ended by itself: a round is complete (or it gave up)."""
            nonlocal db, rounds
            err = (work / "coordinator.err").read_text()
            if p.returncode != 0:
                stats["coordinator_errors"] += 1
                last = (err.strip().splitlines() or ["?"])[-1]
                print(f"  coordinator exited {p.returncode}: {last}", flush=True)
                return  # resumed next
            verdict = compare(reference, load(db))
            rounds += 1
            for k in ("lost", "duplicated", "changed", "extra"):
                stats[f"results_{k}"] += verdict[k]
            if not verdict["campaign_rows_equal"]:
                problems.append(f"{db.name}: campaign row differs")
            print(f"  round {rounds} complete: {json.dumps(verdict)}", flush=True)
            db = work / f"round{rounds}.sqlite"

        def kill_coordinator(p, kind: str) -> None:
            kids = _children(p.pid)
            os.kill(p.pid, signal.SIGKILL)
            p.wait()
            stats["kills"] += 1
            stats[f"{kind}_kills"] += 1
            if db.exists():
                con = sqlite3.connect(db, timeout=30)
                ok = con.execute("PRAGMA integrity_check").fetchone()[0]
                con.close()
                if ok != "ok":
                    stats["integrity_failures"] += 1
                    problems.append(f"{db.name} after kill {stats['kills']}: {ok}")
            deadline = time.time() + 10
            alive = kids
            while alive and time.time() < deadline:
                time.sleep(0.2)
                alive = [k for k in alive if _alive(k)]
            if alive:
                stats["orphan_processes"] += len(alive)
                problems.append(f"orphans after kill {stats['kills']}: {[k.pid for k in alive]}")
                for k in alive:
                    k.kill()

        while stats["kills"] < args.kills:
            if proc is not None and proc.poll() is not None:
                finished(proc)
                proc = None
            kinds = ["coordinator", "mid-write"] + (["worker"] if args.workers > 1 or
                                                    args.backend == "dask" else [])
            kind = str(rng.choice(kinds, p=_weights(kinds)))
            if kind == "mid-write" and proc is not None:
                kind = "coordinator"  # one is running already (a worker was killed)
            before = _count(db)
            if kind == "mid-write":
                remaining = n_total - before
                if remaining < 1:
                    kind = "coordinator"
                else:
                    k = int(rng.integers(1, min(3, remaining) + 1))
                    proc = start(pause_at=k)
                    marker = work / "paused.json"
                    deadline = time.time() + 600
                    while not marker.exists() and proc.poll() is None and \
                            time.time() < deadline:
                        time.sleep(0.05)
                    if not marker.exists():
                        problems.append(f"mid-write pause at save {k} never reached")
                        if proc.poll() is None:
                            kill_coordinator(proc, "coordinator")
                        else:
                            finished(proc)
                        proc = None
                        continue
                    time.sleep(0.05)
                    spill = json.loads(marker.read_text())
                    stats["mid_write_uncommitted_on_disk"] += spill["wal_after"] > \
                        spill["wal_before"]
                    kill_coordinator(proc, "mid_write")
                    proc = None
                    after = _count(db)
                    if after != before + k - 1:
                        problems.append(f"mid-write kill: {after} stored, expected "
                                        f"{before + k - 1}")
                    print(f"kill {stats['kills']}: mid-write in save {k}: {after} stored",
                          flush=True)
                    continue
            if proc is None:
                proc = start()
            # a random moment: after 0-3 more saves, then a random part of a simulation's time
            # (0 saves: anywhere in start-up, before the first result)
            saves = int(rng.integers(0, 4))
            t0 = time.time()
            while _count(db) < before + saves and proc.poll() is None:
                time.sleep(0.05)
            delay = float(rng.uniform(0, t_boot + per_sim if saves == 0 else 2 * per_sim))
            t_wait = time.time() + delay
            while time.time() < t_wait and proc.poll() is None:
                time.sleep(0.02)
            delay = time.time() - t0
            if proc.poll() is not None:
                stats["campaign_done_before_kill"] += 1
                continue
            if kind == "coordinator":
                kill_coordinator(proc, "coordinator")
                proc = None
                print(f"kill {stats['kills']}: coordinator after {delay:.1f} s: "
                      f"{_count(db)} stored", flush=True)
            else:
                pids = fleet.worker_pids(proc.pid)
                if not pids:
                    continue
                victim = int(rng.choice(pids))
                try:
                    os.kill(victim, signal.SIGKILL)
                except ProcessLookupError:
                    continue
                stats["kills"] += 1
                stats["worker_kills"] += 1
                print(f"kill {stats['kills']}: worker {victim} after {delay:.1f} s: "
                      f"{_count(db)} stored", flush=True)

        # finish the last round without faults, and check a further resume has nothing to do
        if proc is None and db.exists():
            proc = start()
        while proc is not None:
            proc.wait(timeout=3600)
            finished(proc)
            proc = start() if proc.returncode != 0 and stats["coordinator_errors"] < 10 else None
        last = work / f"round{max(rounds - 1, 0)}.sqlite"
        again = subprocess.run(_cli(*mc, "--db", str(last), "--resume"), capture_output=True,
                               text=True, timeout=600)
        rerun = json.loads(again.stdout.strip().splitlines()[-1])["simulations_run"]
        if rerun:
            problems.append(f"a resume of the finished {last.name} ran {rerun} simulations")
    finally:
        fleet.close()
    ok = not problems and all(stats[f"results_{k}"] == 0 for k in
                              ("lost", "duplicated", "changed", "extra"))
    return {
        "ok": ok, "backend": args.backend, "workers": args.workers, "seed": args.seed,
        "kills_survived": stats["kills"], "coordinator_kills": stats["coordinator_kills"],
        "mid_write_kills": stats["mid_write_kills"],
        "mid_write_uncommitted_on_disk": stats["mid_write_uncommitted_on_disk"],
        "worker_kills": stats["worker_kills"], "coordinator_starts": stats["coordinator_starts"],
        "coordinator_errors": stats["coordinator_errors"], "rounds_completed": rounds,
        "simulations_per_round": n_total, "results_lost": stats["results_lost"],
        "results_duplicated": stats["results_duplicated"],
        "results_changed": stats["results_changed"], "results_extra": stats["results_extra"],
        "integrity_failures": stats["integrity_failures"],
        "orphan_processes": stats["orphan_processes"], "problems": problems,
        "wall_s": round(time.perf_counter() - t_start, 1), "workdir": str(work),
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

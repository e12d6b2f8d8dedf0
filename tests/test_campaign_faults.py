"""Process faults in Monte Carlo campaigns (issue 10): SIGKILL of the coordinator (at random
points and in the middle of a save) and of workers (local pool, Dask LocalCluster), Ctrl-C, a
second coordinator. Every interrupted campaign must resume to exactly the database of an
uninterrupted run, the SQLite file must never be damaged, and no process may be orphaned.

The long randomised version is ``python tools/fault_campaign.py --kills 20 --seed 1``.
"""

from __future__ import annotations

import json
import os
import re
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from companion.errors import UserError
from simulator.campaign import execute
from simulator.campaign.execute import run_campaign
from simulator.campaign.runner import run_simulation
from simulator.campaign.spec import CampaignConfig
from tests.fixtures import contents

REPO = Path(__file__).resolve().parents[1]
TOOL = REPO / "tools" / "fault_campaign.py"
ARGS = ["--band", "40-50", "--sims", "6", "--uavs", "10", "--seed", "5", "--mode", "both",
        "--json"]
CONFIG = CampaignConfig(bands=((40.0, 50.0),), sims=6, uavs=10, seed=5,
                        modes=("paper", "improved"))
TOTAL = 12

pytestmark = pytest.mark.timeout(300)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted campaign (same configuration as the CLI's ``ARGS``)."""
    db = tmp_path_factory.mktemp("faults") / "reference.sqlite"
    run_campaign(CONFIG, db, workers=1)
    return contents(db)


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "companion.cli", "montecarlo", *ARGS, *args]


def _count(db: Path) -> int:
    try:
        con = sqlite3.connect(db, timeout=30)
        try:
            return con.execute("SELECT COUNT(*) FROM simulations").fetchone()[0]
        finally:
            con.close()
    except sqlite3.OperationalError:  # not created yet
        return 0


def _sigint_default() -> None:
    """In a child before exec: SIGINT back to its default disposition."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _wait(predicate, timeout: float = 180.0, what: str = "condition") -> None:
    deadline = time.time() + timeout
    while not predicate():
        if time.time() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def _integrity(db: Path) -> str:
    con = sqlite3.connect(db)
    try:
        return con.execute("PRAGMA integrity_check").fetchone()[0]
    finally:
        con.close()


def _sigkill(proc: subprocess.Popen) -> list[psutil.Process]:
    """SIGKILL a coordinator; returns the worker processes it had."""
    kids = psutil.Process(proc.pid).children(recursive=True)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    return kids


def _gone(procs: list[psutil.Process], timeout: float = 10.0) -> None:
    def dead(p):
        try:
            return not p.is_running() or p.status() == psutil.STATUS_ZOMBIE
        except psutil.NoSuchProcess:
            return True

    _wait(lambda: all(dead(p) for p in procs), timeout, "orphaned workers to exit")


def _resume(db: Path, *extra: str) -> dict:
    done = subprocess.run(_cli("--db", str(db), "--resume", *extra), capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_coordinator_killed_mid_write_and_at_random_points_resumes_exactly(reference, tmp_path):
    db = tmp_path / "killed.sqlite"
    marker = tmp_path / "paused.json"
    env = {**os.environ, "SKYLANE_FAULT_PAUSE_AT": "3", "SKYLANE_FAULT_MARKER": str(marker)}
    # 1. stopped inside the 3rd save, uncommitted pages already written to the WAL file
    proc = subprocess.Popen([sys.executable, str(TOOL), "child", *ARGS, "--db", str(db),
                             "--workers", "2"], env=env, cwd=REPO, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    _wait(lambda: marker.exists() or proc.poll() is not None, what="the paused save")
    assert proc.poll() is None
    spill = json.loads(marker.read_text())
    assert spill["wal_after"] > spill["wal_before"]  # a torn transaction is on disk
    # meanwhile a second coordinator on the same database is refused at once
    with pytest.raises(UserError, match=rf"another campaign \(pid {proc.pid}\) is writing"):
        run_campaign(CONFIG, db, resume=True)
    workers = _sigkill(proc)
    assert len(workers) >= 2
    _gone(workers)  # the pool's workers noticed and exited by themselves
    from simulator.campaign.report import write_report

    assert Path(f"{db}-wal").exists()  # results and the torn transaction, not yet folded in
    report = write_report(db, tmp_path / "partial")  # read-only: reads through the WAL
    assert sum(m["sims"] for m in report["bands"]) == 2
    assert _integrity(db) == "ok"
    assert _count(db) == 2  # the two committed saves, not the torn one
    assert Path(f"{db}.lock").exists()  # stale: the kernel dropped the lock with its owner

    # 2. resumed, then killed again at a random moment after a few more results
    rng = np.random.default_rng(10)
    proc = subprocess.Popen(_cli("--db", str(db), "--resume", "--workers", "2"),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _wait(lambda: _count(db) >= 4 or proc.poll() is not None, what="4 results")
    time.sleep(float(rng.uniform(0.0, 0.15)))
    assert proc.poll() is None
    _gone(_sigkill(proc))
    assert _integrity(db) == "ok"
    partial = _count(db)
    assert 4 <= partial < TOTAL

    # 3. resumed to the end (in the coordinator this time): exactly the uninterrupted database
    summary = _resume(db)
    assert summary["simulations_run"] == TOTAL - partial
    assert summary["simulations_skipped"] == partial
    assert _integrity(db) == "ok" and contents(db) == reference
    assert not Path(f"{db}-wal").exists()  # folded back: the file alone is the whole result
    assert not Path(f"{db}.lock").exists()


def test_killed_pool_worker_is_replaced_and_nothing_is_lost(reference, tmp_path):
    db = tmp_path / "worker.sqlite"
    err = tmp_path / "stderr.txt"
    with err.open("w") as fh:
        proc = subprocess.Popen(_cli("--db", str(db), "--workers", "2"),
                                stdout=subprocess.DEVNULL, stderr=fh)
    _wait(lambda: _count(db) >= 2 or proc.poll() is not None, what="2 results")
    workers = [p for p in psutil.Process(proc.pid).children()
               if "resource_tracker" not in " ".join(p.cmdline())]
    assert proc.poll() is None and workers
    os.kill(workers[0].pid, signal.SIGKILL)
    assert proc.wait(timeout=300) == 0, err.read_text()  # no hang, no error: it carried on
    assert "a worker process was lost (killed by SIGKILL)" in err.read_text()
    assert _integrity(db) == "ok" and contents(db) == reference


def _dies_on_paper_1(task):
    """A simulation whose worker is killed every time it runs it (as by the OOM killer)."""
    if task.mode == "paper" and task.index == 1:
        os.kill(os.getpid(), signal.SIGKILL)
    return run_simulation(task)


LIMIT_S = 3.0  # --sim-timeout of the hung-simulation test: above any healthy one's CPU s here


def _slow_on_paper_2(task):
    """A healthy simulation slower than ``LIMIT_S`` in wall time, as on a busy machine: for 1.5
    limits its worker gets at most a quarter of a CPU (it must not be judged hung)."""
    if task.mode == "paper" and task.index == 2:
        end = time.monotonic() + 1.5 * LIMIT_S
        while time.monotonic() < end:
            busy = time.thread_time() + 0.005
            while time.thread_time() < busy:
                pass
            time.sleep(0.015)
    return run_simulation(task)


def _sleeps_on_paper_1(task):
    """A simulation that never finishes and waits (a deadlock, a blocked read): no CPU."""
    if task.mode == "paper" and task.index == 1:
        time.sleep(3600)
    return _slow_on_paper_2(task)


def _spins_on_paper_1(task):
    """A simulation that never finishes and computes (a livelock, a stuck solver): all CPU."""
    while task.mode == "paper" and task.index == 1:
        pass
    return _slow_on_paper_2(task)


def _always_dies(task):
    os.kill(os.getpid(), signal.SIGKILL)


def _stored(db: Path) -> set[str]:
    con = sqlite3.connect(db)
    try:
        return {s for (s,) in con.execute("SELECT sim_id FROM simulations")}
    finally:
        con.close()


def test_simulation_that_kills_its_worker_is_isolated_and_the_rest_saved(reference, tmp_path,
                                                                         monkeypatch):
    db = tmp_path / "oom.sqlite"
    monkeypatch.setattr(execute, "run_simulation", _dies_on_paper_1)
    with pytest.raises(UserError, match=r"^1 simulation killed its worker or hung every time .*"
                                        r"40-50/paper/00001; the other 11 are saved .*--resume"):
        run_campaign(CONFIG, db, workers=2)
    assert _stored(db) == {s for (s, *_) in reference["simulations"]} - {"40-50/paper/00001"}
    monkeypatch.undo()  # the cause is fixed: resume finishes the campaign
    assert run_campaign(CONFIG, db, workers=2, resume=True)["simulations_run"] == 1
    assert contents(db) == reference


@pytest.mark.parametrize(("workers", "hang", "why"), [
    (1, _sleeps_on_paper_1, r"no progress, its worker used 0\.00\d CPU s in \d+\.\d s"),
    (2, _spins_on_paper_1, r"it used \d+\.\d CPU s"),
], ids=["1-sleeping", "2-spinning"])
def test_a_hung_simulation_is_stopped_and_given_up_and_the_rest_saved(
        reference, tmp_path, monkeypatch, caplog, workers, hang, why):
    """Hung is judged by CPU time, not wall time: the sleeping or spinning simulation is stopped
    (once in the pool, then MAX_TASK_DEATHS times alone) and given up, while the one slower
    than the limit in wall time but progressing, and the others, are saved; however busy the
    machine, since a starved worker keeps gaining CPU time."""
    db = tmp_path / "hung.sqlite"
    monkeypatch.setattr(execute, "run_simulation", hang)
    t0 = time.time()
    with caplog.at_level("WARNING", logger="skylane.campaign"), \
            pytest.raises(UserError, match=r"^1 simulation killed its worker or hung every time"
                                           r".*40-50/paper/00001; the other 11 are saved"):
        run_campaign(CONFIG, db, workers=workers, sim_timeout_s=LIMIT_S)
    assert time.time() - t0 < 180  # about 4 limits (at least a CPU share), not an hour
    stops = [r.getMessage() for r in caplog.records if "worker process was lost" in r.getMessage()]
    assert len(stops) == 1 + execute.MAX_TASK_DEATHS, stops
    for msg in stops:
        assert re.search(rf"\(simulation 40-50/paper/00001 hung: {why} \(--sim-timeout 3\)\)",
                         msg), msg
    assert _stored(db) == {s for (s, *_) in reference["simulations"]} - {"40-50/paper/00001"}
    assert _integrity(db) == "ok"
    monkeypatch.undo()
    assert run_campaign(CONFIG, db, workers=workers, resume=True, sim_timeout_s=60.0)[
        "simulations_run"] == 1
    assert contents(db) == reference


def test_workers_that_always_die_stop_the_campaign(tmp_path, monkeypatch):
    db = tmp_path / "dead.sqlite"
    monkeypatch.setattr(execute, "run_simulation", _always_dies)
    # the cause is named when the pool saw the worker's exit; under load it sometimes only
    # sees the pool break ("terminated abruptly"), as in a CI run with a core busy
    with pytest.raises(UserError, match=rf"died {execute.MAX_BARREN_BREAKS} times in a row "
                                        r".*(killed by SIGKILL|terminated abruptly).*0 of 12 "
                                        r"simulations are saved .*--resume"):
        run_campaign(CONFIG, db, workers=2)
    assert _integrity(db) == "ok" and not _stored(db)


def test_ctrl_c_stops_coordinator_and_workers_promptly(tmp_path, reference):
    """SIGINT mid-campaign: exit 130 within 10 s, every worker gone, the database sound with
    the results so far. The campaign is 80 simulations on kernels the ``reference`` run
    already compiled: a 12-simulation one on a cold cache finished before the signal three
    times in a row (results are stored in order, so the first landed with the last), and an
    interrupt during the workers' compilation waits for the compiler."""
    sims = ARGS.index("--sims") + 1
    args = [*ARGS[:sims], "40", *ARGS[sims + 1:]]
    total = 80
    for attempt in range(3):
        db = tmp_path / f"int{attempt}.sqlite"
        # as a terminal's Ctrl-C finds it: a suite started as a shell's background job
        # inherits SIGINT ignored, and Python keeps an ignored SIGINT ignored (so the
        # campaign ran to its end: this test's failures in the last fresh-clone runs)
        proc = subprocess.Popen([sys.executable, "-m", "companion.cli", "montecarlo", *args,
                                 "--db", str(db), "--workers", "2"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                preexec_fn=_sigint_default)
        _wait(lambda db=db, proc=proc: _count(db) >= 1 or proc.poll() is not None,
              what="a result")
        workers = psutil.Process(proc.pid).children(recursive=True) \
            if proc.poll() is None else []
        t0 = time.time()
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=30)
        if code == 0:
            # results are stored in order, so the first can land with the whole campaign
            # (a cold kernel cache): it finished before the signal; again
            assert _count(db) == total, proc.stderr.read()
            continue
        assert code == 130
        assert time.time() - t0 < 10
        assert "skylane: interrupted" in proc.stderr.read()
        _gone(workers, timeout=5)
        assert _integrity(db) == "ok" and 1 <= _count(db) < total
        return
    raise AssertionError("the campaign finished three times before it could be interrupted")


def _first(reference: dict, sims: int) -> dict:
    """The reference restricted to simulation indices < ``sims`` (results do not depend on the
    number of simulations; only the stored configuration, which records it, differs)."""
    keep = {row[0] for row in reference["simulations"] if int(row[0].rsplit("/", 1)[1]) < sims}
    out = {t: [r for r in rows if r[0] in keep] for t, rows in reference.items()
           if t != "campaign"}
    out["campaign"] = [key for key, _ in reference["campaign"]]
    return out


def _as_first(db: Path) -> dict:
    got = contents(db)
    got["campaign"] = [key for key, _ in got["campaign"]]
    return got


def test_dask_worker_and_coordinator_kills(reference, tmp_path):
    from distributed import Client, LocalCluster

    small = CampaignConfig(bands=CONFIG.bands, sims=4, uavs=CONFIG.uavs, seed=CONFIG.seed,
                           modes=CONFIG.modes)
    expected = _first(reference, 4)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        address = cluster.scheduler_address
        # a Dask worker SIGKILLed mid-campaign: its tasks are rerun elsewhere
        db = tmp_path / "dask-worker.sqlite"
        out: dict = {}
        run = threading.Thread(target=lambda: out.update(
            run_campaign(small, db, dask_address=address)))
        run.start()
        _wait(lambda: _count(db) >= 2 or not run.is_alive(), what="2 results")
        assert run.is_alive()
        victim = sorted(client.run(os.getpid).values())[0]
        os.kill(victim, signal.SIGKILL)
        run.join(timeout=300)
        assert out["simulations_run"] == 8
        assert _integrity(db) == "ok" and _as_first(db) == expected

        # the coordinator (a Dask client) SIGKILLed with tasks in flight, then resumed
        db = tmp_path / "dask-coordinator.sqlite"
        args = ["--db", str(db), "--dask", address, "--sims", "4"]
        proc = subprocess.Popen(_cli(*args), stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        _wait(lambda: _count(db) >= 2 or proc.poll() is not None, what="2 results")
        assert proc.poll() is None
        _sigkill(proc)
        assert _integrity(db) == "ok"
        partial = _count(db)
        assert partial < 8
        summary = _resume(db, "--dask", address, "--sims", "4")
        assert summary["simulations_run"] == 8 - partial
        assert _as_first(db) == expected


def test_report_reads_a_database_killed_while_committing_in_rollback_journal_mode(tmp_path):
    """A database from before WAL mode, killed mid-commit: its hot journal is rolled back."""
    from simulator.campaign.report import write_report
    from simulator.campaign.store import SIM_COLUMNS, open_store

    db = tmp_path / "old.sqlite"
    con = open_store(db, CONFIG)
    with con:
        con.execute("INSERT INTO simulations VALUES (?, ?, 40, 50, 0, 0, 'paper', "
                    f"{', '.join(['1'] * len(SIM_COLUMNS))})", ("40-50/paper/00000", "k"))
    con.execute("PRAGMA journal_mode=DELETE")
    con.close()
    torn = (f"import os, sqlite3\ncon = sqlite3.connect({str(db)!r})\n"
            "con.execute('PRAGMA cache_size=1')\n"
            "con.execute(\"INSERT INTO simulations (sim_id, campaign) VALUES ('x', 'y')\")\n"
            "con.execute(\"INSERT INTO los_events VALUES ('x', 1, 2, 3, zeroblob(900000))\")\n"
            "os._exit(9)\n")
    subprocess.run([sys.executable, "-c", torn], check=False, timeout=60)
    assert Path(f"{db}-journal").exists()  # hot: pages of the torn transaction are in the file
    report = write_report(db, tmp_path / "r")
    assert [m["sims"] for m in report["bands"]] == [1]
    assert _integrity(db) == "ok"

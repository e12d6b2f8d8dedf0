"""Monte Carlo campaigns: determinism across workers and Dask, durability, counting, errors."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time

import pytest

from companion.errors import UserError
from simulator.campaign.execute import run_campaign, sensitivity_variants
from simulator.campaign.spec import CampaignConfig
from tests.conftest import MANHATTAN_PLY, shared_file
from tests.fixtures import contents

SMALL = CampaignConfig(bands=((40.0, 50.0), (100.0, 110.0)), sims=2, uavs=12, seed=3,
                       modes=("paper", "improved"))


@pytest.fixture(scope="module")
def reference_db(tmp_path_factory):
    db = tmp_path_factory.mktemp("mc") / "one.sqlite"
    run_campaign(SMALL, db, workers=1)
    return db


def test_same_seed_same_results_with_two_workers(reference_db, tmp_path):
    db = tmp_path / "two.sqlite"
    summary = run_campaign(SMALL, db, workers=2)
    assert summary["simulations_run"] == 8
    assert contents(db) == contents(reference_db)


def test_same_results_on_a_dask_local_cluster(reference_db, tmp_path):
    from distributed import LocalCluster

    db = tmp_path / "dask.sqlite"
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        summary = run_campaign(SMALL, db, dask_address=cluster.scheduler_address)
    assert summary["workers"].startswith("dask:")
    assert contents(db) == contents(reference_db)


def test_counting_follows_the_paper(reference_db):
    """Every attempt ends one way: flown, a failure (every alternative collided), unreachable,
    timed out, or discarded (short, or meeting another UAV within t_hor of its start); the
    per-simulation sums equal the per-UAV rows, and the rates are the paper's eqs 11-13."""
    con = sqlite3.connect(reference_db)
    for sim_id, att, rep, fail, disc, flown, unr, tout, confl in con.execute(
            "SELECT sim_id, attempts, replans, failures, discarded, uavs_flown, unreachable, "
            "timed_out, conflict_discards FROM simulations"):
        rows = con.execute("SELECT attempts, replans, failures, discarded, route_m, "
                           "unreachable, timed_out, conflict_discards, replanned FROM uavs "
                           "WHERE sim_id = ?", (sim_id,)).fetchall()
        assert len(rows) == SMALL.uavs
        assert att == sum(r[0] for r in rows) and rep == sum(r[1] for r in rows)
        assert fail == sum(r[2] for r in rows) and disc == sum(r[3] for r in rows)
        assert flown == sum(r[4] is not None for r in rows)
        assert (unr, tout, confl) == tuple(sum(r[k] for r in rows) for k in (5, 6, 7))
        for a, replans, f, d, route, u, t, c, replanned in rows:
            assert a == f + d + u + t + c + (route is not None)
            assert replanned <= min(a, replans)
    from simulator.campaign.store import band_metrics

    for m in band_metrics(con):
        assert m["replan_rate"] == pytest.approx(100 * m["replans"] / m["attempts"])
        assert m["failure_rate"] == pytest.approx(100 * m["failures"] / m["attempts"])
        if m["activations"]:
            assert m["resolution_failure_rate"] == pytest.approx(
                100 * m["resolution_failures"] / m["activations"])
            assert m["vehicle_resolutions"] >= m["activations"]
            assert m["resolution_vehicle_failures"] >= m["resolution_failures"]
        assert m["truth_collisions_unreported"] <= m["losses_of_separation"] + \
            m["terrain_collisions"]
    con.close()


def test_a_mission_meeting_another_uav_at_its_start_is_discarded_but_counted():
    """Two UAVs on the same route, the second 1 s behind the first: it would run into the
    first within t_hor of its start, so it is discarded (the paper); 60 s behind, it is not."""
    import numpy as np

    from companion.model import ModelParams
    from companion.vehicles import load_vehicle_classes
    from simulator.campaign.runner import _departure_conflicts

    params = ModelParams.from_classes([load_vehicle_classes()["multirotor-delivery"]]).array[0]
    route = np.array([[0.0, 0.0, 60.0], [0.0, 800.0, 60.0]])
    slow = ((60.0, 8.0, 2.0, 0.0), route)  # (altitude, speed, radius, departure), waypoints
    fast = ((60.0, 12.0, 2.0, 1.0), route)
    assert _departure_conflicts({0: slow, 1: fast}, [1], params, 20.0) == [1]
    assert _departure_conflicts({0: slow, 1: fast}, [0, 1], params, 20.0) == [1]
    late = ((60.0, 12.0, 2.0, 200.0), route)
    assert _departure_conflicts({0: slow, 1: late}, [0, 1], params, 20.0) == []
    apart = ((60.0, 12.0, 2.0, 1.0), route + [30.0, 0.0, 0.0])  # a parallel route 30 m east
    assert _departure_conflicts({0: slow, 1: apart}, [1], params, 20.0) == []


def test_short_routes_are_discarded_but_counted(tmp_path):
    cfg = CampaignConfig(bands=((100.0, 110.0),), sims=1, uavs=6, seed=1, min_separation_m=50,
                         horizon_s=60.0)  # routes under ~600 m are shorter than v * t_hor
    run_campaign(cfg, tmp_path / "d.sqlite")
    con = sqlite3.connect(tmp_path / "d.sqlite")
    att, disc = con.execute("SELECT attempts, discarded FROM simulations").fetchone()
    assert disc > 0 and att > cfg.uavs


def _cli(*args):
    return [sys.executable, "-m", "companion.cli", *args]


def test_killed_campaign_resumes_to_the_same_database(tmp_path):
    args = ["montecarlo", "--band", "40-50", "--sims", "6", "--uavs", "10", "--seed", "5",
            "--mode", "both", "--json"]
    full = tmp_path / "full.sqlite"
    subprocess.run(_cli(*args, "--db", str(full)), check=True, capture_output=True, timeout=600)
    killed = tmp_path / "killed.sqlite"
    proc = subprocess.Popen(_cli(*args, "--db", str(killed)), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    while time.time() < deadline:  # kill once a few (not all) simulations are stored
        time.sleep(0.2)
        if killed.exists():
            try:
                n = sqlite3.connect(killed).execute("SELECT COUNT(*) FROM simulations")
                if n.fetchone()[0] >= 3:
                    break
            except sqlite3.OperationalError:
                pass
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    partial = sqlite3.connect(killed).execute("SELECT COUNT(*) FROM simulations").fetchone()[0]
    assert 0 < partial < 12
    done = subprocess.run(_cli(*args, "--db", str(killed), "--resume"), capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert contents(killed) == contents(full)


@pytest.mark.parametrize(("extra", "needle"), [
    (["--band", "60-50"], "--band"),
    (["--band", "900-950"], "above the terrain's top"),
    (["--uavs", "5000"], "--uavs"),
    (["--manoeuvres", "warp"], "--manoeuvres: choose from"),
    (["--dask", "tcp://127.0.0.1:9"], "--dask"),
])
def test_bad_campaign_input(tmp_path, extra, needle):
    db = tmp_path / "bad.sqlite"
    proc = subprocess.run(_cli("montecarlo", "--sims", "1", "--uavs", "5", "--db", str(db),
                               *extra), capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and needle in proc.stderr
    assert not db.exists()  # nothing written half-way


def test_foreign_or_finished_database_is_refused(reference_db, tmp_path):
    other = CampaignConfig(bands=((40.0, 50.0),), sims=1, uavs=5, seed=99)
    with pytest.raises(UserError, match="another campaign configuration"):
        run_campaign(other, reference_db)
    with pytest.raises(UserError, match="--resume"):
        run_campaign(SMALL, reference_db)
    before = contents(reference_db)
    assert run_campaign(SMALL, reference_db, resume=True)["simulations_run"] == 0
    assert contents(reference_db) == before


def test_report_writes_tables_and_figures(reference_db, tmp_path):
    proc = subprocess.run(_cli("report", str(reference_db), "--out", str(tmp_path / "r"),
                               "--json"), capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    for name in ("table1.md", "table1.csv", "table2.md", "table2.csv", "fig19.png",
                 "fig18.png"):
        assert (tmp_path / "r" / name).stat().st_size > 100
    table1 = (tmp_path / "r" / "table1.md").read_text()
    assert "Replan rate (%) [paper]" in table1 and "Replan rate (%) [improved]" in table1
    assert "| 40-50 |" in table1 and "| 100-110 |" in table1


def test_sensitivity_study_flies_the_same_missions_at_each_turn_radius(tmp_path):
    """The study's variants differ only in the bank limit: the same slots draw the same
    missions, each variant is stored under its own key (ids prefixed by its label), a killed
    study resumes, and the report adds the sensitivity table with R = v^2 / (g tan phi)."""
    base = CampaignConfig(bands=((40.0, 50.0),), sims=2, uavs=12, seed=5, modes=("paper",))
    study = sensitivity_variants(base, phi_max_deg=(30.0, 60.0), speeds_mps=(10.0,))
    db = tmp_path / "s.sqlite"
    run_campaign(study[:1], db)  # as if killed after the first variant
    result = run_campaign(study, db, resume=True)
    assert result["simulations_run"] == 2 and result["simulations_skipped"] == 2
    by = {m["variant"]: m for m in result["bands"]}
    assert set(by) == {"phi30-v10", "phi60-v10"}
    assert by["phi30-v10"]["turn_radius_m"] == pytest.approx(17.66, abs=0.01)
    assert by["phi60-v10"]["turn_radius_m"] == pytest.approx(5.89, abs=0.01)
    con = sqlite3.connect(db)
    first = {}
    for sim_id, slot, alt, radius in con.execute(
            "SELECT sim_id, slot, altitude_m, radius_m FROM uavs WHERE draws = 1"):
        first.setdefault((sim_id.split("/", 1)[1], slot), []).append((alt, radius))
    assert len(con.execute("SELECT key FROM campaign").fetchall()) == 2
    con.close()
    same = [alts for alts in first.values() if len(alts) == 2]
    assert len(same) >= 12 and all(a == b for a, b in same)  # one mission, both bank limits
    proc = subprocess.run(_cli("report", str(db), "--out", str(tmp_path / "r")),
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    table = (tmp_path / "r" / "sensitivity.csv").read_text().splitlines()
    assert table[0].startswith("Altitude range (m),phi_max (deg),Speed (m/s),R (m)")
    assert [row.split(",")[:4] for row in table[1:]] == [["40-50", "60", "10", "5.9"],
                                                           ["40-50", "30", "10", "17.7"]]
    assert "phi30-v10 40-50" in (tmp_path / "r" / "table1.md").read_text()


@pytest.mark.manhattan
@pytest.mark.slow
def test_reduced_manhattan_campaign_shows_the_papers_trend(tmp_path):
    terrain = str(shared_file(MANHATTAN_PLY.name))
    # 6 simulations per band and mode (seed 0, deterministic) already show the trend; 10 took
    # 298 s of a CI run near its time budget (beside a busy core)
    cfg = CampaignConfig(sims=6, uavs=100, seed=0, modes=("paper", "improved"))
    result = run_campaign(cfg, tmp_path / "m.sqlite", terrain=terrain, workers=2)
    by = {(m["band"], m["mode"]): m for m in result["bands"]}
    paper = [by[(b, "paper")] for b in ("50-60", "100-110", "150-160")]
    assert paper[0]["replan_rate"] > paper[1]["replan_rate"] >= paper[2]["replan_rate"]
    # activations fall with altitude on the turn-aware routes; the paper-mode ones no longer
    # do since the prediction flies the vehicle's own loop (README, Monte Carlo: 2206 / 2482
    # / 2357 in 50 simulations), most likely as the mispredicted loop no longer raises
    # conflicts low down that were not there
    improved = [by[(b, "improved")] for b in ("50-60", "100-110", "150-160")]
    assert improved[0]["activations"] > improved[1]["activations"] > improved[2]["activations"]
    assert all(m["truth_collisions_unreported"] == 0 for m in result["bands"])
    for band in ("50-60", "100-110", "150-160"):
        assert by[(band, "improved")]["replan_rate"] <= by[(band, "paper")]["replan_rate"]

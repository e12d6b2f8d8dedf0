"""The Rerun fleet view: recordings read back with rerun's chunk reader, events at the times
the simulation and the autonomy produced them, atomic files, the CLI's bad input."""

from __future__ import annotations

import functools
import sqlite3
import subprocess
import sys

import numpy as np
import pytest

from companion.avoidance.config import AvoidanceConfig
from companion.errors import UserError
from companion.telemetry import scene
from companion.telemetry.rerun_view import FleetView
from companion.telemetry.static import log_scene
from simulator.fleet import SimConfig, simulate, straight_routes
from tests.conftest import REPO
from tests.fixtures import SMALL, read_rrd, three_routes

HEAD_ON = REPO / "missions" / "head-on.yaml"


def test_recorded_flight_reads_back_with_rows_times_and_positions(tmp_path):
    routes = three_routes()
    out = tmp_path / "flight.rrd"
    config = SimConfig(t_max=20.0, avoidance=AvoidanceConfig())
    with FleetView.open(routes.ids, record=out) as view:
        log_scene(view, routes)
        result = simulate(routes, None, config, view=view)
    assert out.is_file() and [p.name for p in tmp_path.iterdir()] == ["flight.rrd"]
    rec = read_rrd(out)
    assert {"/world/uavs", "/world/headings", "/world/trails", "/world/predicted",
            "/world/routes", "/stats/active_uavs", "/stats/activations"} <= set(rec)
    pos = rec["/world/uavs"]["Points3D:positions"]
    # one row per step plus the initial state, on the simulation clock
    assert len(pos.times) == result.steps + 1 == 201
    np.testing.assert_allclose(pos.times, np.arange(201) * 0.1, atol=1e-6)
    assert all(len(p) == 3 for p in pos.values)
    np.testing.assert_allclose(pos.values[-1], result.final_state[:, :3], atol=1e-3)
    assert pos.values[0][2] == pytest.approx([0.0, 400.0, 100.0])
    # status: uav2 waits for its departure, everyone else flies nominally
    status = rec["/world/uavs"]["Points3D:class_ids"].values
    assert status[0] == [scene.NOMINAL, scene.NOMINAL, scene.WAITING]
    assert status[60] == [scene.NOMINAL] * 3
    radii = rec["/world/uavs"]["Points3D:radii"]
    assert radii.values == [[3.0, 4.0, 5.0]] and radii.times.tolist() == [0.0]  # logged once
    labels = rec["/world/uavs"]["Points3D:labels"]
    assert labels.values == [["uav0", "uav1", "uav2"]] and np.isnan(labels.times[0])  # static
    arrows = rec["/world/headings"]["Arrows3D:vectors"]
    assert len(arrows.times) == 201
    np.testing.assert_allclose(np.array(arrows.values[-1])[:, 0], 12.0, atol=0.5)  # east
    # counters every simulated second
    active = rec["/stats/active_uavs"]["Scalars:scalars"]
    np.testing.assert_allclose(active.times, np.arange(21.0), atol=1e-6)
    assert [v[0] for v in active.values[:7]] == [2, 2, 2, 2, 2, 3, 3]
    # one prediction per avoidance cycle (1 s), one strip per airborne vehicle
    pred = rec["/world/predicted"]["LineStrips3D:strips"]
    assert len(pred.times) == result.avoidance.cycles == 20
    np.testing.assert_allclose(pred.times, np.arange(20.0), atol=1e-6)
    assert [len(s) for s in pred.values[:6]] == [2, 2, 2, 2, 2, 3]
    assert len(pred.values[0][0]) == 21  # 20 s horizon every 1 s
    np.testing.assert_allclose(np.array(pred.values[0][0])[-1], [300.0, 0.0, 100.0], atol=1.0)
    assert "/events/activation" not in rec  # nothing to resolve
    trails = rec["/world/trails"]["LineStrips3D:strips"]
    assert len(trails.times) == 21 and len(trails.values[-1][0]) == 15  # 15 s of trail
    routes_rec = rec["/world/routes"]["LineStrips3D:strips"]
    assert np.isnan(routes_rec.times[0]) and len(routes_rec.values[0]) == 3


def test_recording_does_not_change_the_flight(tmp_path):
    start = np.array([[0.0, 0.0, 100.0], [1000.0, 0.0, 100.0]])
    goal = np.array([[1000.0, 0.0, 100.0], [0.0, 0.0, 100.0]])
    routes = straight_routes(start, goal, np.full(2, 15.0), np.full(2, 3.0), [SMALL] * 2)
    config = SimConfig(avoidance=AvoidanceConfig())
    plain = simulate(routes, None, config)
    with FleetView.open(routes.ids, record=tmp_path / "r.rrd") as view:
        seen = simulate(routes, None, config, view=view)
    assert plain.avoidance.activations == seen.avoidance.activations >= 1
    np.testing.assert_array_equal(plain.final_state, seen.final_state)
    assert plain.avoidance_events == seen.avoidance_events


def test_head_on_recording_holds_the_activation_at_the_autonomy_time(tmp_path):
    from simulator.run import run_mission_file

    out = tmp_path / "head-on.rrd"
    run = run_mission_file(HEAD_ON, view=functools.partial(FleetView.open, record=out))
    assert run.recording == out and out.is_file()
    flight = run.flight
    assert flight.avoidance.activations == 1 and flight.arrived.all()
    (event,) = flight.avoidance_events
    assert event["kind"] == "activation" and event["ids"] == ["uav1", "uav2"]
    rec = read_rrd(out)
    act = rec["/events/activation"]
    assert len(act["TextLog:text"].times) == 1
    assert act["TextLog:text"].times[0] == pytest.approx(event["t"], abs=1e-6)
    ((text,),) = act["TextLog:text"].values
    assert text.startswith("activation: uav1, uav2: cluster of 2")
    assert act["TextLog:level"].values == [["INFO"]]
    # ground truth without avoidance: the two meet, and the autonomy acted within t_hor before
    blind = run_mission_file(HEAD_ON, avoidance=False).flight
    (los,) = blind.uav_conflicts
    assert los["t"] - 20.0 <= event["t"] < los["t"]
    # the predicted conflict line and the climbing vehicle's new trajectory, at that cycle
    labels = rec["/world/conflicts"]["LineStrips3D:labels"]
    k = int(np.argmin(abs(labels.times - event["t"])))
    assert labels.times[k] == pytest.approx(event["t"])
    (label,) = labels.values[k]
    ahead = float(label.split("+")[1].split()[0])
    assert label.startswith("uav1-uav2 at +")
    assert event["t"] + ahead == pytest.approx(los["t"], abs=3.0)
    replanned = rec["/world/replanned"]
    assert replanned["LineStrips3D:labels"].values[0] == ["uav2"]  # uav1 has priority
    assert replanned["LineStrips3D:labels"].times[0] == pytest.approx(event["t"])
    climb = np.array(replanned["LineStrips3D:strips"].values[0][0])
    assert climb[:, 2].max() > 60.0 + 10.0
    # status colours: uav2 is "in resolution" from the activation on, for its manoeuvre only
    status = rec["/world/uavs"]["Points3D:class_ids"]
    before = int(np.searchsorted(status.times, event["t"] - 1e-6)) - 1
    after = int(np.searchsorted(status.times, event["t"] + 0.05))
    assert status.values[before] == [scene.NOMINAL, scene.NOMINAL]
    assert status.values[after] == [scene.NOMINAL, scene.RESOLVING]
    assert status.values[-1] == [scene.ARRIVED, scene.ARRIVED]
    # the arrivals, on the timeline
    arrivals = rec["/events/arrival"]["TextLog:text"]
    np.testing.assert_allclose(arrivals.times, sorted(flight.arrival_time), atol=1e-6)
    # static scene: terrain, the obstacle map and roadmap at the mission altitude
    mesh = rec["/world/terrain"]["Mesh3D:vertex_positions"]
    assert np.isnan(mesh.times[0]) and len(mesh.values[0]) % 3 == 0
    roadmap = rec["/world/planner/60m/roadmap"]["LineStrips3D:strips"]
    assert np.isnan(roadmap.times[0]) and len(roadmap.values[0]) > 50
    assert all(p[2] == 60.0 for s in roadmap.values[0] for p in s)
    assert len(rec["/world/planner/60m/obstacles"]["LineStrips3D:strips"].values[0]) > 5


def test_ground_truth_events_are_logged_at_their_times(tmp_path):
    start = np.array([[0.0, 0.0, 100.0], [1000.0, 0.0, 100.0]])
    goal = np.array([[1000.0, 0.0, 100.0], [0.0, 0.0, 100.0]])
    routes = straight_routes(start, goal, np.full(2, 15.0), np.full(2, 3.0), [SMALL] * 2)
    with FleetView.open(routes.ids, record=tmp_path / "los.rrd") as view:
        result = simulate(routes, None, SimConfig(), view=view)  # no avoidance: they meet
    (los,) = result.uav_conflicts
    rec = read_rrd(tmp_path / "los.rrd")
    text = rec["/events/loss_of_separation"]["TextLog:text"]
    assert text.times.tolist() == pytest.approx([los["t"]])
    assert "uav0, uav1" in text.values[0][0]
    assert rec["/events/loss_of_separation"]["TextLog:level"].values == [["ERROR"]]
    (marker,) = rec["/world/event_markers"]["Points3D:positions"].values[-1]
    assert marker[0] == pytest.approx(500.0, abs=10.0)


def test_an_aborted_recording_leaves_no_file(tmp_path):
    routes = three_routes()
    out = tmp_path / "never.rrd"
    with pytest.raises(RuntimeError), FleetView.open(routes.ids, record=out) as view:
        view.log_fleet(0.0, routes.waypoints[:, 0], np.zeros(3), np.zeros(3, int))
        raise RuntimeError("simulation died")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(("path", "needle"), [
    ("out.txt", "must end in .rrd"),
    ("missing/out.rrd", "does not exist"),
])
def test_bad_record_paths_are_refused_before_writing(tmp_path, path, needle):
    with pytest.raises(UserError, match=needle):
        FleetView.open(["a"], record=tmp_path / path)
    assert list(tmp_path.iterdir()) == []


def test_scene_geometry():
    traj = np.arange(2 * 4 * 3, dtype=float).reshape(2, 4, 3)
    traj[1, 2:] = np.nan  # arrived after two samples
    points, offsets, rows = scene.strip_arrays(traj)
    assert offsets.tolist() == [0, 4, 6] and rows.tolist() == [0, 1]
    np.testing.assert_array_equal(points[4:], traj[1, :2])
    trail = scene.TrailBuffer(2, 3)
    for k in range(5):
        trail.push(np.full((2, 3), k))
    assert trail.strips()[0, :, 0].tolist() == [2.0, 3.0, 4.0]
    status = scene.fleet_status(4, waiting=[1, 0, 0, 0], resolving=[1, 1, 0, 0],
                                arrived=[0, 0, 1, 0], collided=[0, 0, 1, 0])
    assert status.tolist() == [scene.WAITING, scene.RESOLVING, scene.COLLIDED, scene.NOMINAL]


def campaign_db(path) -> None:
    from simulator.campaign.store import SCHEMA, SCHEMA_VERSION, SIM_COLUMNS

    con = sqlite3.connect(path)
    con.executescript(SCHEMA)
    con.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
    extra = (0,) * (len(SIM_COLUMNS) - 13)  # the counts beside the paper's (schema 2)
    rows = [("s0", "k", 50.0, 60.0, 0, 0, "paper", 100, 5, 1, 0, 100, 40, 2, 2, 0, 0, 98,
             300.0, 10.0),
            ("s1", "k", 50.0, 60.0, 0, 1, "paper", 100, 3, 1, 0, 100, 60, 1, 1, 1, 0, 99,
             300.0, 10.0),
            ("s2", "k", 100.0, 110.0, 1, 0, "paper", 100, 0, 0, 0, 100, 10, 0, 0, 0, 0, 100,
             300.0, 10.0)]
    rows = [r + extra for r in rows]
    con.executemany(f"INSERT INTO simulations VALUES ({', '.join('?' * len(rows[0]))})", rows)
    con.commit()
    con.close()


def test_campaign_database_metrics_per_band(tmp_path):
    from simulator.campaign_view import view_campaign

    db = tmp_path / "c.sqlite"
    campaign_db(db)
    out = tmp_path / "c.rrd"
    summary = view_campaign(db, record=out)
    assert summary["bands"] == ["100-110", "50-60"] and summary["recording"] == str(out)
    rec = read_rrd(out)

    def series(name):
        return [v[0] for v in rec[f"/campaign/paper/{name}"]["Scalars:scalars"].values]

    assert series("replan_rate") == pytest.approx([4.0, 0.0])  # 8 replans of 200 attempts
    assert series("resolution_failure_rate") == pytest.approx([3.0, 0.0])  # 3 of 100
    assert series("sims") == [2, 1]
    assert "| 50-60 | paper | 200 | 8 | 2 |" in \
        rec["/campaign/tables"]["TextDocument:text"].values[0][0]


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "companion.cli", *args], capture_output=True,
                          text=True, timeout=300)


def test_view_bad_input_exits_2_with_one_line(tmp_path):
    garbage = tmp_path / "fake.rrd"
    garbage.write_text("not a recording")
    text = tmp_path / "notes.txt"
    text.write_text("hello")
    fake_db = tmp_path / "fake.sqlite"
    fake_db.write_text("nope")
    db = tmp_path / "c.sqlite"
    campaign_db(db)
    for args, needle in [((str(tmp_path / "missing.rrd"),), "no such file"),
                         ((str(garbage),), "not a Rerun recording"),
                         ((str(text),), "unknown file type .txt"),
                         ((str(fake_db),), "not an SQLite campaign database"),
                         ((str(tmp_path),), "is a directory"),
                         ((str(db), "--record", str(tmp_path / "no" / "x.rrd")),
                          "does not exist"),
                         ((str(db), "--record", str(tmp_path / "x.png")), "must end in .rrd")]:
        proc = cli("view", *args)
        assert proc.returncode == 2, (args, proc.stdout, proc.stderr)
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0], (args, lines)
    assert not (tmp_path / "x.png").exists() and not (tmp_path / "no").exists()


def test_view_campaign_database_records_with_the_cli(tmp_path):
    import json

    db = tmp_path / "c.db"
    campaign_db(db)
    out = tmp_path / "metrics.rrd"
    proc = cli("view", str(db), "--record", str(out), "--json")
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["rows"] == 2 and result["recording"] == str(out)
    assert out.read_bytes()[:3] == b"RRF"


def closed_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]  # nothing listens there once closed


@pytest.mark.parametrize(("flags", "needle"), [
    (("--record", "/nonexistent-dir/x.rrd"), "does not exist"),
    (("--record", "out.json"), "must end in .rrd"),
    (("--viewer", "http://127.0.0.1:9876"), "--viewer: expected a viewer URL"),
    (("--viewer", "rerun+http://127.0.0.1:{port}/proxy"), "no Rerun viewer answers there"),
])
def test_sim_bad_view_flags_exit_2_before_flying(flags, needle):
    flags = tuple(f.format(port=closed_port()) for f in flags)
    proc = cli("sim", str(HEAD_ON), *flags)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0]
    assert "planned" not in proc.stdout


def test_sim_record_cli(tmp_path):
    import json

    out = tmp_path / "h.rrd"
    proc = cli("sim", str(HEAD_ON), "--record", str(out), "--json")
    assert proc.returncode == 0, proc.stderr
    d = json.loads(proc.stdout.strip().splitlines()[-1])
    assert d["recording"] == str(out) and d["activations"] == 1
    rec = read_rrd(out)
    assert len(rec["/world/uavs"]["Points3D:positions"].times) == d["steps"] + 1


def test_bench_sim_reports_the_recording_overhead(tmp_path):
    import json

    out = tmp_path / "bench.rrd"
    proc = cli("bench", "sim", "--uavs", "8", "--sim-seconds", "20", "--no-avoidance",
               "--record", str(out), "--repeats", "1", "--json")
    assert proc.returncode == 0, proc.stderr
    d = json.loads(proc.stdout.strip().splitlines()[-1])
    assert d["record_same_flight"] and d["record_path"] == str(out)
    assert d["record_overhead"] > 0.5 and len(d["recorded_wall_s"]) == 1
    assert d["record_bytes"] == out.stat().st_size > 0
    rec = read_rrd(out)
    assert len(rec["/world/uavs"]["Points3D:positions"].times) == d["steps"] + 1 == 201


def test_manoeuvring_changes_only_at_the_times_the_autonomy_announces():
    """The view recomputes statuses only at next_manoeuvre_change: between two announced
    times manoeuvring() must not change, and it must change at each."""
    from companion.autonomy import Autonomy

    a = Autonomy(three_routes(), None, AvoidanceConfig())
    it = a.intent
    it.t0[0, :2], it.t1[0, :2], it.dh[0, :2] = [10, 15], [15, 20], [5.0, 0.0]  # ends at 20
    it.t0[1, :2], it.t1[1, :2], it.dv[1, 1] = [10, 13], [13, 19], -2.0  # ends at 19
    it.t0[2, :2], it.t1[2, :2] = [10, 15], [15, 20]  # all zero offsets: never manoeuvring
    a._intents_end = 20.0
    t, seen = 9.0, []
    while np.isfinite(nxt := a.next_manoeuvre_change(t)):
        seen.append(nxt)
        before = a.manoeuvring(t)
        for s in np.linspace(t, nxt - 1e-6, 7):
            assert (a.manoeuvring(s) == before).all()
        assert (a.manoeuvring(nxt + 1e-6) != before).any()
        t = nxt
    assert seen == [19.0, 20.0] and not a.manoeuvring(t).any()

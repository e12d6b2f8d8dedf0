"""A catalogue of bad input outside mission files (those are in test_mission_files.py): terrain
files, CLI flags, output paths, signing keys and campaign databases.

Every case must exit 2 with exactly one line on stderr that names the offending file or flag,
no traceback, and leave the input and output folders exactly as they were (no output file, no
partial/temporary file, no database journal, no lock). The calls are in-process
(``companion.cli.main``) for speed.
"""

from __future__ import annotations

import hashlib
import socket
import sqlite3
from pathlib import Path

import pytest

from companion.cli import main
from tests.conftest import REPO

MISSION = REPO / "missions" / "head-on.yaml"

QUAD_PLY = ("ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
            "property float z\nelement face 1\nproperty list uchar int vertex_indices\n"
            "end_header\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n")
NAN_PLY = ("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
           "property float z\nelement face 1\nproperty list uchar int vertex_indices\n"
           "end_header\n0 0 0\n1 0 nan\n0 1 0\n3 0 1 2\n")
FRAME_PLY = ("ply\nformat ascii 1.0\ncomment skylane-frame {comment}\nelement vertex 3\n"
             "property float x\nproperty float y\nproperty float z\nelement face 1\n"
             "property list uchar int vertex_indices\nend_header\n0 0 0\n1 0 {z}\n0 1 0\n"
             "3 0 1 2\n")
TINY_GEOJSON = ('{"type": "FeatureCollection", "features": [{"type": "Feature", "properties": '
                '{"building": "yes", "height": 30}, "geometry": {"type": "Polygon", '
                '"coordinates": [[[-73.9885, 40.7475], [-73.9884, 40.7475], [-73.9884, 40.7476],'
                ' [-73.9885, 40.7476], [-73.9885, 40.7475]]]}}]}')


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Path:
    """The bad (and a few good) input files, shared by every case (they must stay untouched)."""
    d = tmp_path_factory.mktemp("inputs")
    city = d / "city.ply"
    assert main(["terrain", "generate", "-o", str(city)]) == 0  # a real binary PLY
    data = city.read_bytes()
    (d / "half.ply").write_bytes(data[: len(data) // 2])  # truncated mid-vertex data
    (d / "text.ply").write_text("these are not the triangles you are looking for\n")
    (d / "empty.ply").write_bytes(b"")
    (d / "quad.ply").write_text(QUAD_PLY)
    (d / "nan.ply").write_text(NAN_PLY)
    (d / "city.foo").write_bytes(data[:1000])
    (d / "bad.geojson").write_text('{"type": "FeatureCollection", "features": [')
    (d / "point.geojson").write_text('{"type": "Point", "coordinates": [0, 0]}')
    (d / "tiny.geojson").write_text(TINY_GEOJSON)
    (d / "bad.osm").write_text("<osm><node id=")
    (d / "bad.osm.pbf").write_bytes(b"\xff" * 64)
    (d / "notdb.sqlite").write_text("a text file, not a database\n")
    con = sqlite3.connect(d / "foreign.sqlite")  # somebody else's database
    con.execute("CREATE TABLE contacts (name TEXT)")
    con.commit()
    con.close()
    (d / "adir").mkdir()
    (d / "adir.ply").mkdir()
    (d / "deep.geojson").write_text("[" * 100000 + "]" * 100000)  # RecursionError in json
    (d / "deepobj.geojson").write_text('{"a": ' * 100 + "1" + "}" * 100)
    for name, comment in (("lonabc", "lon0=abc lat0=40 proj=+proj=tmerc"),
                          ("nokv", "hello world"), ("lat95", "lon0=-73 lat0=95 proj=x"),
                          ("loninf", "lon0=inf lat0=40 proj=x"), ("noproj", "lon0=1 lat0=2")):
        (d / f"{name}.ply").write_text(FRAME_PLY.format(comment=comment, z="0"))
    (d / "far.ply").write_text(FRAME_PLY.format(comment="lon0=1 lat0=2 proj=x", z="1e30"))
    (d / "overflow.ply").write_text(FRAME_PLY.format(comment="lon0=1 lat0=2 proj=x",
                                                     z="1e300"))
    (d / "fleet300.yaml").write_text(
        "version: 1\ndefaults: {vehicle_class: multirotor-delivery, cruise_speed_mps: 10, "
        "exclusion_radius_m: 3, altitude_m: 60}\nvehicles:\n" + "".join(
            f"  - {{id: u{k}, start: [{k}.0, 0.0], goal: [{k}.0, 500.0]}}\n"
            for k in range(300)))
    con = sqlite3.connect(d / "textcol.sqlite")  # a campaign database with a text figure
    from simulator.campaign.store import SCHEMA, SCHEMA_VERSION
    con.executescript(SCHEMA)
    con.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
    width = len(con.execute("SELECT * FROM simulations").description)
    con.execute(f"INSERT INTO simulations VALUES ({', '.join(['?'] * width)})",
                ("40-50/paper/00000", "k", 40.0, 50.0, 0, 0, "paper", "many",
                 *([0] * (width - 8))))
    con.commit()
    con.close()
    return d


@pytest.fixture(scope="module")
def closed_port() -> int:
    """A local TCP port nobody listens on."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# (id, argv, needle): {in} = the inputs folder, {out} = an empty output folder, {M} = a valid
# mission, {port} = a closed port; needle (formatted the same way) must appear in the one line.
CASES = [
    # -- terrain files: terrain info / import, sim --terrain, plan --terrain, bench, montecarlo
    ("info-missing-file", "terrain info {in}/missing.ply", "{in}/missing.ply"),
    ("info-empty-file", "terrain info {in}/empty.ply", "{in}/empty.ply: file is empty"),
    ("info-text-named-ply", "terrain info {in}/text.ply", "{in}/text.ply: not a readable mesh"),
    ("info-truncated-ply", "terrain info {in}/half.ply", "{in}/half.ply: not a readable mesh"),
    ("info-quads", "terrain info {in}/quad.ply", "{in}/quad.ply: faces must be triangles"),
    ("info-nan-vertices", "terrain info {in}/nan.ply", "{in}/nan.ply"),
    ("info-bad-geojson", "terrain info {in}/bad.geojson", "{in}/bad.geojson: not valid JSON"),
    ("info-geojson-not-collection", "terrain info {in}/point.geojson", "{in}/point.geojson"),
    ("info-bad-osm-xml", "terrain info {in}/bad.osm", "{in}/bad.osm: not a readable OSM"),
    ("info-bad-osm-pbf", "terrain info {in}/bad.osm.pbf", "{in}/bad.osm.pbf"),
    ("info-unknown-extension", "terrain info {in}/city.foo", "{in}/city.foo"),
    ("info-directory", "terrain info {in}/adir", "{in}/adir: is a directory"),
    ("info-weld-tolerance-nan", "terrain info --weld-tolerance nan", "--weld-tolerance"),
    ("import-missing-file", "terrain import {in}/missing.geojson -o {out}/o.ply",
     "{in}/missing.geojson"),
    ("import-bad-geojson", "terrain import {in}/bad.geojson -o {out}/o.ply", "{in}/bad.geojson"),
    ("import-bad-osm", "terrain import {in}/bad.osm -o {out}/o.ply", "{in}/bad.osm"),
    ("import-mesh-not-osm", "terrain import {in}/city.ply -o {out}/o.ply",
     "{in}/city.ply: unsupported file type"),
    ("import-output-not-ply", "terrain import {in}/tiny.geojson -o {out}/o.obj",
     "{out}/o.obj: output must be a .ply"),
    ("generate-missing-directory", "terrain generate -o {out}/nodir/city.ply",
     "{out}/nodir/city.ply"),
    ("generate-output-not-ply", "terrain generate -o {out}/city.stl", "{out}/city.stl"),
    ("generate-output-is-directory", "terrain generate -o {in}/adir.ply",
     "{in}/adir.ply: is a directory"),
    ("sim-terrain-truncated", "sim {M} --terrain {in}/half.ply", "{in}/half.ply"),
    ("sim-terrain-missing", "sim {M} --terrain {in}/missing.ply", "{in}/missing.ply"),
    ("sim-terrain-bad-geojson", "sim {M} --terrain {in}/bad.geojson", "{in}/bad.geojson"),
    ("plan-terrain-text-ply", "plan {M} --terrain {in}/text.ply", "{in}/text.ply"),
    ("plan-terrain-quads", "plan {M} --terrain {in}/quad.ply", "{in}/quad.ply"),
    ("bench-collision-terrain-nan", "bench collision --terrain {in}/nan.ply", "{in}/nan.ply"),
    ("montecarlo-terrain-truncated",
     "montecarlo --terrain {in}/half.ply --sims 1 --uavs 2 --db {out}/mc.sqlite", "{in}/half.ply"),
    # -- numbers
    ("bench-sim-uavs-zero", "bench sim --uavs 0", "--uavs"),
    ("bench-sim-uavs-negative", "bench sim --uavs -4", "--uavs"),
    ("bench-sim-seconds-nan", "bench sim --sim-seconds nan", "--sim-seconds"),
    ("bench-sim-record-every-negative", "bench sim --record-every -1", "--record-every"),
    ("bench-sim-fallback-unknown", "bench sim --fallback sideways", "--fallback"),
    ("bench-sim-threads-too-many", "bench sim --threads 1000", "--threads"),
    ("montecarlo-uavs-zero", "montecarlo --uavs 0 --db {out}/mc.sqlite", "--uavs"),
    ("montecarlo-sims-negative", "montecarlo --sims -2 --db {out}/mc.sqlite", "--sims"),
    ("montecarlo-sims-not-integer", "montecarlo --sims 1.5 --db {out}/mc.sqlite", "--sims"),
    ("montecarlo-workers-zero", "montecarlo --workers 0 --db {out}/mc.sqlite", "--workers"),
    ("montecarlo-alternatives-zero", "montecarlo --alternatives 0 --db {out}/mc.sqlite",
     "--alternatives"),
    ("montecarlo-min-separation-negative",
     "montecarlo --min-separation -5 --sims 1 --uavs 2 --db {out}/mc.sqlite", "--min-separation"),
    ("montecarlo-min-separation-nan",
     "montecarlo --min-separation nan --sims 1 --uavs 2 --db {out}/mc.sqlite",
     "--min-separation"),
    ("montecarlo-sim-timeout-negative",
     "montecarlo --sim-timeout -1 --sims 1 --uavs 2 --db {out}/mc.sqlite", "--sim-timeout"),
    ("montecarlo-sim-timeout-with-dask",
     "montecarlo --sim-timeout 60 --dask tcp://127.0.0.1:1 --db {out}/mc.sqlite",
     "--sim-timeout"),
    ("montecarlo-band-reversed", "montecarlo --band 50-40 --db {out}/mc.sqlite", "--band"),
    ("montecarlo-band-garbage", "montecarlo --band x --db {out}/mc.sqlite", "--band"),
    ("montecarlo-band-nan", "montecarlo --band nan-60 --db {out}/mc.sqlite", "--band"),
    ("montecarlo-manoeuvre-unknown", "montecarlo --manoeuvres vertical,warp --db {out}/mc.sqlite",
     "--manoeuvres"),
    ("montecarlo-dask-malformed", "montecarlo --dask nowhere --sims 1 --uavs 2 "
                                  "--db {out}/mc.sqlite", "--dask"),
    ("bench-planner-band-reversed", "bench planner --band 50 40", "--band"),
    ("bench-planner-band-inf", "bench planner --band 50 inf", "--band"),
    ("bench-planner-speed-negative", "bench planner --speed -1", "--speed"),
    ("bench-planner-radius-nan", "bench planner --radius nan", "--radius"),
    ("bench-planner-unknown-class", "bench planner --vehicle-class jumbo", "--vehicle-class"),
    ("plan-alternatives-zero", "plan {M} --alternatives 0", "--alternatives"),
    ("sim-dt-zero", "sim {M} --dt 0", "--dt"),
    ("sim-dt-negative", "sim {M} --dt -0.1", "--dt"),
    ("sim-dt-nan", "sim {M} --dt nan", "--dt"),
    ("sim-dt-not-a-number", "sim {M} --dt fast", "--dt"),
    ("sim-t-max-negative", "sim {M} --t-max -5", "--t-max"),
    ("sim-t-max-nan", "sim {M} --t-max nan", "--t-max"),
    ("simulator-speedup-zero", "simulator --vehicles 1 --speedup 0", "--speedup"),
    ("simulator-speedup-nan", "simulator --vehicles 1 --speedup nan", "--speedup"),
    ("simulator-duration-negative", "simulator --vehicles 1 --duration -1", "--duration"),
    ("simulator-vehicles-too-many", "simulator --vehicles 300", "--vehicles"),
    ("sitl-speedup-negative", "sitl {M} --speedup -2", "--speedup"),
    ("sitl-link-loss-above-one", "sitl {M} --link-loss 1.5", "--link-loss"),
    ("bench-sitl-duration-zero", "bench sitl --duration 0", "--duration"),
    ("companion-timeout-negative", "companion {M} --connect tcp:127.0.0.1:{port} --timeout -1",
     "--timeout"),
    # -- endpoints and URLs
    ("companion-connect-bad-scheme", "companion {M} --connect serial:/dev/ttyUSB0", "--connect"),
    ("companion-connect-port-range", "companion {M} --connect tcp:127.0.0.1:99999", "--connect"),
    ("companion-gcs-not-udp", "companion {M} --connect tcp:127.0.0.1:{port} --gcs tcp:h:14550",
     "--gcs"),
    ("companion-gcs-no-host", "companion {M} --connect tcp:127.0.0.1:{port} --gcs udp::14550",
     "--gcs"),
    ("companion-gcs-second-bad", "companion {M} --connect tcp:127.0.0.1:{port} --gcs "
     "udp:127.0.0.1:14550 --gcs udp:127.0.0.1:0", "--gcs"),
    ("companion-gcs-unresolvable", "companion {M} --connect tcp:127.0.0.1:{port} --gcs "
     "udp:no-such-host.invalid:14550", "--gcs"),
    ("sitl-gcs-not-udp", "sitl {M} --gcs tcp:127.0.0.1:14550", "--gcs"),
    ("simulator-gcs-port-range", "simulator --vehicles 1 --gcs udp:127.0.0.1:70000", "--gcs"),
    ("simulator-companion-bad", "simulator --vehicles 1 --companion 127.0.0.1", "--companion"),
    ("sim-viewer-url-bad", "sim {M} --viewer http://127.0.0.1:9876", "--viewer"),
    # -- output paths: nothing may appear
    ("sim-record-wrong-extension", "sim {M} --record {out}/flight.mp4", "{out}/flight.mp4"),
    ("sim-record-missing-directory", "sim {M} --record {out}/nodir/flight.rrd",
     "{out}/nodir/flight.rrd"),
    ("bench-sim-record-wrong-extension", "bench sim --record {out}/b.txt", "{out}/b.txt"),
    ("companion-record-wrong-extension",
     "companion {M} --connect tcp:127.0.0.1:{port} --record {out}/c.log", "{out}/c.log"),
    ("companion-record-kept-only-if-flown",  # planning done, link refused: no partial .rrd
     "companion {M} --quiet --connect tcp:127.0.0.1:{port} --record {out}/c.rrd", "--connect"),
    ("companion-tlog-missing-directory",
     "companion {M} --connect tcp:127.0.0.1:{port} --tlog {out}/nodir/c.tlog", "--tlog"),
    ("companion-tlog-is-directory", "companion {M} --connect tcp:127.0.0.1:{port} --tlog {out}",
     "--tlog"),
    ("companion-tlog-unwritable", "companion {M} --connect tcp:127.0.0.1:{port} --tlog "
     "/proc/skylane-c.tlog", "--tlog"),
    ("companion-tlog-kept-only-if-flown",  # planning done, link refused: no empty tlog
     "companion {M} --quiet --connect tcp:127.0.0.1:{port} --tlog {out}/c.tlog", "--connect"),
    ("sitl-record-missing-directory", "sitl {M} --record {out}/nodir/s.rrd", "--record"),
    ("plan-export-plan-is-file", "plan {M} --export-plan {in}/city.ply", "--export-plan"),
    ("plan-export-plan-missing", "plan {M} --export-plan {out}/plans", "--export-plan"),
    ("plan-plot-wrong-extension", "plan {M} --export-plan {out} --plot {out}/map.jpg", "--plot"),
    ("plan-plot-missing-directory", "plan {M} --export-plan {out} --plot {out}/nodir/map.png",
     "--plot"),
    ("simulator-log-dir-is-file", "simulator --vehicles 1 --log-dir {in}/city.ply", "--log-dir"),
    ("sitl-log-dir-under-file", "sitl {M} --log-dir {in}/city.ply/logs", "--log-dir"),
    # -- signing keys
    ("companion-signing-key-missing",
     "companion {M} --connect tcp:127.0.0.1:{port} --signing-key {in}/missing.key",
     "{in}/missing.key"),
    ("simulator-signing-key-missing", "simulator --vehicles 1 --signing-key {in}/missing.key",
     "{in}/missing.key"),
    ("sitl-signing-key-directory", "sitl {M} --signing-key {in}/adir", "{in}/adir"),
    # -- campaign databases
    ("montecarlo-resume-missing-db", "montecarlo --resume --sims 1 --uavs 2 --db {out}/mc.sqlite",
     "--resume"),
    ("montecarlo-resume-not-sqlite", "montecarlo --resume --sims 1 --uavs 2 "
                                     "--db {in}/notdb.sqlite", "{in}/notdb.sqlite"),
    ("montecarlo-resume-foreign-db", "montecarlo --resume --sims 1 --uavs 2 "
                                     "--db {in}/foreign.sqlite", "{in}/foreign.sqlite"),
    ("montecarlo-into-foreign-db", "montecarlo --sims 1 --uavs 2 --db {in}/foreign.sqlite",
     "{in}/foreign.sqlite"),
    ("montecarlo-db-missing-directory", "montecarlo --sims 1 --uavs 2 --db {out}/no/mc.sqlite",
     "--db"),
    ("report-not-sqlite", "report {in}/notdb.sqlite --out {out}/rep", "{in}/notdb.sqlite"),
    ("report-foreign-db", "report {in}/foreign.sqlite --out {out}/rep", "{in}/foreign.sqlite"),
    ("report-missing-db", "report {in}/missing.sqlite --out {out}/rep", "{in}/missing.sqlite"),
    ("report-db-is-directory", "report {in}/adir --out {out}/rep", "{in}/adir"),
    ("report-out-is-file", "report {in}/foreign.sqlite --out {in}/city.ply", "{in}/city.ply"),
    ("view-not-sqlite", "view {in}/notdb.sqlite", "{in}/notdb.sqlite"),
    # -- round 2 (issue 21): bounded documents, sane numbers, one host rule
    ("info-geojson-nested-100000", "terrain info {in}/deep.geojson",
     "{in}/deep.geojson: nested too deeply"),
    ("info-geojson-nested-100", "terrain info {in}/deepobj.geojson",
     "{in}/deepobj.geojson: nested too deeply"),
    ("info-ply-frame-lon-not-number", "terrain info {in}/lonabc.ply",
     "{in}/lonabc.ply: header comment skylane-frame"),
    ("info-ply-frame-no-pairs", "terrain info {in}/nokv.ply",
     "{in}/nokv.ply: header comment skylane-frame"),
    ("info-ply-frame-lat-out-of-range", "terrain info {in}/lat95.ply", "lat0 in [-90, 90]"),
    ("info-ply-frame-lon-inf", "terrain info {in}/loninf.ply", "{in}/loninf.ply"),
    ("info-ply-frame-no-proj", "terrain info {in}/noproj.ply", "{in}/noproj.ply"),
    ("plan-terrain-ply-frame-bad", "plan {M} --terrain {in}/lonabc.ply", "{in}/lonabc.ply"),
    ("sim-terrain-ply-frame-bad", "sim {M} --terrain {in}/nokv.ply", "{in}/nokv.ply"),
    ("info-ply-vertex-far", "terrain info {in}/far.ply", "{in}/far.ply: 1 vertices lie beyond"),
    ("info-ply-vertex-overflow", "terrain info {in}/overflow.ply",
     "{in}/overflow.ply: 1 vertices have NaN/inf"),
    ("plan-terrain-vertex-far", "plan {M} --terrain {in}/far.ply", "{in}/far.ply"),
    ("montecarlo-seed-negative", "montecarlo --seed -1 --sims 1 --uavs 2 --db {out}/mc.sqlite",
     "--seed"),
    ("montecarlo-seed-huge", "montecarlo --seed 99999999999999999999 --sims 1 --uavs 2 "
                             "--db {out}/mc.sqlite", "--seed"),
    ("montecarlo-band-1e308", "montecarlo --band 0-1e308 --sims 1 --uavs 2 "
                              "--db {out}/mc.sqlite", "--band"),
    ("montecarlo-band-above-limit", "montecarlo --band 100-6000 --sims 1 --uavs 2 "
                                    "--db {out}/mc.sqlite", "--band"),
    ("montecarlo-band-inf", "montecarlo --band 0-inf --sims 1 --uavs 2 --db {out}/mc.sqlite",
     "--band"),
    ("montecarlo-sim-timeout-tiny", "montecarlo --sim-timeout 1e-300 --sims 1 --uavs 2 "
                                    "--db {out}/mc.sqlite", "--sim-timeout"),
    ("montecarlo-sim-timeout-half-second", "montecarlo --sim-timeout 0.5 --sims 1 --uavs 2 "
                                           "--db {out}/mc.sqlite", "--sim-timeout"),
    ("montecarlo-phi-max-out-of-range", "montecarlo --phi-max 89 --sims 1 --uavs 2 "
                                        "--db {out}/mc.sqlite", "--phi-max"),
    ("montecarlo-sensitivity-with-phi-max", "montecarlo --sensitivity --phi-max 45 --sims 1 "
                                            "--uavs 2 --db {out}/mc.sqlite", "--phi-max"),
    ("simulator-host-empty", "simulator --host= --vehicles 1 --duration 1", "--host"),
    ("simulator-host-blank", "simulator --host=   --vehicles 1 --duration 1", "--host"),
    ("simulator-speedup-1e300", "simulator --speedup 1e300 --vehicles 1 --duration 1",
     "--speedup"),
    ("sitl-speedup-1e300", "sitl {M} --speedup 1e300", "--speedup"),
    ("simulator-mission-300-vehicles", "simulator --mission {in}/fleet300.yaml --duration 1",
     "{in}/fleet300.yaml: vehicles: 300 vehicles"),
    ("report-text-in-a-figure", "report {in}/textcol.sqlite --out {out}/rep",
     "{in}/textcol.sqlite: simulations.attempts"),
    # unbounded work asked for by a number
    ("bench-sim-uavs-huge", "bench sim --uavs 100000000", "--uavs: at most 10000"),
    ("montecarlo-sims-huge", "montecarlo --sims 1000000000 --uavs 2 --db {out}/mc.sqlite",
     "--sims: at most 100000"),
    ("montecarlo-min-separation-huge", "montecarlo --min-separation 1e308 --sims 1 --uavs 2 "
                                       "--db {out}/mc.sqlite", "--min-separation"),
    ("bench-prediction-seconds-huge", "bench prediction --seconds 1e300", "--seconds"),
    ("bench-prediction-every-huge", "bench prediction --every 1e300", "--every"),
    ("bench-prediction-vehicles-zero", "bench prediction --vehicles 0", "--vehicles"),
    ("bench-prediction-frames-unknown", "bench prediction --frames bogus", "--frames"),
    ("info-weld-tolerance-huge", "terrain info --weld-tolerance 1e300", "--weld-tolerance"),
    ("info-weld-tolerance-negative", "terrain info --weld-tolerance -1", "--weld-tolerance"),
    ("companion-timeout-huge", "companion {M} --connect tcp:127.0.0.1:{port} --timeout 1e300",
     "--timeout"),
    ("companion-timeout-nan", "companion {M} --connect tcp:127.0.0.1:{port} --timeout nan",
     "--timeout"),
    ("sitl-timeout-huge", "sitl {M} --timeout 1e300", "--timeout"),
    ("sitl-timeout-zero", "sitl {M} --timeout 0", "--timeout"),
    ("simulator-seed-negative", "simulator --seed -1 --vehicles 1 --duration 1", "--seed"),
    ("simulator-base-port-overflow", "simulator --base-port 70000 --vehicles 1 --duration 1",
     "--base-port"),
    ("simulator-base-port-last-vehicle", "simulator --base-port 65535 --vehicles 2 "
                                         "--duration 1", "--base-port"),
    # the simulated world's disturbances (SIM_* bounds)
    ("sitl-wind-speed-huge", "sitl {M} --wind 1e308,0", "SIM_WIND_SPD"),
    ("sitl-wind-speed-nan", "sitl {M} --wind nan,0", "SIM_WIND_SPD"),
    ("sitl-wind-direction-out-of-range", "sitl {M} --wind 5,400", "SIM_WIND_DIR"),
    ("sitl-wind-one-number", "sitl {M} --wind 5", "--wind"),
    ("simulator-wind-not-a-number", "simulator --wind 3,x --vehicles 1 --duration 1", "--wind"),
    ("sitl-turbulence-negative", "sitl {M} --turbulence -1", "SIM_WIND_TURB"),
    ("simulator-turbulence-nan", "simulator --turbulence nan --vehicles 1 --duration 1",
     "SIM_WIND_TURB"),
    ("sitl-gps-noise-nan", "sitl {M} --gps-noise nan", "SIM_GPS1_NOISE"),
    ("sitl-gps-lag-negative", "sitl {M} --gps-lag -5", "SIM_GPS1_LAG_MS"),
    ("sitl-gps-lag-huge", "sitl {M} --gps-lag 1e12", "SIM_GPS1_LAG_MS"),
    ("sitl-mismatch-too-big", "sitl {M} --mismatch 5", "--mismatch"),
    ("sitl-mismatch-negative", "sitl {M} --mismatch -0.5", "--mismatch"),
    # degraded links
    ("sitl-link-latency-negative", "sitl {M} --link-latency -1", "--link-latency"),
    ("sitl-link-latency-huge", "sitl {M} --link-latency 1e9", "--link-latency"),
    ("sitl-link-jitter-nan", "sitl {M} --link-jitter nan", "--link-jitter"),
    ("sitl-link-duplicate-above-one", "sitl {M} --link-duplicate 2", "--link-duplicate"),
    ("sitl-link-reorder-negative", "sitl {M} --link-reorder -0.1", "--link-reorder"),
    ("plan-mode-unknown", "plan {M} --mode fancy", "--mode"),
    ("sim-dt-above-one-second", "sim {M} --dt 2", "--dt"),
]


def _snapshot(*folders: Path) -> dict[str, str]:
    """Every file and folder below ``folders`` with a hash of its contents."""
    seen = {}
    for folder in folders:
        for p in sorted(folder.rglob("*")):
            seen[str(p)] = "dir" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
    return seen


@pytest.mark.parametrize(("name", "argv", "needle"), CASES, ids=[c[0] for c in CASES])
def test_bad_input_exits_2_with_one_line_and_writes_nothing(
        name, argv, needle, inputs, closed_port, tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    monkeypatch.chdir(out)  # a stray file in the working directory counts as written too
    fill = {"in": str(inputs), "out": str(out), "M": str(MISSION), "port": closed_port}
    before = _snapshot(inputs, out)
    code = main([arg.format(**fill) for arg in argv.split()])
    err = capsys.readouterr().err
    assert code == 2, (name, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err and lines[0].startswith("skylane: error: "), err
    assert needle.format(**fill) in lines[0], lines[0]
    assert _snapshot(inputs, out) == before, f"{name} left files behind or changed an input"


def test_catalogue_is_big_enough():
    assert len(CASES) >= 170 and len({c[0] for c in CASES}) == len(CASES)

"""The ``skylane`` command line as a user runs it: real subprocesses, exit codes, JSON last line."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import MANHATTAN_PLY, shared_file


def run(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "companion.cli", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=300)


def last_json(proc: subprocess.CompletedProcess) -> dict:
    return json.loads(proc.stdout.strip().splitlines()[-1])


def assert_user_error(proc: subprocess.CompletedProcess, *needles: str) -> None:
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    for needle in needles:
        assert needle in lines[0]


def test_generate_then_info_roundtrip(tmp_path):
    out = tmp_path / "city.ply"
    gen = run("terrain", "generate", "--seed", "3", "-o", str(out), "--json")
    assert gen.returncode == 0, gen.stderr
    g = last_json(gen)
    assert out.is_file() and g["faces"] > 1000
    info = run("terrain", "info", str(out), "--json")
    assert info.returncode == 0, info.stderr
    d = last_json(info)
    assert {"vertices", "faces", "groups", "bvh_nodes", "bounds", "cleaning"} <= d.keys()
    assert d["raw_faces"] == g["faces"]
    for kind, count in g["injected_defects"].items():
        assert d["cleaning"][kind] == count
    (lo, hi) = np.array(d["bounds"])
    assert lo[2] == pytest.approx(0.0, abs=1e-3) and hi[2] > 100


def test_info_default_city_without_path():
    proc = run("terrain", "info", "--json")
    assert proc.returncode == 0, proc.stderr
    d = last_json(proc)
    assert d["source"].startswith("default city") and d["groups"] > 100


@pytest.mark.manhattan
def test_info_on_manhattan():
    proc = run("terrain", "info", str(shared_file(MANHATTAN_PLY.name)), "--json")
    d = last_json(proc)
    assert d["faces"] == 358_283 and d["vertices"] == 165_623 and d["groups"] == 1841
    assert d["bounds"][1][2] == pytest.approx(443.2, abs=0.01)


def test_bench_collision_small_run_is_exact():
    proc = run("bench", "collision", "--queries", "20000", "--bruteforce", "300", "--json")
    assert proc.returncode == 0, proc.stderr
    d = last_json(proc)
    for key in ("queries", "queries_per_s", "naive_queries_per_s", "speedup_vs_naive",
                "misses_vs_bruteforce", "fcl_queries_per_s"):
        assert key in d
    assert d["queries"] == 20000 and d["misses_vs_bruteforce"] == 0
    assert d["speedup_vs_naive"] > 10


def test_demo_runs_on_default_city():
    proc = run("demo", "--json")
    assert proc.returncode == 0, proc.stderr
    assert "cleaning:" in proc.stdout and "exactness: 0 misses, 0 false hits" in proc.stdout
    flight = last_json(proc)  # the example mission, planned and flown with avoidance
    assert flight["arrived"] == flight["uavs"] == 4 and flight["losses_of_separation"] == 0


# -- bad input: exit 2, one line naming the file/field --------------------------------------------

QUAD_PLY = """ply
format ascii 1.0
element vertex 4
property float x
property float y
property float z
element face 1
property list uchar int vertex_indices
end_header
0 0 0
1 0 0
1 1 0
0 1 0
4 0 1 2 3
"""


def _ply(vertices: str, faces: str, nv: int, nf: int) -> str:
    return (f"ply\nformat ascii 1.0\nelement vertex {nv}\nproperty float x\nproperty float y\n"
            f"property float z\nelement face {nf}\nproperty list uchar int vertex_indices\n"
            f"end_header\n{vertices}{faces}")


@pytest.mark.parametrize(
    ("name", "content", "needle"),
    [
        ("quad.ply", QUAD_PLY, "triangles"),
        ("empty.ply", _ply("", "", 0, 0), "empty"),
        ("nan.ply", _ply("0 0 0\n1 0 nan\n0 1 0\n", "3 0 1 2\n", 3, 1), "NaN"),
        ("inf.obj", "v 0 0 0\nv 1 0 inf\nv 0 1 0\nf 1 2 3\n", "NaN/inf"),
        ("garbage.ply", "this is not a mesh", "not a readable mesh"),
        ("quad.obj", "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n", "triangles"),
        ("garbage.stl", "solid nothing here at all", "mesh"),
    ],
)
def test_bad_mesh_files(tmp_path, name, content, needle):
    path = tmp_path / name
    path.write_text(content)
    proc = run("terrain", "info", str(path), "--json")
    assert_user_error(proc, str(path), needle)


def test_missing_file():
    assert_user_error(run("terrain", "info", "/nonexistent/city.ply"), "no such file")


def test_bad_flag_values():
    assert_user_error(run("bench", "collision", "--queries", "0"), "queries")
    assert_user_error(run("terrain", "frobnicate"), "invalid choice")
    assert_user_error(run("terrain", "info", "--weld-tolerance", "-1"),
                      "--weld-tolerance: must be in [0, 1] m")


def test_generate_into_missing_directory_leaves_nothing(tmp_path):
    out = tmp_path / "missing" / "city.ply"
    assert_user_error(run("terrain", "generate", "-o", str(out)), "does not exist")
    assert not out.parent.exists()


def test_import_without_buildings(tmp_path):
    src = tmp_path / "empty.geojson"
    src.write_text('{"type": "FeatureCollection", "features": []}')
    assert_user_error(run("terrain", "import", str(src), "-o", str(tmp_path / "o.ply")),
                      str(src))
    assert not (tmp_path / "o.ply").exists()

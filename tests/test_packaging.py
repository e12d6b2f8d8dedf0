"""Packaging: the data the program reads ships in the package, ``--version``, packaged examples,
and (slow) a wheel installed into a fresh venv flies a packaged example over MAVLink."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import pytest

from companion.mission import load_mission
from companion.resources import data_path, example_missions, resolve_mission_path
from tests.conftest import REPO


def run(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "companion.cli", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=300)


def test_version_prints_the_installed_version(tmp_path):
    proc = run("--version", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"skylane {version('skylane')}"


def test_shipped_data_lives_in_the_package():
    pkg = REPO / "companion" / "data"
    assert data_path("vehicles.yaml") == pkg / "vehicles.yaml"
    assert {"crossing.yaml", "head-on.yaml", "reorder-3.yaml"} <= set(example_missions())
    # the repository's missions/ is the packaged folder, so README commands keep working
    assert (REPO / "missions").resolve() == (pkg / "missions").resolve()
    # a mission's relative terrain still resolves (through the symlink as well)
    for folder in (REPO / "missions", pkg / "missions"):
        m = load_mission(folder / "reorder-3.yaml")
        assert m.resolved_terrain(folder / "reorder-3.yaml").is_file()


def test_bare_name_resolves_to_a_packaged_example(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    crossing = data_path("missions", "crossing.yaml")
    assert resolve_mission_path("crossing") == crossing
    assert resolve_mission_path("crossing.yaml") == crossing
    assert resolve_mission_path(Path("crossing.yaml")) == crossing
    # a path with a folder, or an unknown name, is left alone (and fails as before)
    assert resolve_mission_path("elsewhere/crossing.yaml") == Path("elsewhere/crossing.yaml")
    assert resolve_mission_path("nosuch") == Path("nosuch")
    # a real file of the same name wins over the packaged example
    (tmp_path / "crossing.yaml").write_text("version: 1\n")
    assert resolve_mission_path("crossing.yaml") == Path("crossing.yaml")


def test_cli_runs_a_packaged_example_by_name(tmp_path):
    proc = run("sim", "reorder-3", "--json", cwd=tmp_path)  # its terrain is packaged too
    assert proc.returncode == 0, proc.stderr
    d = json.loads(proc.stdout.strip().splitlines()[-1])
    assert d["uavs"] == 3 and d["arrived"] == 3 and d["terrain_collisions"] == 0
    bad = run("plan", "nosuch.yaml", cwd=tmp_path)
    assert bad.returncode == 2
    assert bad.stderr.strip() == "skylane: error: nosuch.yaml: no such file"


def _copy_source(dst: Path) -> Path:
    """The source tree without build leftovers, so building never writes into the repo."""
    src = dst / "src"
    shutil.copytree(REPO, src, symlinks=True, ignore=shutil.ignore_patterns(
        ".git", "build", "dist", "*.egg-info", "__pycache__", ".pytest_cache", ".ruff_cache",
        ".hypothesis", "out"))
    return src


@pytest.mark.slow
def test_wheel_in_a_fresh_venv_flies_a_packaged_example(tmp_path):
    src = _copy_source(tmp_path)
    wheels = tmp_path / "wheels"
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps",
                            "--no-build-isolation", "--no-index", "-w", str(wheels), str(src)],
                           capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stdout[-2000:] + build.stderr[-2000:]
    (wheel,) = wheels.glob("skylane-*.whl")

    venv = tmp_path / "venv"
    # dependencies come from this environment (no network); the wheel shadows the editable
    # install of the checkout, which --system-site-packages would otherwise expose
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)],
                   check=True, timeout=300)
    py, skylane = venv / "bin" / "python", venv / "bin" / "skylane"
    inst = subprocess.run([str(py), "-m", "pip", "install", "--no-deps", "--no-index",
                           "--force-reinstall", str(wheel)], capture_output=True, text=True,
                          timeout=600)
    assert inst.returncode == 0, inst.stdout[-2000:] + inst.stderr[-2000:]

    work = tmp_path / "work"  # not the repository: only the installed package can be found
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "numba-cache")
    where = subprocess.run([str(py), "-c", "import companion, simulator; "
                            "print(companion.__file__); print(simulator.__file__)"],
                           capture_output=True, text=True, cwd=work, env=env, timeout=120)
    assert where.returncode == 0, where.stderr
    for f in where.stdout.split():
        assert Path(f).resolve().is_relative_to(venv.resolve()), where.stdout

    ver = subprocess.run([str(skylane), "--version"], capture_output=True, text=True, cwd=work,
                         env=env, timeout=120)
    assert ver.returncode == 0, ver.stderr
    assert ver.stdout.strip() == f"skylane {version('skylane')}"

    # the fresh cache is empty: the companion compiles its kernels before it arms anything
    sitl = subprocess.run([str(skylane), "sitl", "crossing.yaml", "--json", "--log-dir",
                           str(tmp_path / "logs")], capture_output=True, text=True, cwd=work,
                          env=env, timeout=1800)
    assert sitl.returncode == 0, sitl.stdout[-2000:] + sitl.stderr[-2000:]
    d = json.loads(sitl.stdout.strip().splitlines()[-1])
    assert d["uavs"] == 4 and d["arrived"] == d["uavs"], d
    assert d["terrain_collisions"] == 0 and d["losses_of_separation"] == 0, d

"""Files shipped inside the package: vehicle classes, example missions, their terrain.

Why this module: a wheel installs the ``companion`` and ``simulator`` packages, not the
repository around them, so a file found by ``Path(__file__).parents[1] / "data"`` exists in a
checkout but not after ``pip install skylane``. Everything the program reads at run time
therefore lives under ``companion/data/`` (declared as package data in ``pyproject.toml``) and
is found here through :mod:`importlib.resources`, which works the same for a checkout, an
editable install and an installed wheel. The repository's ``missions/`` is a symlink to
``companion/data/missions`` so the documented ``skylane sitl missions/crossing.yaml`` still
works from a checkout.

Callers get real filesystem paths (the simulator and companion run as subprocesses and a
mission's terrain is found relative to the mission file); if the package is ever imported from
somewhere that is not a directory (a zip), the data tree is copied to a temporary directory
once, removed at exit.
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from importlib.resources import files
from importlib.resources.abc import Traversable
from pathlib import Path

_extracted: Path | None = None


def _copy(src: Traversable, dst: Path) -> None:
    if src.is_dir():
        dst.mkdir(parents=True, exist_ok=True)
        for child in src.iterdir():
            _copy(child, dst / child.name)
    else:
        dst.write_bytes(src.read_bytes())


def data_dir() -> Path:
    """The shipped ``companion/data`` directory, on disk."""
    global _extracted
    root = files("companion") / "data"
    if isinstance(root, Path):
        return root
    if _extracted is None:  # pragma: no cover - only for a zipped install
        tmp = Path(tempfile.mkdtemp(prefix="skylane-data-"))
        atexit.register(shutil.rmtree, tmp, ignore_errors=True)
        _copy(root, tmp / "data")
        _extracted = tmp / "data"
    return _extracted


def data_path(*parts: str) -> Path:
    """A shipped file, e.g. ``data_path("vehicles.yaml")``."""
    return data_dir().joinpath(*parts)


def example_missions() -> list[str]:
    """File names of the packaged example missions (``crossing.yaml``, ...), sorted."""
    return sorted(p.name for p in data_path("missions").glob("*.yaml"))


def resolve_mission_path(path: str | os.PathLike) -> Path:
    """The mission file the user means by ``path``.

    An existing file is itself. Otherwise a bare name (no directory part) of a packaged example,
    with or without ``.yaml`` (``crossing``, ``crossing.yaml``), is that example. Anything else
    is returned unchanged, so loading it reports ``<path>: no such file`` as before.
    """
    p = Path(path)
    if p.is_file() or p.name != str(path) or p.name in ("", ".", ".."):
        return p
    name = p.name if p.suffix == ".yaml" else f"{p.name}.yaml"
    example = data_path("missions", name)
    return example if example.is_file() else p

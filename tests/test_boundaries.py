"""Import rules: simulator -> companion only; the autonomy core never touches pymavlink/rerun."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
# Modules at the companion's edge that may talk to the wire or the viewer.
EDGE = ("companion/mavlink/", "companion/telemetry", "companion/runtime", "companion/cli")


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
        elif (isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "import_module"
              and node.args and isinstance(node.args[0], ast.Constant)):
            names.add(str(node.args[0].value).split(".")[0])
    return names


def _modules(package: str) -> list[Path]:
    return sorted((REPO / package).rglob("*.py"))


@pytest.mark.parametrize("path", _modules("companion"), ids=lambda p: str(p.relative_to(REPO)))
def test_companion_never_imports_simulator(path: Path) -> None:
    assert "simulator" not in _imports(path)


@pytest.mark.parametrize("path", _modules("companion"), ids=lambda p: str(p.relative_to(REPO)))
def test_autonomy_core_has_no_wire_or_viewer_imports(path: Path) -> None:
    rel = path.relative_to(REPO).as_posix()
    if rel.startswith(EDGE):
        pytest.skip("edge module")
    assert not _imports(path) & {"pymavlink", "rerun"}


def test_checker_sees_imports(tmp_path: Path) -> None:
    """The rule checker itself must detect the forbidden forms it claims to."""
    src = tmp_path / "m.py"
    src.write_text("import simulator.x\nfrom pymavlink import mavutil\n"
                   "import importlib\nimportlib.import_module('rerun')\n")
    assert {"simulator", "pymavlink", "rerun"} <= _imports(src)


def test_companion_has_modules() -> None:
    assert len(_modules("companion")) > 5

"""QGroundControl .plan export and import."""

from __future__ import annotations

import json

import numpy as np
import pytest

from companion.errors import UserError
from companion.mavlink.geo import GeoFrame
from companion.qgc_plan import export_plan, import_plan

GEO = GeoFrame(40.7475, -73.9885, 0.0)


def test_round_trip(tmp_path):
    route = np.array([[0.0, 0.0, 60.0], [100.0, 300.0, 60.0], [400.0, 350.0, 60.0]])
    path = export_plan(tmp_path / "uav1.plan", route, GEO, 12.0)
    doc = json.loads(path.read_text())
    assert doc["fileType"] == "Plan" and doc["mission"]["firmwareType"] == 3
    assert [i["command"] for i in doc["mission"]["items"]] == [22, 178, 16, 16]
    back = import_plan(path, GEO)
    np.testing.assert_allclose(back.start, [0, 0], atol=0.01)
    np.testing.assert_allclose(back.goal, [400, 350], atol=0.01)
    np.testing.assert_allclose(back.waypoints, [[100, 300]], atol=0.01)
    assert back.altitude_m == 60.0 and back.speed_mps == 12.0


@pytest.mark.parametrize(("content", "needle"), [
    ("not json", "not valid JSON"),
    ('{"fileType": "Mission"}', "fileType"),
    ('{"fileType": "Plan", "mission": {}}', "mission.items"),
    ('{"fileType": "Plan", "mission": {"items": [], "plannedHomePosition": [1, 2]}}',
     "plannedHomePosition"),
    ('{"fileType": "Plan", "mission": {"items": [], "plannedHomePosition": [40, -73, 0]}}',
     "no NAV_WAYPOINT"),
    ('{"fileType": "Plan", "mission": {"plannedHomePosition": [40, -73, 0], "items": '
     '[{"type": "SimpleItem", "command": 16, "params": [0, 0, 0, 0, 95, 0, 50]}]}}',
     "items[0].params"),
])
def test_bad_plans(tmp_path, content, needle):
    path = tmp_path / "bad.plan"
    path.write_text(content)
    with pytest.raises(UserError, match=needle.replace("[", r"\[").replace("]", r"\]")):
        import_plan(path, GEO)


def test_plan_cli_exports_one_file_per_vehicle(tmp_path):
    import subprocess
    import sys

    from tests.conftest import REPO

    proc = subprocess.run([sys.executable, "-m", "companion.cli", "plan",
                           str(REPO / "missions" / "head-on.yaml"), "--export-plan",
                           str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    files = sorted(p.name for p in tmp_path.glob("*.plan"))
    assert files == ["uav1.plan", "uav2.plan"]
    back = import_plan(tmp_path / "uav1.plan", GEO)
    np.testing.assert_allclose(back.goal, [242.4, 437.3], atol=0.05)
    assert back.altitude_m == 60.0

"""A closed door on the shortest route, through the real stack: `mobi experiment missions` for the
two_doors world's lab (a seeded subset of the experiment, one run). The planner's shortest route
goes through door_lab_hall; it must sense that door closed (sonar echoes from its panel), replan
through the T-junction and the branch, and arrive through door_lab_branch within 10 cm of the
lab's goal pose, with no e-stop. Also checks that the experiment command writes its metrics and
figures."""
import json
import subprocess
from pathlib import Path

import pytest

pytestmark = [pytest.mark.integration, pytest.mark.timeout(900)]   # a whole mission: 2-4 min, more under load

ROOT = Path(__file__).resolve().parent.parent


def test_closed_door_sensed_replanned_and_arrived(tmp_path):
    out = tmp_path / "exp"
    proc = subprocess.run([str(ROOT / "scripts" / "mobi"), "experiment", "missions", "--worlds", "two_doors",
                           "--goals", "lab", "--seeds", "1", "--modes", "merge", "--out", str(out)],
                          capture_output=True, text=True, timeout=1200)
    print(proc.stdout[-3000:])
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    m = json.loads((out / "metrics.json").read_text())
    (r,) = m["runs"]
    log = Path(r["run_dir"]) / "demo.log"
    text = log.read_text() if log.exists() else ""
    assert r["success"], (r["message"], text[-4000:])
    assert r["closed_doors_sensed"] == ["door_lab_hall"], (r, text[-4000:])
    assert r["route"] == ["main_hall", "branch"], r["route"]
    assert "door_lab_branch" in r["message"]
    assert r["goal_err_cm"] is not None and r["goal_err_cm"] <= 10.0, r
    assert not r["estop"], r["estop_reason"]
    for png in ("missions.png", "hierarchy.png"):
        data = (out / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000

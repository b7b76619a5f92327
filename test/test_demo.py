"""The main job end to end, exactly as the README gives it: ``scripts/mobi demo``, defaults and
all (lockstep at rate 0, seed 1, the default loop, a bag recorded under ./runs/). It starts the
robot profile through the launcher, drives the loop on odometry and reports odometry against
ground truth with its uncertainty; and ``mobi experiment demo_seeds`` on a small subset of seeds."""
import json
import re
import subprocess
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parent.parent


def test_demo_as_the_readme_gives_it(tmp_path):
    proc = subprocess.run([str(ROOT / "scripts" / "mobi"), "demo"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=600)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-4000:]
    corners = re.findall(r"corner (\d): odom \(\s*([-\d.]+),\s*([-\d.]+).*?truth \(\s*([-\d.]+),\s*([-\d.]+)"
                         r".*?1-sigma \(\s*([\d.]+) cm,\s*([\d.]+) cm.*?NEES\s+([\d.]+)", out)
    assert [c[0] for c in corners] == ["1", "2", "3", "4"], out[-4000:]
    # odometry reached each corner of the commanded loop (3 m x 0.3 m; 2 cm), truth is near it
    expected = [(3.0, 0.0), (3.0, 0.3), (0.0, 0.3), (0.0, 0.0)]
    for (_, ox, oy, tx, ty, sx, sy, nees), (ex, ey) in zip(corners, expected):
        assert abs(float(ox) - ex) < 0.02 and abs(float(oy) - ey) < 0.02
        assert abs(float(tx) - ex) < 0.3 and abs(float(ty) - ey) < 0.3
        assert 0.0 < float(sx) < 10.0 and 0.0 < float(sy) < 15.0   # reported 1-sigma [cm]
        assert float(nees) < 30.0                                   # not absurdly inconsistent
    assert "stopped; exit code 0" in out
    assert "sim: lockstep:" in out and "waited on base" in out    # the launcher's summary
    runs = list((tmp_path / "runs").glob("demo-*"))
    assert len(runs) == 1 and (runs[0] / "bag" / "metadata.yaml").is_file()
    assert (runs[0] / "sim.log").is_file() and (runs[0] / "base.log").is_file()


def test_experiment_demo_seeds_writes_metrics_and_figure(tmp_path):
    proc = subprocess.run([str(ROOT / "scripts" / "mobi"), "experiment", "demo_seeds", "--seeds", "3",
                           "--no-record", "--out", str(tmp_path / "exp")],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    assert "[experiment] 1/1 seed 3: exit 0, 4 corners" in proc.stdout
    m = json.loads((tmp_path / "exp" / "metrics.json").read_text())
    assert m["passed"] == 1 and m["failed"] == 0 and len(m["runs"][0]["corners"]) == 4
    assert 0.0 < m["mean_nees"] < 30.0
    png = (tmp_path / "exp" / "demo_seeds.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000

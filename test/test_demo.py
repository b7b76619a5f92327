"""The main job end to end: `mobi demo` starts the robot profile through the launcher, drives a
(short) loop on odometry and reports odometry against ground truth with its uncertainty."""
import re
import subprocess
import sys

import pytest

pytestmark = pytest.mark.integration


def test_demo_drives_loop_and_reports(tmp_path, ros_domain_id):
    run_dir = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "mobi_launch.cli", "demo", "--length", "1.5", "--width", "0.4",
         "--no-record", "--domain", str(ros_domain_id), "--run-dir", str(run_dir), "--timeout", "240"],
        capture_output=True, text=True, timeout=300)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-4000:]
    corners = re.findall(r"corner (\d): odom \(\s*([-\d.]+),\s*([-\d.]+).*?truth \(\s*([-\d.]+),\s*([-\d.]+)"
                         r".*?1-sigma \(\s*([\d.]+) cm,\s*([\d.]+) cm.*?NEES\s+([\d.]+)", out)
    assert [c[0] for c in corners] == ["1", "2", "3", "4"], out[-4000:]
    # odometry reached each corner of the commanded loop (2 cm tolerance), truth is near it
    expected = [(1.5, 0.0), (1.5, 0.4), (0.0, 0.4), (0.0, 0.0)]
    for (_, ox, oy, tx, ty, sx, sy, nees), (ex, ey) in zip(corners, expected):
        assert abs(float(ox) - ex) < 0.03 and abs(float(oy) - ey) < 0.03
        assert abs(float(tx) - ex) < 0.25 and abs(float(ty) - ey) < 0.25
        assert 0.0 < float(sx) < 10.0 and 0.0 < float(sy) < 10.0   # reported 1-sigma [cm]
        assert float(nees) < 30.0                                   # not absurdly inconsistent
    assert "stopped; exit code 0" in out
    assert (run_dir / "sim.log").is_file() and (run_dir / "base.log").is_file()

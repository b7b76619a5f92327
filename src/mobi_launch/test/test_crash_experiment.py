"""`mobi experiment crash` without running a mission: a run's record from a demo's text and a fake
run directory (restart time from launcher.log, merges from worldmodel.log), the figure, bad options."""
import json
import subprocess
import sys
from datetime import datetime, timezone

from mobi_launch import crash

DEMO = """\
[demo] go_to office_105
[demo] ARRIVED: arrived at office_105 via corridor_1 through door_105; pose in map (10.981, 2.239, 90.3 deg)
[demo] route taken (building level): corridor_1
[demo] truth          ( 10.982,   2.199,   90.7 deg) in map
[demo] odometry alone ( 10.565,   3.459,   98.3 deg)  error to truth 132.7 cm,  7.60 deg
[demo] filtered       ( 10.981,   2.239,   90.3 deg)  error to truth   3.9 cm, -0.35 deg
[demo] stops sensed and merged: 3 frames (2 merges), 41 points, 15 seen from more than one stop; 2 walls, 1 halls, 6 doors found
[demo] final pose to office_105's goal pose (1.2 m in through door_105): 1.8 cm, 0.7 deg (truth)
"""


def test_a_run_record_from_its_logs(tmp_path):
    run = tmp_path / "worldmodel-seed1"
    run.mkdir()
    (run / "launcher.log").write_text(
        "2026-12-17T14:50:00.000+00:00 started worldmodel (pid 100): python -m mobi_worldmodel.worldmodel_node\n"
        "2026-12-17T14:51:00.500+00:00 worldmodel (pid 100) FAILED: killed by signal 9 (SIGKILL), exit code -9\n"
        "2026-12-17T14:51:01.250+00:00 started worldmodel (pid 200): python -m mobi_worldmodel.worldmodel_node\n")
    (run / "worldmodel.log").write_text(
        "[INFO] [1.0] [worldmodel]: sense F_0: 6 views\n[INFO] [2.0] [worldmodel]: sense F_1: 6 views\n[ERROR] [2.5] [worldmodel]: sense F_2: stereo/capture: no answer within 30 s\n"
        "--- start 2\n[INFO] [3.0] [worldmodel]: restored 2 frames\n[INFO] [4.0] [worldmodel]: sense F_2: 6 views\n")
    t_kill = datetime(2026, 12, 17, 14, 51, 0, 500000, tzinfo=timezone.utc).timestamp()
    r = crash.analyse("worldmodel", run, DEMO, 100, t_kill)
    assert r["outcome"] == "ARRIVED" and r["goal_err_cm"] == 1.8 and r["frames"] == 3
    assert r["merged_frames_logged"] == 3 and r["frames_missing"] == 0
    assert abs(r["kill_to_restart_s"] - 0.75) < 1e-3
    r2 = crash.analyse("worldmodel", run, DEMO.replace("3 frames (2", "2 frames (1"), 100, t_kill)
    assert r2["frames_missing"] == 1                     # a merge the final map lacks
    fig = crash.figure([dict(r, seed=1), dict(r2, node="planner", outcome="FAILED", seed=1)], tmp_path)
    assert fig.is_file() and fig.stat().st_size > 10_000


def test_the_command_refuses_unknown_nodes():
    p = subprocess.run([sys.executable, "-m", "mobi_launch.cli", "experiment", "crash", "--nodes", "sim"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "not an offboard node" in p.stderr and "Traceback" not in p.stderr
    p = subprocess.run([sys.executable, "-m", "mobi_launch.cli", "experiment", "crash", "--help"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and "SIGKILL" in p.stdout

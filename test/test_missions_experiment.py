"""`mobi experiment missions` without running a mission: the demo's report parsed from captured text,
planner.log, a fake run directory with a small bag, the summary, the figures, --help."""
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mobi_launch import missions

ARRIVED = """\
[demo] run dir /tmp/demo3 (ROS_DOMAIN_ID=72); starting the sim profile + recorder, lockstep at rate 0
[demo] waiting for the planner ...
[demo] go_to office_105
[demo] route (building level): corridor_1
[demo] [   40 s] leg 1: corridor_1 at 3.26 m
[demo] ARRIVED: arrived at office_105 via corridor_1 through door_105; pose in map (10.981, 2.239, 90.3 deg)
[demo] route taken (building level): corridor_1
[demo] truth          ( 10.982,   2.199,   90.7 deg) in map
[demo] odometry alone ( 10.565,   3.459,   98.3 deg)  error to truth 132.7 cm,  7.60 deg
[demo] filtered       ( 10.981,   2.239,   90.3 deg)  error to truth   3.9 cm, -0.35 deg
[demo] stops sensed and merged: 6 frames (5 merges), 41 points, 15 seen from more than one stop; 2 walls, 1 halls, 6 doors found
[demo] final pose to office_105's goal pose (1.2 m in through door_105): 1.8 cm, 0.7 deg (truth)
[demo] bag: /tmp/demo3/bag  (inspect with: scripts/mobi bag info /tmp/demo3/bag)
[demo] logs: /tmp/demo3  (wall 179 s)
"""

FAILED = """\
[demo] go_to lab
[demo] route (building level): main_hall -> branch
[demo] FAILED: no route: every door of lab is closed: door_lab_hall (sensed closed)
[demo] route taken (building level): -
[demo] truth          (  3.000,   0.100,  -2.0 deg) in map
[demo] odometry alone (  3.100,   0.200,  -1.0 deg)  error to truth  14.1 cm,  1.00 deg
[demo] e-stop active at the end: bumper front
[demo] logs: /tmp/x  (wall 90 s)
"""

PLANNER_LOG = """\
[INFO] [1.0] [planner]: route: building: main_hall   (3.0 m)
[WARN] [2.0] [planner]: replan: door_lab_hall is closed (sensed: sonar echoes from its panel)
[WARN] [3.0] [planner]: replan 1: obstruction on leg 2: bumper
[WARN] [4.0] [planner]: replan: door_lab_hall is closed (sensed: sonar echoes from its panel)
[WARN] [5.0] [planner]: replan: door_x: could not pass (blocked)
"""


def test_parse_arrived():
    r = missions.parse_demo(ARRIVED)
    assert r["outcome"] == "ARRIVED" and r["message"].startswith("arrived at office_105 via corridor_1")
    assert r["route"] == ["corridor_1"]
    assert r["truth"] == [10.982, 2.199, 90.7]
    assert r["odometry_err_cm"] == 132.7 and r["odometry_err_deg"] == 7.6
    assert r["filtered_err_cm"] == 3.9 and r["filtered_err_deg"] == -0.35
    assert r["stops"] == {"frames": 6, "merges": 5, "points": 41, "multi_view_points": 15, "walls": 2, "halls": 1,
                          "doors": 6}
    assert r["goal_err_cm"] == 1.8 and r["goal_err_deg"] == 0.7
    assert r["estop"] is None and r["problems"] == []


def test_parse_failed_and_empty():
    r = missions.parse_demo(FAILED)
    assert r["outcome"] == "FAILED" and "every door of lab is closed" in r["message"]
    assert r["route"] == []                              # the route taken: none (the feedback line is not it)
    assert r["filtered_err_cm"] is None and r["goal_err_cm"] is None and r["stops"] is None
    assert r["odometry_err_cm"] == 14.1
    assert r["estop"] == "bumper front"
    r = missions.parse_demo("[demo] gave up: timed out waiting for the mission to lab\n")
    assert r["outcome"] is None and r["problems"] == ["gave up: timed out waiting for the mission to lab"]


def test_parse_planner_log():
    p = missions.parse_planner_log(PLANNER_LOG)
    assert p["closed_doors_sensed"] == ["door_lab_hall"]
    assert p["replans"] == 4


def test_goals_worlds_and_commands(tmp_path):
    from mobi_sim.world import load_world
    w = missions.world_path("default_hallway")
    assert w.name == "default_hallway.yaml" and w.exists()
    goals = missions.open_goals(load_world(w))
    assert "office_105" in goals and "office_101" not in goals        # door_101 is closed
    with pytest.raises(ValueError, match="not one of the shipped worlds"):
        missions.world_path("no_such_world")
    with pytest.raises(ValueError, match="no such file"):
        missions.world_path(str(tmp_path / "x.yaml"))
    cmd = missions.demo_command(w, "office_105", 3, "odometry", tmp_path / "r")
    assert cmd[1:4] == ["-m", "mobi_launch.cli", "demo"]
    assert cmd[cmd.index("--seed") + 1] == "3" and "--no-merge" in cmd and "--no-record" not in cmd
    assert cmd[cmd.index("--plan") + 1].endswith("plans/default_hallway.yaml")
    assert "--no-merge" not in missions.demo_command(w, "office_105", 3, "merge", tmp_path / "r")
    (tmp_path / "out" / "default_hallway" / "office_105" / "seed1-merge").mkdir(parents=True)
    d = missions.run_dir_for(tmp_path / "out", "default_hallway", "office_105", 1, "merge")
    assert d.name == "seed1-merge-2"


def _serialize(msg):
    from rclpy.serialization import serialize_message
    return serialize_message(msg)


def fake_run_dir(tmp_path: Path, world) -> Path:
    """A run dir as the demo leaves it: planner.log and a bag with the truth and a world model whose
    hall and doors are close to the default hallway's (start (1, 0, 0): map = world - (1, 0))."""
    from geometry_msgs.msg import Pose
    from mobi_bag.storage import BagWriter
    from mobi_interfaces.msg import WorldModel, WorldObject
    from nav_msgs.msg import Odometry

    run = tmp_path / "run"
    run.mkdir()
    (run / "planner.log").write_text(PLANNER_LOG)
    with BagWriter(run / "bag") as w:
        gt = w.add_topic("/sim/ground_truth", "nav_msgs/msg/Odometry")
        wm = w.add_topic("/worldmodel/map", "mobi_interfaces/msg/WorldModel")
        t = 0
        for x in np.linspace(1.0, 12.0, 40):       # along the corridor's centre, world frame
            o = Odometry()
            o.pose.pose = Pose()
            o.pose.pose.position.x = float(x)
            o.pose.pose.orientation.w = 1.0
            t += 100_000_000
            w.write(gt, t, _serialize(o))
        m = WorldModel()
        m.header.frame_id = "map"
        m.frames = ["F_0", "F_1"]
        objs = [WorldObject(id=1, kind=WorldObject.KIND_HALL, name="corridor_1", frame="map",
                            values=[2.01, math.radians(0.2), 0.01]),
                WorldObject(id=9, kind=WorldObject.KIND_WALL, name="", frame="map", values=[1.0, math.pi / 2])]
        k = 10
        for d in world.doors:
            c = np.asarray(d["center"]) - [1.0, 0.0]
            if abs(c[1]) <= 1.01 and c[0] <= 12.0:
                objs.append(WorldObject(id=k, kind=WorldObject.KIND_DOOR, name=d["id"], frame="map",
                                        values=[float(c[0]) + 0.03, float(c[1]), 0.9],
                                        state=1 if d["id"] == "door_105" else 0))
                k += 1
        objs.append(WorldObject(id=k, kind=WorldObject.KIND_DOOR, name="", frame="map", values=[5.0, 1.0, 0.9]))
        m.objects = objs
        w.write(wm, t, _serialize(WorldModel(header=m.header, frames=["F_0"])))   # an earlier map: not the one scored
        w.write(wm, t + 1, _serialize(m))
    return run


def test_fake_run_dir_analysis_summary_and_figures(tmp_path):
    from mobi_sim.world import load_world
    world = load_world(missions.world_path("default_hallway"))
    run = fake_run_dir(tmp_path, world)
    meta = {"world": "default_hallway", "goal": "office_105", "seed": 1, "mode": "merge"}
    r = missions.analyse_run(run, ARRIVED, 0, world, meta)
    r["wall_s"] = 179.0
    assert r["success"] and r["goal_err_cm"] == 1.8 and r["filtered_err_cm"] == 3.9 and r["odometry_err_cm"] == 132.7
    assert r["closed_doors_sensed"] == ["door_lab_hall"] and r["replans"] == 4 and not r["estop"]
    h = r["hierarchy"]
    assert "error" not in h, h
    s = h["summary"]
    assert s["halls_passed"] == 1 and s["halls_found"] == 1
    assert s["hall_width_err_cm_max"] == pytest.approx(1.0)
    assert s["hall_direction_err_deg_max"] == pytest.approx(0.2)
    # the path runs x = 0..11 in map: doors 101..106 within 2 m (107 and 108, 4 m past its end, are not)
    assert s["doors_passed"] == 6
    assert s["door_recall"] == 1.0
    assert s["door_precision"] == pytest.approx(6 / 7)      # the unnamed door at (5, 1) is not there
    assert s["door_centre_err_cm_max"] == pytest.approx(3.0)
    assert s["door_state_accuracy"] == 1.0
    line = missions.progress_line(1, 2, r)
    assert line.startswith("[experiment] 1/2 default_hallway office_105 seed 1 merge: ARRIVED 1.8 cm from the goal")
    assert "4 replans" in line and "door_lab_hall closed" in line and line.endswith("[179 s]")

    f = missions.analyse_run(tmp_path / "missing", FAILED, 1, world, {**meta, "mode": "odometry"})
    f["wall_s"] = 90.0
    assert not f["success"] and f["estop"] and "error" in f["hierarchy"]
    assert "FAILED (exit 1: no route" in missions.progress_line(2, 2, f)

    runs = [r, f]
    metrics = missions.write_outputs(runs, tmp_path, {"seeds": [1]})
    m = metrics["summary"]["default_hallway"]
    assert m["merge"]["success_rate"] == 1.0 and m["merge"]["within_10cm"] == 1.0
    assert m["merge"]["goal_err_cm"] == {"n": 1, "mean": 1.8, "max": 1.8}
    assert m["merge"]["within_bounds"] == {"hall_width": True, "hall_direction": True, "door_centre": True,
                                           "door_precision": False, "door_recall": True}
    assert m["odometry"]["success_rate"] == 0.0 and m["odometry"]["estops"] == 1
    assert m["odometry"]["goal_err_cm"]["n"] == 0 and m["odometry"]["within_10cm"] == 0.0
    on_disk = json.loads((tmp_path / "metrics.json").read_text())
    assert on_disk["runs"][0]["hierarchy"]["summary"]["doors_passed"] == 6
    paths = missions.figures(runs, metrics["summary"], tmp_path)
    assert [p.name for p in paths] == ["missions.png", "hierarchy.png"]
    assert all(p.stat().st_size > 10_000 for p in paths)


def test_help_through_the_cli():
    out = subprocess.run([sys.executable, "-m", "mobi_launch.cli", "experiment", "missions", "--help"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    for opt in ("--worlds", "--goals", "--seeds", "--modes", "--out"):
        assert opt in out.stdout
    listed = subprocess.run([sys.executable, "-m", "mobi_launch.cli", "experiment", "--help"],
                            capture_output=True, text=True, timeout=60)
    assert listed.returncode == 0 and "missions" in listed.stdout


def test_bad_arguments_fail_before_any_run(tmp_path):
    for bad in (["--modes", "merge,sonar"], ["--worlds", "no_such_world"], ["--seeds", "3-1"]):
        with pytest.raises(SystemExit) as e:
            missions.main([*bad, "--out", str(tmp_path / "o")])
        assert e.value.code == 2


def _stand_in_demo(monkeypatch, script: str):
    """run_one with a stand-in for the demo: a real process that prints the demo's lines."""
    monkeypatch.setattr(missions, "demo_command", lambda *a: [sys.executable, "-u", "-c", script])


def test_run_one_relays_the_mission_start_and_keeps_both_streams(tmp_path, monkeypatch, capsys):
    from mobi_sim.world import load_world
    world_file = missions.world_path("default_hallway")
    script = ("import sys\n"
              f"sys.stdout.write({ARRIVED!r})\n"
              "print('a warning', file=sys.stderr)\n")
    _stand_in_demo(monkeypatch, script)
    r = missions.run_one(world_file, load_world(world_file), "office_105", 1, "merge", tmp_path, timeout=60.0)
    said = capsys.readouterr().out
    assert "[experiment] default_hallway office_105 seed 1 merge: go_to office_105 (stack up after " in said
    assert r["exit"] == 0 and r["success"] and r["goal_err_cm"] == 1.8
    log = (Path(r["run_dir"]) / "demo.log").read_text()
    assert log.startswith(ARRIVED) and log.endswith("--- stderr\na warning\n")


def test_run_one_stops_a_demo_past_its_timeout(tmp_path, monkeypatch, capsys):
    from mobi_sim.world import load_world
    world_file = missions.world_path("default_hallway")
    # the stand-in ends at SIGINT as the demo does (it stops its stack), saying so; the timeout
    # leaves it ample time to start and set its handler on a loaded machine
    script = ("import signal, sys, threading\n"
              "done = threading.Event()\n"
              "signal.signal(signal.SIGINT, lambda *a: done.set())\n"
              "print('[demo] go_to office_105', flush=True)\n"
              "done.wait(60)\n"
              "print('[demo] SIGINT: stopping the stack', flush=True)\n"
              "sys.exit(130)\n")
    _stand_in_demo(monkeypatch, script)
    r = missions.run_one(world_file, load_world(world_file), "office_105", 2, "merge", tmp_path, timeout=10.0)
    assert "seed 2 merge: go_to office_105" in capsys.readouterr().out
    assert r["exit"] == 130 and not r["success"]
    log = (Path(r["run_dir"]) / "demo.log").read_text()
    assert "[demo] SIGINT: stopping the stack" in log and "[experiment] killed after 10 s" in log

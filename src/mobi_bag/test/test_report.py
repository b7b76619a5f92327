"""`mobi report` on a bag built here with the MCAP writer: a scripted run whose every number is known
(final errors, the stops' uncertainty before and after the merge, the map's counts, a lost stretch
of odometry, a bumper press, a contact, an e-stop); a copy truncated mid-chunk; paths that are not
bags. The report of the demo's own bag is checked in test/test_demo.py."""
from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from mobi_bag import report
from mobi_bag.mcap_io import scan_mcap
from mobi_bag.storage import BagWriter
from mobi_common import se2

DT = 20_000_000                       # [ns] 50 Hz
N = 300
T = [20_000_000 + i * DT for i in range(N)]
X0_WORLD = np.array([2.0, 3.0, 0.5])  # the robot's start in the simulator's world
LOST = range(150, 155)                # odometry messages not recorded
STOPS = (0, 100, 200)                 # odometry index of each stop F_0, F_1, F_2
M2O = [np.zeros(3), np.array([0.005, -0.01, 0.0]), np.array([0.01, -0.02, 0.0])]
PRIOR_SIG = [None, (0.03, 0.04, 0.02), (0.05, 0.06, 0.03)]    # before the merge (x, y [m], theta [rad])
POST_SIG = [(0.0, 0.0, 0.0), (0.01, 0.012, 0.005), (0.011, 0.013, 0.006)]


def _stamp(h, t):
    h.stamp.sec, h.stamp.nanosec = divmod(t, 1_000_000_000)


def _quat(o, yaw):
    o.z, o.w = math.sin(yaw / 2), math.cos(yaw / 2)


def odo(i):
    x = i / (N - 1)
    return np.array([1.05 * x, 0.02 * x, 0.01 * x])


def _pose_msg(cls, t, frame, p, cov3, child=None):
    m = cls()
    _stamp(m.header, t)
    m.header.frame_id = frame
    if child is not None:
        m.child_frame_id = child
    m.pose.pose.position.x, m.pose.pose.position.y = float(p[0]), float(p[1])
    _quat(m.pose.pose.orientation, float(p[2]))
    c6 = np.zeros((6, 6))
    c6[np.ix_([0, 1, 5], [0, 1, 5])] = cov3
    m.pose.covariance = [float(v) for v in c6.reshape(-1)]
    return m


def scripted_messages():
    """[(topic, type, t, msg)] of the scripted run, in time order."""
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TransformStamped
    from nav_msgs.msg import Odometry, Path
    from rcl_interfaces.msg import Log

    from mobi_common.description import load_robot
    from mobi_interfaces.msg import (BumperState, Contact, ContactArray, EStop, FrameTransform, Gaussian2,
                                     SonarReading, SonarScan, VerticalEdge, VerticalEdgeArray, WorldModel,
                                     WorldObject, WorldPoint)
    from mobi_sim.world import load_world
    from mobi_sonar.evaluation import simulate_scan

    out = []
    for i, t in enumerate(T):
        x = i / (N - 1)
        out.append(("/sim/ground_truth", "nav_msgs/msg/Odometry", t,
                    _pose_msg(Odometry, t, "map", se2.compose(X0_WORLD, [x, 0.0, 0.0]), np.zeros((3, 3)), "base_link")))
        if i not in LOST:
            out.append(("/odom", "nav_msgs/msg/Odometry", t,
                        _pose_msg(Odometry, t, "odom", odo(i), np.diag([(0.01 * x) ** 2, (0.02 * x) ** 2, (0.01 * x) ** 2]),
                                  "base_link")))
        b = BumperState()
        _stamp(b.header, t)
        b.header.frame_id = "base_link"
        b.pressed = [k == 3 and 250 <= i < 260 for k in range(12)]
        out.append(("/bumpers", "mobi_interfaces/msg/BumperState", t, b))
        k = max(j for j, s in enumerate(STOPS) if s <= i)             # the last stop at or before i
        if i % 5 == 0 and i > 0:                                         # filtered pose, 10 Hz
            if i in STOPS:                                               # the odometry prediction at the stop
                k_prev = STOPS.index(i) - 1
                cov = np.diag(np.square(PRIOR_SIG[STOPS.index(i)]))
                p = se2.compose(M2O[k_prev], odo(i))
            else:
                cov = np.diag(np.square(POST_SIG[k])) + 1e-6 * np.eye(3)
                p = se2.compose(M2O[k], odo(i))
            out.append(("/worldmodel/pose", "geometry_msgs/msg/PoseWithCovarianceStamped", t,
                        _pose_msg(PoseWithCovarianceStamped, t, "map", p, cov)))
        if i in STOPS:                                                   # the stop's merge, 5 ms later
            n = STOPS.index(i)
            tm = t + 5_000_000
            tf = TransformStamped()
            _stamp(tf.header, tm)
            tf.header.frame_id, tf.child_frame_id = "map", "odom"
            tf.transform.translation.x, tf.transform.translation.y = float(M2O[n][0]), float(M2O[n][1])
            _quat(tf.transform.rotation, float(M2O[n][2]))
            out.append(("/worldmodel/map_to_odom", "geometry_msgs/msg/TransformStamped", tm, tf))
            wm = WorldModel()
            _stamp(wm.header, tm)
            wm.header.frame_id = "map"
            wm.frames = [f"F_{j}" for j in range(n + 1)]
            for j in range(n + 1):
                X = se2.compose(M2O[j], odo(STOPS[j]))
                wm.transforms.append(FrameTransform(parent="map", child=f"F_{j}", x=float(X[0]), y=float(X[1]),
                                                    theta=float(X[2]),
                                                    covariance=[float(v) for v in np.diag(np.square(POST_SIG[j])).reshape(-1)]))
            for j in range(4 + n):
                obs = 3 if j < 2 else 1
                wm.points.append(WorldPoint(id=j, frame="map", source=WorldPoint.SOURCE_STEREO, observations=obs,
                                            position=Gaussian2(x=0.3 * j, y=1.0 if j % 2 else -1.0,
                                                               covariance=[0.01 ** 2, 0.0, 0.0, 0.03 ** 2])))
            wm.objects = [WorldObject(id=100, kind=WorldObject.KIND_WALL, geometry=[0.0, 1.0, 1.0, 1.0]),
                          WorldObject(id=101, kind=WorldObject.KIND_HALL, geometry=[0.0, 0.0, 1.0, 0.0]),
                          WorldObject(id=102, kind=WorldObject.KIND_DOOR, geometry=[0.5, 1.0, 0.1, 1, 0.9, 1, 0.5, 2]),
                          WorldObject(id=103, kind=WorldObject.KIND_DOOR, geometry=[0.7, -1.0, 0.3, -1, 1.1, -1, 0.7, -2])]
            out.append(("/worldmodel/map", "mobi_interfaces/msg/WorldModel", tm, wm))
    # a rotational scan (the sonar model's echoes in the default building), stereo, contact, e-stop
    world = load_world(None)
    sim = simulate_scan(world, world.robot_start, load_robot(), seed=3, steps=24, reads=2)
    sc = SonarScan()
    _stamp(sc.header, T[100])
    sc.header.frame_id, sc.sensor_frame_prefix = "F_1", "sonar_"
    sc.field_of_view, sc.min_range, sc.max_range = math.radians(30), 0.15, 10.0
    d = sim.data
    for j in range(len(d)):
        r = SonarReading(sensor=int(d.sensor[j]), bearing=float(d.bearing[j]), range=float(d.range[j]))
        _stamp(r, T[100])
        r.robot_pose.x, r.robot_pose.y, r.robot_pose.theta = (float(v) for v in d.pose[j])
        r.robot_pose_covariance = [float(v) for v in d.pose_cov[j].reshape(-1)]
        sc.readings.append(r)
    out.append(("/sonar/scan", "mobi_interfaces/msg/SonarScan", T[101], sc))
    for topic in ("/stereo/verticals", "/sim/truth/verticals"):
        va = VerticalEdgeArray(pan=0.4)
        _stamp(va.header, T[60])
        va.header.frame_id = "base_link"
        for j in range(3):
            e = VerticalEdge(x=2.0 + j, y=0.5 * j - 0.5, covariance=[0.02 * (j + 1), 0.005, 0.005, 0.004])
            if topic.startswith("/sim"):
                e.x += 0.03
            va.edges.append(e)
        out.append((topic, "mobi_interfaces/msg/VerticalEdgeArray", T[61], va))
    ca = ContactArray()
    _stamp(ca.header, T[252])
    ca.contacts = [Contact(kind=Contact.KIND_SINGLE, bumpers=[3], normal=0.0, normal_sigma=0.1)]
    out.append(("/bumpers/contacts", "mobi_interfaces/msg/ContactArray", T[252], ca))
    for i, active in ((0, False), (253, True)):
        e = EStop(active=active, reason=EStop.REASON_BUMPER if active else 0,
                  reason_text="unexpected bumper press" if active else "")
        _stamp(e.header, T[i])
        out.append(("/base/estop", "mobi_interfaces/msg/EStop", T[i], e))
    route = Path()
    _stamp(route.header, T[1])
    route.header.frame_id = "map"
    for x in (0.0, 0.5, 1.0):
        ps = PoseStamped()
        ps.pose.position.x = x
        route.poses.append(ps)
    out.append(("/planner/route", "nav_msgs/msg/Path", T[1], route))
    lg = Log(name="planner", msg="go_to succeeded: arrived at office_105 via corridor_1 through door_105; pose")
    out.append(("/rosout", "rcl_interfaces/msg/Log", T[290], lg))
    out.sort(key=lambda r: r[2])
    return out


def write(path: Path, msgs, chunk_size=30_000) -> Path:
    with BagWriter(path, chunk_size=chunk_size) as w:
        handles = {}
        for topic, typ, t, m in msgs:
            if topic not in handles:
                handles[topic] = w.add_topic(topic, typ)
            w.write(handles[topic], t, serialize_message(m))
    return path


@pytest.fixture(scope="module")
def messages():
    return scripted_messages()


@pytest.fixture(scope="module")
def scripted(tmp_path_factory, messages):
    d = tmp_path_factory.mktemp("report")
    bag = write(d / "bag", messages)
    assert report.main([str(bag), "--out", str(d / "out")]) == 0
    return bag, d / "out", json.loads((d / "out" / "metrics.json").read_text())


def test_final_errors_and_map_counts_are_the_scripted_ones(scripted):
    _, _, m = scripted
    f = m["final"]
    assert f["truth"]["x"] == pytest.approx(1.0, abs=1e-9) and f["truth"]["y"] == pytest.approx(0.0, abs=1e-9)
    assert f["truth"]["theta_deg"] == pytest.approx(0.0, abs=1e-9)
    assert f["odometry"]["error"]["pos_cm"] == pytest.approx(100 * math.hypot(0.05, 0.02), abs=1e-6)
    assert f["odometry"]["error"]["heading_deg"] == pytest.approx(math.degrees(0.01), abs=1e-6)
    # filtered = the last map->odom (0.01, -0.02, 0) composed with the last odometry (1.05, 0.02, 0.01)
    assert (f["filtered"]["x"], f["filtered"]["y"]) == (pytest.approx(1.06, abs=1e-9), pytest.approx(0.0, abs=1e-9))
    assert f["filtered"]["error"]["pos_cm"] == pytest.approx(6.0, abs=1e-6)
    assert m["map"] == {"frames": 3, "merges": 2, "points": 6, "merged_points": 2, "walls": 1, "halls": 1, "doors": 2}
    assert m["mission"]["success"] is True and m["mission"]["place"] == "office_105"
    assert m["goal"]["goal"] == "office_105" and m["goal"]["door"] == "door_105"


def test_stops_before_and_after_the_merge(scripted):
    _, _, m = scripted
    st = m["stops"]
    assert [s["frame"] for s in st] == ["F_0", "F_1", "F_2"]
    assert st[0]["before"] is None                       # F_0 = map: nothing before it
    for k in (1, 2):
        b, a = st[k]["before"], st[k]["after"]
        assert b["sigma_x_cm"] == pytest.approx(100 * PRIOR_SIG[k][0]) and b["sigma_y_cm"] == pytest.approx(100 * PRIOR_SIG[k][1])
        assert b["sigma_theta_deg"] == pytest.approx(math.degrees(PRIOR_SIG[k][2]))
        assert a["sigma_x_cm"] == pytest.approx(100 * POST_SIG[k][0]) and a["sigma_theta_deg"] == pytest.approx(math.degrees(POST_SIG[k][2]))
        assert st[k]["before_pose"] == pytest.approx(list(se2.compose(M2O[k - 1], odo(STOPS[k]))))
        assert st[k]["odometry"]["sigma_y_cm"] == pytest.approx(2.0 * STOPS[k] / (N - 1), rel=1e-6)
        # against the truth when the frame was made (offline): the error and its NEES
        X = se2.compose(M2O[k], odo(STOPS[k]))
        d = se2.difference(X, np.array([STOPS[k] / (N - 1), 0.0, 0.0]))
        e = st[k]["truth_error"]
        assert e["position_cm"] == pytest.approx(100 * math.hypot(d[0], d[1]), abs=1e-6)
        assert e["heading_deg"] == pytest.approx(math.degrees(d[2]), abs=1e-6)
        assert e["nees"] == pytest.approx(float(np.sum(d ** 2 / np.square(POST_SIG[k]))), rel=1e-6)
    assert st[0]["truth_error"]["nees"] is None and st[0]["truth_error"]["position_cm"] == pytest.approx(0.0, abs=1e-9)


def test_rates_losses_events_and_figures(scripted):
    _, out, m = scripted
    od = m["topics"]["/odom"]
    assert od["count"] == N - len(LOST) and od["period_source"] == "header stamp" and od["periodic"]
    assert od["median_period_s"] == pytest.approx(0.02) and od["gaps"] == 1 and od["missing_estimate"] == len(LOST)
    assert od["max_gap_s"] == pytest.approx(0.02 * (len(LOST) + 1))
    gt = m["topics"]["/sim/ground_truth"]
    assert gt["count"] == N and gt["gaps"] == 0 and gt["missing_estimate"] == 0
    assert gt["rate_hz"] == pytest.approx(50.0)
    ev = m["events"]
    assert ev["estop_latched"] == 1 and ev["contacts"] == 1 and ev["contact_messages"] == 1
    assert ev["bumper_presses"] == [{"bumper": 3, "start_s": pytest.approx(T[250] / 1e9),
                                     "end_s": pytest.approx(T[260] / 1e9)}]
    assert m["sonar"]["scans"] == 1 and m["sonar"]["per_scan"][0]["lines"] >= 1
    assert m["stereo"]["figure_view"]["edges"] == 3 and m["stereo"]["figure_view"]["truth_edges"] == 3
    assert list(m["figures"]) == ["route", "fig7_sonar", "fig9_stereo", "fig10_uncertainty", "fig11_map", "events", "rates"]
    assert m["figures_not_drawn"] == {}
    md = (out / "report.md").read_text()
    for name, path in m["figures"].items():
        png = Path(path).read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5_000, name
        assert f"]({Path(path).name})" in md
    assert "damaged" not in md.lower()
    assert "| /odom | nav_msgs/msg/Odometry | 295 | " in md


def test_truncated_bag_gives_the_readable_part_and_says_so(scripted, tmp_path):
    bag, _, full = scripted
    src = next(bag.glob("*.mcap"))
    chunks = scan_mcap(src).chunks
    assert len(chunks) >= 4
    cut = chunks[len(chunks) // 2]
    mid = cut.offset + (cut.end - cut.offset) // 2
    dst = tmp_path / "cut.mcap"
    shutil.copyfile(src, dst)
    with dst.open("r+b") as f:
        f.truncate(mid)
    out = tmp_path / "out"
    assert report.main([str(dst), "--out", str(out), "--quiet"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["bag"]["damaged"] and m["bag"]["truncated"] and not m["bag"]["complete"]
    assert 0 < m["bag"]["messages"] < full["bag"]["messages"]
    assert m["bag"]["files"][0]["readable_end"] == cut.offset
    assert any(f"offset {cut.offset}" in p for p in m["bag"]["problems"])
    md = (out / "report.md").read_text()
    assert "This bag is damaged (truncated): this report covers its readable part only." in md
    assert f"readable up to byte {cut.offset} of {mid}" in md
    assert "route" in m["figures"] and Path(m["figures"]["route"]).is_file()


def test_unreadable_paths_name_the_file_and_exit_2(tmp_path, capsys):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    empty = tmp_path / "empty"
    empty.mkdir()
    # through the command line once (the subcommand is registered; no traceback on stderr) ...
    proc = subprocess.run([sys.executable, "-m", "mobi_launch.cli", "report", str(tmp_path / "nowhere")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert f"mobi report: error: {tmp_path / 'nowhere'}: no such bag" in proc.stderr
    # ... and in-process for the others
    for path, what in ((junk, "not an MCAP file"), (empty, "no .mcap file")):
        assert report.main([str(path), "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err
        assert str(path) in err and what in err and "Traceback" not in err


def test_unwritable_out_dir_is_an_error_naming_it(scripted, tmp_path, capsys):
    bag, _, _ = scripted
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert report.main([str(bag), "--out", str(blocker / "sub"), "--quiet"]) == 2
    assert f"{blocker / 'sub'}: cannot write the report there" in capsys.readouterr().err


def test_cdr_fast_paths_equal_rclpy_deserialisation():
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from nav_msgs.msg import Odometry

    from mobi_interfaces.msg import BumperState

    rng = np.random.default_rng(5)
    for n in range(12):                              # frame ids of every length: every alignment
        p = rng.normal(size=3)
        c = rng.normal(size=(3, 3))
        for cls, child, strings in ((Odometry, "b" * (n % 5), 2), (PoseWithCovarianceStamped, None, 1)):
            m = _pose_msg(cls, 123456789 + n, "f" * n, p, c @ c.T, child)
            data = serialize_message(m)
            pose, cov = report.cdr_pose_cov(data, strings)
            back = deserialize_message(data, cls)
            assert pose == pytest.approx(list(report.RM.pose_of(back)), abs=1e-15)
            assert cov == pytest.approx(report._cov3(back.pose.covariance), abs=0)
            assert report._cdr_stamp(data) == 123456789 + n
        b = BumperState(pressed=[bool(v) for v in rng.integers(0, 2, 12)])
        b.header.frame_id = "x" * n
        assert list(report.cdr_bumpers(serialize_message(b))) == list(b.pressed)


def test_progress_bar_on_long_bags_only():
    import io

    s = io.StringIO()
    p = report.Progress(5000, "reading b", stream=s, every=0.0)
    for _ in range(5000):
        p.step()
    p.close()
    out = s.getvalue()
    assert "[report] reading b [" in out and " 50% 2,500/5,000 messages" in out
    assert out.endswith("[" + "#" * 30 + "] 100% 5,000/5,000 messages\n")
    s = io.StringIO()
    q = report.Progress(100, "reading b", stream=s, every=0.0)
    q.step(100)
    q.close()
    assert s.getvalue() == ""                       # a short bag: no bar


def test_a_bag_without_truth_reports_the_poses_without_errors(messages, tmp_path):
    keep = {"/odom", "/worldmodel/map", "/worldmodel/map_to_odom", "/worldmodel/pose", "/rosout"}
    bag = write(tmp_path / "bag", [r for r in messages if r[0] in keep])
    assert report.main([str(bag), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    f = m["final"]
    assert f["truth"] is None and f["odometry"]["error"] is None
    assert f["odometry"]["x"] == pytest.approx(1.05) and f["filtered"]["x"] == pytest.approx(1.06)
    assert m["goal"] is None and m["map"]["frames"] == 3
    assert set(m["figures_not_drawn"]) == {"fig7_sonar", "fig9_stereo"}
    assert "no truth in the bag" in (tmp_path / "out" / "report.md").read_text()

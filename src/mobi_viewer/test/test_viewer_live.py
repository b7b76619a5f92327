"""The viewer in the running sim profile (the real launcher, every node a real process, rate 0,
lockstep), seen as a user sees it:

- a Foxglove protocol client (websockets, subprotocol foxglove.sdk.v1) connects, finds the
  channels advertised, subscribes, and decodes (protobuf with the advertised descriptors, JSON):
  the robot's pose, sonar, the map and the markers, each compared with what the test's own
  ROS subscriber received from the world model;
- the status page in headless Chromium (Debian's package, driven over the DevTools protocol):
  the robot drawn where ``worldmodel/pose`` says within 2 px at the page's scale (and the canvas
  really has the robot's colour there), the e-stop banner within one second of a latched
  ``base/estop``, no console error; the screenshot is saved in the test's directory (and in
  docs/figures/status_page.png with MOBI_SAVE_FIGURES=1).

The map comes from one real stop-and-sense (worldmodel/sense, stereo only: the planner's six head pans).
"""
from __future__ import annotations

import math
import os
import shutil
import socket
import time
from pathlib import Path

import pytest

from mobi_launch.profile import module_exists

pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(not module_exists("mobi_worldmodel.worldmodel_node"), reason="needs the world model")]

WAIT = 90.0            # [s] wall bound on any single wait (loaded 2-core machine)
ROOT = Path(__file__).resolve().parents[3]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _yaw(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


@pytest.fixture
def stack(tmp_path, ros_domain_id):
    from mobi_common.testing import Probe
    from mobi_launch.harness import LaunchedRun
    ws_port, http_port = free_port(), free_port()
    run = LaunchedRun("sim", tmp_path / "run", ["--domain", str(ros_domain_id), "--rate", "0",
                                                "--set", f"viewer.port={ws_port}",
                                                "--set", f"viewer.http_port={http_port}"]).start()
    probe = None
    try:
        run.wait_started(60.0)
        probe = Probe(f"viewer_probe_{os.getpid()}", use_sim_time=True, domain_id=ros_domain_id)
        yield run, probe, ws_port, http_port
    finally:
        if probe is not None:
            probe.close()
        code = run.stop(40.0)
        left = run.leftovers()
        run.close()
        assert not left, f"processes left behind: {left}"
        assert code == 0, f"launcher exit code {code}:\n{run.console_tail(40)}"


def test_foxglove_client_and_status_page_on_the_sim_profile(stack, tmp_path):
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from rclpy.action import ActionClient
    from visualization_msgs.msg import MarkerArray

    from mobi_common.node_util import LATCHED_QOS, RELIABLE_QOS
    from mobi_interfaces.action import Sense
    from mobi_interfaces.msg import EStop, WorldModel
    from mobi_viewer.browser import Browser, find_chromium
    from mobi_viewer.fgclient import FoxgloveClient

    run, probe, ws_port, http_port = stack
    t0 = time.monotonic()
    # the viewer announces both URLs (the launcher prints them as [viewer] lines)
    run.wait_line(f"ws://127.0.0.1:{ws_port}", WAIT)
    run.wait_line(f"http://127.0.0.1:{http_port}/", WAIT)
    probe.subscribe("worldmodel/pose", PoseWithCovarianceStamped, RELIABLE_QOS, keep=20000)
    probe.subscribe("worldmodel/map", WorldModel, LATCHED_QOS)
    probe.subscribe("worldmodel/markers", MarkerArray, LATCHED_QOS)

    # one stop-and-sense: the world model's first frame, its points, markers and pose
    sense = probe.in_spin(lambda: ActionClient(probe.node, Sense, "worldmodel/sense"))
    probe.wait_for(sense.server_is_ready, WAIT, "worldmodel/sense")
    # a sense fails without adding a frame when the best-effort image pair is lost on an overloaded
    # machine ("no pair at pan ... in 3 captures", seen at a load average of 120): it is sent again
    def mapped() -> bool:
        m = probe.last("worldmodel/map")
        return m is not None and len(m.frames) >= 1

    for attempt in range(3):
        fut = probe.in_spin(lambda: sense.send_goal_async(
            Sense.Goal(use_stereo=True, use_sonar=False, pan_angles=[2.3, 1.5, 0.75, -0.75, -1.5, -2.3])))
        # the goal's answer can be lost: on a busy machine the server answers before it has matched
        # our reader ("failed to send response (timeout)" in its log, seen in a stress run) and then
        # runs the goal all the same. Its latched map with the frame is then the answer.
        probe.wait_for(lambda: fut.done() or mapped(), WAIT, "sense accepted (or its map)")
        if not fut.done():
            print("sense: the goal's answer was lost; the map has its frame")
            break
        h = fut.result()
        assert h.accepted
        res = probe.wait_for_future(probe.in_spin(h.get_result_async), WAIT, "sense result").result
        if res.success:
            break
        print(f"sense attempt {attempt + 1} failed: {res.message}")
    else:
        assert res.success, res.message
    wm = probe.wait_for_messages("worldmodel/map", 1, WAIT)[-1]
    markers = probe.wait_for_messages("worldmodel/markers", 1, WAIT)[-1]
    probe.wait_for_messages("worldmodel/pose", 1, WAIT)
    assert len(wm.frames) == 1 and len(wm.points) > 0, (wm.frames, len(wm.points))
    t_sense = time.monotonic() - t0

    # ---- Foxglove: channels advertised, messages decoded
    topics = ["/worldmodel/pose", "/odom", "/viewer/robot", "/viewer/sonar_rays", "/sonar/range",
              "/worldmodel/map", "/worldmodel/markers", "/base/estop", "/viewer/tf", "/viewer/pose_ellipse",
              "/bumpers", "/planner/progress", "/viewer/route"]
    with FoxgloveClient(f"ws://127.0.0.1:{ws_port}") as fg:
        chans = fg.wait_channels(topics, WAIT)
        assert fg.server_info["name"] == "Mobi"
        assert chans["/worldmodel/pose"]["schemaName"] == "foxglove.PoseInFrame"
        assert chans["/worldmodel/markers"]["schemaName"] == "foxglove.SceneUpdate"
        assert chans["/viewer/tf"]["schemaName"] == "foxglove.FrameTransforms"
        assert chans["/worldmodel/map"]["encoding"] == "json"
        fg.subscribe(["/worldmodel/pose", "/viewer/sonar_rays", "/sonar/range", "/worldmodel/map",
                      "/worldmodel/markers", "/viewer/robot"])
        got = fg.collect(lambda g: all(g.get(t) for t in ("/worldmodel/pose", "/viewer/sonar_rays", "/sonar/range",
                                                          "/worldmodel/map", "/worldmodel/markers", "/viewer/robot")),
                         WAIT)
    # the pose: exactly a worldmodel/pose the world model published (same stamp, same numbers)
    fp = got["/worldmodel/pose"][-1]
    stamp = fp.timestamp.seconds * 10**9 + fp.timestamp.nanos
    def published():        # the Foxglove client may be ahead of the (loaded) probe: wait, bounded
        return {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec: m for m in probe.messages["worldmodel/pose"]}
    probe.wait_for(lambda: stamp in published(), WAIT, "the Foxglove pose among the world model's (one it never published)")
    rp = published()[stamp].pose.pose
    assert fp.frame_id == "map"
    assert math.isclose(fp.pose.position.x, rp.position.x, abs_tol=1e-9)
    assert math.isclose(fp.pose.position.y, rp.position.y, abs_tol=1e-9)
    q = fp.pose.orientation
    assert math.isclose(2 * math.atan2(q.z, q.w), _yaw(rp.orientation), abs_tol=1e-9)
    # sonar: twelve rays in base_link
    rays = got["/viewer/sonar_rays"][-1].entities[0]
    assert rays.frame_id == "base_link" and len(rays.lines) == 12
    ranges = got["/sonar/range"][-1]["ranges"]
    assert sorted(ranges) == sorted(f"sonar_{k}" for k in range(12))
    assert sum(1 for v in ranges.values() if isinstance(v, float) and 0.15 <= v <= 10.7) >= 6, ranges
    # the map: the world model's frames and points, each point with its covariance ellipse
    fmap = got["/worldmodel/map"][-1]
    assert [f["name"] for f in fmap["frames"]] == list(wm.frames)
    assert len(fmap["points"]) == len(wm.points)
    for p, wp in zip(fmap["points"], sorted(wm.points, key=lambda p: p.id)):
        assert p["id"] == wp.id and math.isclose(p["x"], wp.position.x, abs_tol=1e-4)
        assert p["a"] >= p["b"] > 0
    # the markers: one entity per marker of the world model's MarkerArray, the ellipses as cylinders
    fm = got["/worldmodel/markers"][-1]
    drawn = [m for m in markers.markers if m.action == 0]
    assert len(fm.entities) == len(drawn) and len(fm.deletions) == 1      # DELETEALL, then every marker
    assert {f"{m.ns}/{m.id}" for m in drawn} == {e.id for e in fm.entities}
    ell = [e for e in fm.entities if e.id.startswith("points_")]
    assert ell and all(len(e.cylinders) == 1 and e.cylinders[0].size.x >= e.cylinders[0].size.y > 0 for e in ell)
    # the robot: body, heading and the twelve bumpers, in base_link
    rob = got["/viewer/robot"][-1].entities[0]
    assert rob.frame_id == "base_link" and len(rob.cylinders) == 1 and len(rob.lines) == 12
    t_fox = time.monotonic() - t0

    # ---- the status page in headless Chromium
    if find_chromium() is None:
        pytest.skip("chromium is not installed (scripts/setup installs Debian's package as root)")
    with Browser(width=1280, height=800) as b:
        page = b.page()
        page.navigate(f"http://127.0.0.1:{http_port}/")
        page.wait_for("window.mobiState && mobiState.map_version >= 1 && mobiState.robot_px !== null "
                      "&& mobiState.pose_source === 'worldmodel/pose'", WAIT, "the map and the robot drawn")
        st = page.eval("JSON.parse(JSON.stringify(mobiState))")
        # the page may draw a pose the (loaded) probe has not taken yet: wait, bounded, until it holds
        # that stamp; a pose the world model never published still fails here
        probe.wait_for(lambda: st["robot"]["stamp_ns"] in published(), WAIT,
                       "the page's pose among the world model's (a pose it never published)")
        rp = published()[st["robot"]["stamp_ns"]].pose.pose.position
        ox, oy = st["origin"]
        want = (ox + st["scale"] * rp.x, oy - st["scale"] * rp.y)
        err = math.hypot(st["robot_px"][0] - want[0], st["robot_px"][1] - want[1])
        assert err <= 2.0, f"robot drawn {err:.2f} px from worldmodel/pose (scale {st['scale']:.1f} px/m)"
        # what is on the canvas there is the robot's body colour
        rgb = page.eval(f"Array.from(document.getElementById('plan').getContext('2d')"
                        f".getImageData({round(want[0])}, {round(want[1])}, 1, 1).data)")
        assert rgb[:3] == [0xd9, 0xa6, 0x33], rgb
        assert st["drawn"]["points"] == len(wm.points) and st["drawn"]["frames"] == 1
        assert st["drawn"]["sonar"] == 12
        assert not st["estop_banner_visible"]
        # e-stop: a latched base/estop (as the base publishes it) -> the banner within a second
        pub = probe.node.create_publisher(EStop, "base/estop", LATCHED_QOS)
        probe.wait_for(lambda: pub.get_subscription_count() >= 2, WAIT, "base/estop subscribers")
        e = EStop(active=True, reason=3, reason_text="operator stop (test)")
        e.header.stamp = probe.node.get_clock().now().to_msg()
        e.bumpers = [False] * 12
        t_pub = time.time()
        pub.publish(e)
        shown = page.wait_for("mobiState.estop_banner_visible && mobiState.estop_shown_at", 5.0, "the e-stop banner")
        latency = shown / 1000.0 - t_pub
        print(f"e-stop banner {latency * 1000:.0f} ms after the latch")
        assert latency < 1.0, f"e-stop banner {latency:.2f} s after the latch"
        assert "operator stop (test)" in page.eval("document.getElementById('estop').textContent")
        shot = page.screenshot(tmp_path / "status_page.png")
        assert shot.stat().st_size > 10000
        if os.environ.get("MOBI_SAVE_FIGURES") == "1":
            shutil.copy(shot, ROOT / "docs" / "figures" / "status_page.png")
        assert page.errors == [] and page.eval("mobiState.errors") == [], (page.errors, page.eval("mobiState.errors"))
        page.close()
    print(f"sense done {t_sense:.1f} s, Foxglove checks {t_fox:.1f} s, page {time.monotonic() - t0:.1f} s")

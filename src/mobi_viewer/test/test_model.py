"""The viewer's plain parts without ROS: covariance ellipses, sonar rays and bumpers from the
robot description, the robot's pose in map, the page's JSON, the Foxglove messages (built,
encoded, decoded again with the schema the SDK advertises) and the page server's routes."""
from __future__ import annotations

import json
import math
import urllib.request

import numpy as np
import pytest

from mobi_common.description import load_robot
from mobi_viewer.geometry import RobotShape, ellipse, ellipse_points, transform_points, yaw_quat, quat_yaw
from mobi_viewer.model import MapData, Pose2, ViewModel

SHAPE = RobotShape.from_description(load_robot())


def test_ellipse_axes_from_the_eigen_decomposition():
    th = 0.4
    R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    C = R @ np.diag([0.09, 0.01]) @ R.T
    a, b, ang = ellipse(C)
    assert a == pytest.approx(0.3) and b == pytest.approx(0.1)
    assert math.isclose(math.cos(2 * (ang - th)), 1.0, abs_tol=1e-9)        # direction mod pi
    pts = ellipse_points(1.0, 2.0, C, n=64)
    d = pts - [1.0, 2.0]
    m = np.einsum("ni,ij,nj->n", d, np.linalg.inv(C), d)                      # on the 1-sigma contour
    assert np.allclose(m, 1.0)
    assert ellipse([[1.0, 0.0], [0.0, -1.0]]) == (0.0, 0.0, 0.0)              # not PSD: nothing drawn
    assert ellipse([math.nan, 0, 0, 1]) == (0.0, 0.0, 0.0)


def test_sonar_rays_and_bumpers_from_the_description():
    p0, p1, echo = SHAPE.sonar_ray(3, 2.0)                                     # sonar_3 points left (90 deg)
    assert echo and np.allclose(p0, [0.0, 0.325], atol=1e-12) and np.allclose(p1, [0.0, 2.325], atol=1e-12)
    _, p1, echo = SHAPE.sonar_ray(0, math.inf)                                 # REP-117: no echo -> max range
    assert not echo and np.allclose(p1, [0.325 + 10.7, 0.0])
    a, b = SHAPE.bumper_segment(0)                                             # bumper 0 straddles the front
    assert a[0] > 0 and b[0] > 0 and a[1] < 0 < b[1]
    assert quat_yaw(*yaw_quat(2.5)) == pytest.approx(2.5)


def test_robot_in_map_prefers_the_world_model_and_composes_odom_otherwise():
    m = ViewModel(SHAPE)
    assert m.page_state()["pose"] is None
    m.set_odom(Pose2(1.0, 0.0, 0.0, np.diag([1e-4, 1e-4, 1e-6]), 10**9, "odom"))
    assert m.page_state()["pose_source"] == "odom"
    m.set_map_to_odom((0.0, 1.0, math.pi / 2))
    st = m.page_state()
    assert st["pose_source"] == "odom+map_to_odom"
    assert st["pose"]["x"] == pytest.approx(0.0, abs=1e-12) and st["pose"]["y"] == pytest.approx(2.0)
    assert st["pose"]["theta"] == pytest.approx(math.pi / 2)
    m.set_wm_pose(Pose2(0.01, 2.0, 1.5, np.diag([4e-4, 1e-4, 1e-6]), 10**9, "map"))
    st = m.page_state()
    assert st["pose_source"] == "worldmodel/pose" and st["pose"]["x"] == 0.01
    assert st["ellipse"]["a"] == pytest.approx(0.02) and st["ellipse"]["b"] == pytest.approx(0.01)
    m.set_odom(Pose2(1.0, 0.0, 0.0, np.diag([1e-4, 1e-4, 1e-6]), 3 * 10**9, "odom"))   # pose 2 s stale
    assert m.page_state()["pose_source"] == "odom+map_to_odom"


def test_page_state_puts_rays_bumpers_contacts_in_map():
    m = ViewModel(SHAPE)
    m.set_wm_pose(Pose2(2.0, 1.0, math.pi / 2, np.eye(3) * 1e-4, 5, "map"))
    m.set_sonar(0, 1.0, 5)                      # sonar_0 looks along +y in map now
    m.set_sonar(1, math.nan, 5)                 # invalid: not drawn
    pressed = [False] * 12
    pressed[0] = True
    m.set_bumpers(pressed)
    m.set_contacts([(1, 0.34, 0.0, [1e-4, 0, 0, 1e-4], 0.0, [0])])
    m.set_estop(True, 1, "bumper 0", pressed, 5)
    st = json.loads(json.dumps(m.page_state()))                    # JSON-clean
    assert [s["k"] for s in st["sonar"]] == [0]
    assert st["sonar"][0]["seg"] == pytest.approx([2.0, 1.325, 2.0, 2.325])
    assert st["bumpers"][0] and len(st["bumper_segments"]) == 12
    assert st["contacts"][0]["x"] == pytest.approx(2.0) and st["contacts"][0]["y"] == pytest.approx(1.34)
    assert st["contacts"][0]["normal"] == pytest.approx(math.pi / 2, abs=1e-4)   # rounded for pixels
    assert st["estop"]["active"] and st["estop"]["bumpers"] == [0] and st["estop_changed_wall"] > 0


def _map() -> MapData:
    return MapData(stamp_ns=1, frame="map", frames=[("F_0", 0.0, 0.0, 0.0, list(np.eye(3).ravel() * 1e-6))],
                   points=[(7, 1.0, 2.0, [0.04, 0.0, 0.0, 0.01], 2)], walls=[("", 0.0, -1.0, 5.0, -1.0)],
                   halls=[("corridor_1", 0.0, 0.0, 5.0, 0.0, 2.0)], doors=[("door_101", 2.0, 1.0, 1.6, 1.0, 2.4, 1.0, 2)])


def test_page_map():
    m = ViewModel(SHAPE)
    m.set_map(_map())
    d = json.loads(json.dumps(m.page_map()))
    assert d["map_version"] == 1 and d["frames"][0]["name"] == "F_0"
    assert d["points"][0]["a"] == pytest.approx(0.2) and d["points"][0]["b"] == pytest.approx(0.1)
    assert d["doors"][0]["state"] == "closed" and d["halls"][0]["width"] == 2.0
    assert d["bounds"] == pytest.approx([0.0, -1.0, 5.0, 2.0])


def test_foxglove_messages_decode_with_the_advertised_schema():
    from google.protobuf import descriptor_pool, message_factory
    from google.protobuf.descriptor_pb2 import FileDescriptorSet
    from foxglove.messages import SceneUpdate
    from mobi_viewer import scene as S
    markers = [{"ns": "x", "id": 0, "type": 0, "action": 3, "frame": "map", "stamp_ns": 0, "pose": (0,) * 6 + (1,),
                "scale": (0, 0, 0), "color": (0, 0, 0, 0), "points": [], "text": ""},
               {"ns": "points_merged", "id": 1, "type": 3, "action": 0, "frame": "map", "stamp_ns": 2 * 10**9 + 5,
                "pose": (1.0, 2.0, 0.01, 0, 0, 0, 1), "scale": (0.4, 0.2, 0.01), "color": (0.1, 0.7, 0.1, 0.8),
                "points": [], "text": ""},
               {"ns": "walls", "id": 2, "type": 4, "action": 0, "frame": "map", "stamp_ns": 0, "pose": (0,) * 6 + (1,),
                "scale": (0.04, 0, 0), "color": (1, 1, 1, 1), "points": [(0, 0, 0), (1, 0, 0)], "text": ""}]
    upd = S.markers_update(markers)
    schema = SceneUpdate.get_schema()
    pool = descriptor_pool.DescriptorPool()
    for f in FileDescriptorSet.FromString(schema.data).file:
        pool.Add(f)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
    dec = cls.FromString(upd.encode())
    assert len(dec.deletions) == 1 and dec.deletions[0].type == 1                 # ALL
    assert [e.id for e in dec.entities] == ["points_merged/1", "walls/2"]
    c = dec.entities[0].cylinders[0]
    assert (c.size.x, c.size.y) == pytest.approx((0.4, 0.2)) and c.pose.position.y == 2.0
    assert dec.entities[0].timestamp.seconds == 2 and dec.entities[0].timestamp.nanos == 5
    assert len(dec.entities[1].lines[0].points) == 2
    robot = cls.FromString(S.update(S.robot_entity(SHAPE, 0, "base_link", [True] + [False] * 11, True)).encode())
    e = robot.entities[0]
    assert len(e.lines) == 12 and e.lines[0].color.r == 1.0 and e.texts[0].text == "E-STOP"


def test_page_server_routes():
    from mobi_viewer.web import StatusServer
    m = ViewModel(SHAPE)
    m.set_map(_map())
    srv = StatusServer(m, "127.0.0.1", 0, rate=20.0).start()
    try:
        base = srv.url
        html = urllib.request.urlopen(base, timeout=5).read().decode()
        assert "window.mobiState" in html and "<canvas" in html
        assert "http://" not in html.replace("xmlns", "") and "https://" not in html      # no external asset
        assert json.loads(urllib.request.urlopen(base + "map.json", timeout=5).read())["map_version"] == 1
        assert json.loads(urllib.request.urlopen(base + "state.json", timeout=5).read())["pose"] is None
        with pytest.raises(urllib.error.HTTPError):
            urllib.request.urlopen(base + "nothing", timeout=5)
        with urllib.request.urlopen(base + "events", timeout=5) as r:             # the live feed
            lines = []
            while not any(l.startswith(b"event: state") for l in lines):
                lines.append(r.readline())
            assert b"event: map\n" in lines
    finally:
        srv.close()

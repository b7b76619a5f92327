"""Bumper contacts as the paper's Fig 5 reads them, against closed forms on the real dodecagon."""
import math

import numpy as np
import pytest

from mobi_common.description import load_robot
from mobi_sim.bumper_model import BumperModel, BumperRing
from mobi_sim.world import parse_world

ROBOT = load_robot()
RING = BumperRing.from_robot(ROBOT)
TRAVEL, DEPTH = RING.travel, RING.depth
HALF = [ROBOT["bumpers"]["half_span_even"] if k % 2 == 0 else ROBOT["bumpers"]["half_span_odd"] for k in range(12)]
RC = ROBOT["bumpers"]["circumradius"]
POSE = np.array([2.0, -1.0, 0.4])          # an arbitrary robot pose in map


def unit(a):
    return np.array([math.cos(a), math.sin(a)])


def to_map(p_body, pose=POSE):
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return pose[:2] + np.array([c * p_body[0] - s * p_body[1], s * p_body[0] + c * p_body[1]])


def wall_across(point_body, normal_angle, half_len=3.0, pose=POSE):
    """A face through ``point_body`` perpendicular to the body-frame direction ``normal_angle``."""
    t = unit(normal_angle + math.pi / 2)
    a, b = to_map(point_body - half_len * t, pose), to_map(point_body + half_len * t, pose)
    return [*a, *b]


def pressed(model, pose=POSE):
    return sorted(int(k) for k in np.nonzero(model.press(pose).pressed)[0])


def apothem(k):
    return RC * math.cos(HALF[k])


@pytest.mark.parametrize("k", range(12))
def test_wall_face_on_presses_three_adjacent_bumpers(k):
    phi = k * math.pi / 6
    for p in (1.01 * TRAVEL, 0.5 * (TRAVEL + DEPTH), DEPTH):
        m = BumperModel(RING, [wall_across((apothem(k) - p) * unit(phi), phi)], ["wall"])
        res = m.press(POSE)
        assert pressed(m) == sorted([(k - 1) % 12, k, (k + 1) % 12])
        # closed forms: the central bumper by p, the neighbours (normals 30 deg apart) by p / cos 30
        assert res.penetration[k] == pytest.approx(p, abs=1e-12)
        for j in ((k - 1) % 12, (k + 1) % 12):
            assert res.penetration[j] == pytest.approx(p / math.cos(math.pi / 6), abs=1e-12)
        # the central contact is the middle of the bumper's edge pushed in by p
        np.testing.assert_allclose(res.point[k], to_map((apothem(k) - p) * unit(phi)), atol=1e-9)
        assert res.owner[k] == "wall"
    # below the switch travel (neighbours would need p / cos 30 >= travel): nothing pressed
    m = BumperModel(RING, [wall_across((apothem(k) - 0.8 * TRAVEL) * unit(phi), phi)], ["wall"])
    assert pressed(m) == []


@pytest.mark.parametrize("k", range(12))
def test_wall_at_a_vertex_presses_the_two_bumpers_that_meet_there(k):
    va = k * math.pi / 6 - HALF[k]            # vertex k: between bumper k-1 and bumper k
    p = 1.5 * TRAVEL
    m = BumperModel(RING, [wall_across((RC - p) * unit(va), va)], ["wall"])
    res = m.press(POSE)
    assert pressed(m) == sorted([(k - 1) % 12, k])
    # closed form: the face cuts the vertex cap; bumper j's deepest point is on its end line, p / cos(phi_j)
    for j in ((k - 1) % 12, k):
        phi_j = abs(((j * math.pi / 6 - va) + math.pi) % (2 * math.pi) - math.pi)
        assert res.penetration[j] == pytest.approx(p / math.cos(phi_j), abs=1e-12)


@pytest.mark.parametrize("k", range(12))
def test_corner_at_a_vertex_presses_the_two_bumpers_that_meet_there(k):
    va = k * math.pi / 6 - HALF[k]
    p = 1.5 * TRAVEL
    apex = (RC - p) * unit(va)
    faces = [[*to_map(apex), *to_map(apex + 1.0 * unit(va + s * math.pi / 4))] for s in (-1, 1)]
    m = BumperModel(RING, faces, ["post_sq", "post_sq"])
    res = m.press(POSE)
    assert pressed(m) == sorted([(k - 1) % 12, k])
    for j in ((k - 1) % 12, k):
        phi_j = j * math.pi / 6 - va
        assert res.penetration[j] == pytest.approx(p * math.cos(phi_j), abs=1e-12)
        np.testing.assert_allclose(res.point[j], to_map(apex), atol=1e-9)


@pytest.mark.parametrize("k", range(12))
@pytest.mark.parametrize("radius", [0.05, 0.12])
def test_post_on_a_bumper_face_presses_one(k, radius):
    phi = k * math.pi / 6
    for p in (1.2 * TRAVEL, DEPTH):
        c = to_map((apothem(k) + radius - p) * unit(phi))
        m = BumperModel(RING, np.zeros((0, 4)), [], posts=[[c[0], c[1], radius]], post_owner=["pillar"])
        res = m.press(POSE)
        assert pressed(m) == [k]
        assert res.penetration[k] == pytest.approx(p, abs=1e-12)
        np.testing.assert_allclose(res.point[k], to_map((apothem(k) - p) * unit(phi)), atol=1e-9)
        assert res.owner[k] == "pillar"


def _doorway_world():
    return parse_world({
        "format": "mobi_world/1", "name": "doorway",
        "materials": {"plaster": {"grey": 170, "specular": True}, "wood": {"grey": 95, "specular": True}},
        "walls": [{"id": "w", "points": [[-5.0, 0.0], [5.0, 0.0]], "material": "plaster"}],
        "doors": [{"id": "door_x", "wall": "w", "center": 5.0, "width": 0.9, "recess": 0.07,
                   "recess_side": "left", "state": "open", "material": "wood", "leads_to": "room"}],
        "rooms": [{"id": "room", "polygon": [[-5, 0], [5, 0], [5, 4], [-5, 4]]}],
        "robot_start": [0, -1, 0]}, "doorway")


@pytest.mark.parametrize("k", range(12))
def test_door_edge_on_a_bumper_face_presses_one(k):
    # passing through an open doorway (gap x in [-0.45, 0.45] of the wall y = 0), bumper k turned to
    # face +x: the wall end (the door edge) at (0.45, 0) meets the middle of its face
    w = _doorway_world()
    m = BumperModel.from_world(RING, w)
    edge = np.array([0.45, 0.0])
    yaw = -k * math.pi / 6
    p = 1.5 * TRAVEL
    pose = np.array([edge[0] - apothem(k) + p, 0.0, yaw])
    res = m.press(pose)
    assert pressed(m, pose) == [k]
    assert res.penetration[k] == pytest.approx(p, abs=1e-9)
    np.testing.assert_allclose(res.point[k], edge, atol=1e-9)
    assert res.owner[k] == "w"


def test_free_space_presses_nothing_and_bad_rings_are_refused():
    m = BumperModel(RING, [[-5, 3, 5, 3]], ["far"], posts=[[0, -3, 0.2]], post_owner=["p"])
    res = m.press((0.0, 0.0, 0.0))
    assert not res.pressed.any() and res.contacts() == []
    with pytest.raises(ValueError, match="travel"):
        BumperRing(polygon=RING.polygon, depth=0.01, travel=0.02)
    with pytest.raises(ValueError, match="counter-clockwise"):
        BumperRing(polygon=RING.polygon[::-1], depth=0.03, travel=0.01)
    with pytest.raises(ValueError, match="owners"):
        BumperModel(RING, [[0, 0, 1, 0]], [])


@pytest.mark.parametrize("target", ["wall_face_on", "wall_at_vertex", "post_on_face"])
def test_body_stops_at_contact_with_the_bumpers_pressed(target):
    # the sim's body (OmniBody) driven into the default world: it stops with the obstacle at most
    # `depth` inside the dodecagon, and at that moment the bumper model reports the contact
    from mobi_base.kinematics import inverse_matrix
    from mobi_common.description import RobotGeometry
    from mobi_sim.omni_body import BodySettings, OmniBody
    from mobi_sim.world import load_world

    world = load_world()
    geom = RobotGeometry.from_description(ROBOT)
    if target == "wall_face_on":        # bumper 3 (+90 deg) faces corridor_north (y = 1)
        start, v, expect = (5.0, 0.0, 0.0), (0.0, 0.3), [2, 3, 4]
    elif target == "wall_at_vertex":    # vertex 4 (between bumpers 3 and 4) points at corridor_north
        va = 4 * math.pi / 6 - HALF[4]
        start, v, expect = (5.0, 0.0, math.pi / 2 - va), (0.0, 0.3), [3, 4]
    else:                               # pillar_a (10, -0.7), r 0.12: bumper 9 (-90 deg) straight at it
        start, v, expect = (10.0, 0.2, 0.0), (0.0, -0.3), [9]
    body = OmniBody(ROBOT, world, start, BodySettings(radius_sigma=0.0, slip_sigma=0.0), np.random.default_rng(0))
    model = BumperModel.from_world(RING, world)
    M = inverse_matrix(geom)
    for _ in range(4000):
        c, s = math.cos(body.pose[2]), math.sin(body.pose[2])
        vb = np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1], 0.0])     # map velocity -> body frame
        body.step(0.005, M @ vb)
        if body.in_contact and np.hypot(*body.twist[:2]) < 1e-6:
            break
    assert body.in_contact
    # the obstacle is never deeper than the compliant shell inside the dodecagon (the body does not
    # overlap it) ...
    assert TRAVEL <= body.penetration()[0] <= DEPTH + 1e-6
    # ... and the switches it reached are closed (Fig 5: planar 3, vertex 2, post on a face 1)
    assert pressed(model, body.pose) == expect

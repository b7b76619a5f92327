"""The robot's frames for /tf_static and the head transform (mobi_common.tf_frames)."""
import math

import numpy as np
import pytest

from mobi_common import tf_frames
from mobi_common.description import load_robot


def _rot(q):
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def test_static_frames_from_the_description():
    robot = load_robot()
    frames = {f.child: f for f in tf_frames.static_frames(robot)}
    assert len(frames) == 12 + 12 + 1 + 2
    for k in range(12):
        s = frames[f"sonar_{k}"]
        a = k * math.pi / 6
        assert s.parent == "base_link"
        np.testing.assert_allclose(s.xyz, (0.325 * math.cos(a), 0.325 * math.sin(a), 0.60), atol=1e-12)
        assert tf_frames.yaw_of(s.quat) == pytest.approx(math.atan2(math.sin(a), math.cos(a)), abs=1e-12)
        b = frames[f"bumper_{k}"]
        assert 0.30 < math.hypot(*b.xyz[:2]) < 0.345       # the dodecagon's edge, outside the body
    assert frames["head_base"].xyz == (0.0, 0.0, 1.5)
    left, right = frames["camera_left"], frames["camera_right"]
    assert left.parent == right.parent == "pan_tilt" and left.xyz[1] == -right.xyz[1] == pytest.approx(0.15)
    # optical frame: z forward (head x), x right (head -y), y down (head -z)
    R = _rot(left.quat)
    np.testing.assert_allclose(R[:, 2], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(R[:, 0], [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(R[:, 1], [0, 0, -1], atol=1e-12)


@pytest.mark.parametrize("pan,tilt", [(0.0, 0.0), (1.2, 0.0), (-2.5, 0.3), (0.7, -0.4)])
def test_head_frame_is_pan_then_tilt(pan, tilt):
    f = tf_frames.head_frame(load_robot(), pan, tilt)
    assert (f.parent, f.child) == ("head_base", "pan_tilt")
    np.testing.assert_allclose(_rot(f.quat), _rz(pan) @ _ry(tilt), atol=1e-12)
    assert np.linalg.norm(f.quat) == pytest.approx(1.0)
    # tilt > 0 looks down (REP-103): the head's x axis gets a negative z component
    if tilt > 0:
        assert (_rot(f.quat) @ [1, 0, 0])[2] < 0

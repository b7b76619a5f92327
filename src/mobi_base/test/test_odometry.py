"""Odometry core: exact integration, the SCIENCE.md §2 covariance model and its closure."""
import math

import numpy as np
import pytest

from mobi_common import se2
from mobi_common.description import RobotGeometry, load_robot
from mobi_base import kinematics as kin
from mobi_base.odometry import (Odometry, OdometrySettings, accumulate, dead_reckon, model_covariance,
                                step_covariance, step_relation, travel_direction)

S = OdometrySettings(k_r=1e-4, q=3e-4, k_phi=1e-3)


@pytest.fixture(scope="module")
def geom():
    return RobotGeometry.from_description(load_robot())


def _whole(L):
    return model_covariance(L, 0.0, S)


@pytest.mark.parametrize("heading", [0.0, 0.7, -2.0])
@pytest.mark.parametrize("direction", [0.0, math.pi / 2, 2.5])
def test_two_halves_compound_to_whole_segment(heading, direction):
    """A straight segment of length L in any body direction, split in two halves, compounds to Σ_r(L)
    (rotated into the frame by the direction of travel)."""
    L = 8.4
    u = np.array([math.cos(direction), math.sin(direction)])
    d_half = np.array([*(u * L / 2), 0.0])
    pose0 = np.array([1.0, -2.0, heading])
    p, c = accumulate(pose0, np.zeros((3, 3)), d_half, S)
    p, c = accumulate(p, c, d_half, S)
    np.testing.assert_allclose(p[:2], pose0[:2] + L * np.array([math.cos(heading + direction),
                                                                math.sin(heading + direction)]), atol=1e-12)
    g = np.eye(3)
    ang = heading + direction
    g[:2, :2] = [[math.cos(ang), -math.sin(ang)], [math.sin(ang), math.cos(ang)]]
    np.testing.assert_allclose(c, g @ _whole(L) @ g.T, rtol=1e-12, atol=1e-15)


def test_many_small_steps_equal_one_step_straight():
    p, c = np.zeros(3), np.zeros((3, 3))
    for _ in range(1000):
        p, c = accumulate(p, c, np.array([0.01, 0.0, 0.0]), S)
    np.testing.assert_allclose(c, _whole(10.0), rtol=1e-9)
    # "a few degrees" over a hallway: paper-like magnitudes at 8.4 m
    cm = model_covariance(8.4, 0.0, S)
    assert math.degrees(math.sqrt(cm[2, 2])) == pytest.approx(2.87, abs=0.05)
    assert math.sqrt(cm[1, 1]) == pytest.approx(0.243, abs=0.005)     # cross-track dominates
    assert math.sqrt(cm[0, 0]) < 0.2 * math.sqrt(cm[1, 1])


def test_accumulate_matches_se2_compounding():
    rng = np.random.default_rng(5)
    s = OdometrySettings(k_r=1e-4, q=3e-4, k_phi=1e-3, k_xy_phi=2e-5)
    for _ in range(50):
        pose = rng.uniform([-5, -5, -3], [5, 5, 3])
        a = rng.normal(size=(3, 3)) * 0.1
        cov = a @ a.T
        d = rng.normal(size=3) * [0.3, 0.3, 0.5]
        p1, c1 = accumulate(pose, cov, d, s)
        p2, c2 = se2.compose_cov(pose, cov, step_relation(d), step_covariance(d, s))
        np.testing.assert_allclose(p1, p2, atol=1e-12)
        np.testing.assert_allclose(c1, c2, atol=1e-12)
        np.testing.assert_allclose(c1, c1.T, atol=0)


def test_dead_reckon_batch_matches_sequential():
    rng = np.random.default_rng(6)
    s = OdometrySettings(k_r=1e-4, q=3e-4, k_phi=1e-3, k_xy_phi=2e-5)
    d = rng.normal(size=(400, 3)) * [0.02, 0.01, 0.03]
    d[50:60] = 0.0                                   # standing still
    d[100:120, :2] = 0.0                             # turning in place
    pose0 = np.array([1.0, -1.0, 2.8])
    p, c = pose0.copy(), np.zeros((3, 3))
    for k in range(len(d)):
        p, c = accumulate(p, c, d[k], s)
    poses, cb = dead_reckon(d, s, pose0)
    np.testing.assert_allclose(poses[-1, :2], p[:2], atol=1e-12)
    assert se2.wrap(poses[-1, 2] - p[2]) == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(cb, c, rtol=1e-10, atol=1e-15)
    poses0, c0 = dead_reckon(np.zeros((0, 3)), s, pose0)
    np.testing.assert_allclose(poses0[0], pose0) and np.testing.assert_allclose(c0, 0.0)


def test_rotation_in_place_halves():
    s = OdometrySettings(k_r=1e-4, q=3e-4, k_phi=1e-3, k_xy_phi=2e-5)
    p, c = accumulate(np.zeros(3), np.zeros((3, 3)), np.array([0.0, 0.0, 0.8]), s)
    p, c = accumulate(p, c, np.array([0.0, 0.0, 0.8]), s)
    np.testing.assert_allclose(c, np.diag([s.k_xy_phi * 1.6, s.k_xy_phi * 1.6, s.k_phi * 1.6]), atol=1e-15)
    assert p[2] == pytest.approx(1.6)


def test_step_relation_exact_arc():
    # constant twist v=(1, 0, w) for T: a circle of radius 1/w
    w, T = 0.9, 1.3
    rel = step_relation([T, 0.0, w * T])
    th = w * T
    np.testing.assert_allclose(rel, [math.sin(th) / w, (1 - math.cos(th)) / w, th], atol=1e-12)
    # many small steps of the same arc agree with one exact step
    p = np.zeros(3)
    for _ in range(100):
        p = se2.compose(p, step_relation([T / 100, 0.0, w * T / 100]))
    np.testing.assert_allclose(p, rel, atol=1e-12)
    # tiny rotation: series branch continuous with the closed form
    np.testing.assert_allclose(step_relation([1.0, 0.5, 1e-7]), step_relation([1.0, 0.5, 1.0001e-6]), atol=1e-6)
    assert travel_direction([1.0, 0.0, 0.4]) == pytest.approx(0.2)
    # chord direction of the exact arc equals the travel direction
    assert math.atan2(rel[1], rel[0]) == pytest.approx(travel_direction([T, 0.0, w * T]), abs=1e-12)


def test_step_covariance_rotated():
    d = np.array([0.0, 0.3, 0.0])            # sideways: along = +y in the body
    c = step_covariance(d, S)
    m = model_covariance(0.3, 0.0, S)
    assert c[1, 1] == pytest.approx(m[0, 0]) and c[0, 0] == pytest.approx(m[1, 1])
    assert c[0, 2] == pytest.approx(-m[1, 2])   # cross axis = -x when travelling +y


def test_odometry_from_encoder_angles(geom):
    od = Odometry(geom, S, pose=(1.0, 2.0, math.pi / 2))
    angles = np.zeros(3)
    od.update(angles)                          # reference only
    np.testing.assert_allclose(od.pose, [1.0, 2.0, math.pi / 2])
    rate = kin.inverse(0.5, 0.0, 0.0, geom)    # forward 0.5 m/s for 2 s at 100 Hz
    for _ in range(200):
        angles = angles + rate * 0.01
        od.update(angles)
    np.testing.assert_allclose(od.pose, [1.0, 3.0, math.pi / 2], atol=1e-9)
    assert od.distance == pytest.approx(1.0, abs=1e-9)
    rel, c = od.new_frame()
    np.testing.assert_allclose(rel, [1.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(c, _whole(1.0), rtol=1e-9, atol=1e-15)
    rel2, c2 = od.new_frame()
    np.testing.assert_allclose(rel2, 0.0) and np.testing.assert_allclose(c2, 0.0)
    # spin a quarter turn in place
    spin = kin.inverse(0.0, 0.0, math.pi / 2, geom)
    for _ in range(100):
        angles = angles + spin * 0.01
        od.update(angles)
    assert od.pose[2] == pytest.approx(math.pi, abs=1e-9) or od.pose[2] == pytest.approx(-math.pi, abs=1e-9)
    rel, c = od.new_frame()
    assert c[2, 2] == pytest.approx(S.k_phi * math.pi / 2, rel=1e-9)
    v, vc = od.twist(0.01)
    np.testing.assert_allclose(v, [0, 0, math.pi / 2], atol=1e-9)
    assert np.all(np.linalg.eigvalsh(vc) > 0)
    with pytest.raises(ValueError):
        od.update([0.0, float("nan"), 0.0])
    with pytest.raises(ValueError):
        od.twist(0.0)


def test_covariance_monte_carlo_of_model():
    """Sample the model's own noise step by step (white increments with Σ_step) and compare the
    spread of the compounded end pose with the propagated covariance (nonlinear in heading)."""
    rng = np.random.default_rng(11)
    s = OdometrySettings(k_r=1e-4, q=3e-4, k_phi=1e-3)
    steps = [np.array([0.25, 0.0, 0.0])] * 8 + [np.array([0.0, 0.0, math.pi / 4])] * 2 + \
        [np.array([0.25, 0.05, 0.05])] * 8
    p, c = np.zeros(3), np.zeros((3, 3))
    for d in steps:
        p, c = accumulate(p, c, d, s)
    n = 20000
    poses = np.zeros((n, 3))
    for d in steps:
        rel = step_relation(d)
        q = step_covariance(d, s)
        noisy = rel + rng.multivariate_normal(np.zeros(3), q, n)
        poses = se2.compose(poses, noisy)
    e = se2.difference(poses, p)
    mc = e.T @ e / n
    d = np.sqrt(np.diag(c))
    assert np.all(np.abs(mc - c) <= 0.08 * np.outer(d, d)), f"\n{mc}\n{c}"


def test_settings_validation():
    with pytest.raises(ValueError, match="k_r"):
        OdometrySettings(k_r=-1.0)
    with pytest.raises(ValueError, match="q"):
        OdometrySettings(q=float("nan"))

"""Three-wheel kinematics: closed forms of SCIENCE.md §3 with explicit tolerances."""
import math
import subprocess
import sys

import numpy as np
import pytest

from mobi_common.description import RobotGeometry, load_robot
from mobi_base import kinematics as kin


@pytest.fixture(scope="module")
def geom():
    return RobotGeometry.from_description(load_robot())


def test_inverse_forward_identity(geom):
    Ki, Kf = kin.inverse_matrix(geom), kin.forward_matrix(geom)
    np.testing.assert_allclose(Kf @ Ki, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(Ki @ Kf, np.eye(3), atol=1e-12)
    rng = np.random.default_rng(1)
    for _ in range(100):
        v = rng.uniform(-1.0, 1.0, 3)
        back = np.array(kin.forward(kin.inverse(*v, geom), geom))
        assert np.max(np.abs(back - v)) < 1e-12
        phi = rng.uniform(-20.0, 20.0, 3)
        again = kin.inverse(*kin.forward(phi, geom), geom)
        assert np.max(np.abs(again - phi)) < 1e-12


def test_forward_matches_closed_form(geom):
    a, R, r = geom.wheel_alpha, geom.base_radius, geom.wheel_radius
    closed = np.vstack([(2 * r / 3) * -np.sin(a), (2 * r / 3) * np.cos(a), np.full(3, r / (3 * R))])
    np.testing.assert_allclose(kin.forward_matrix(geom), closed, atol=1e-12)


def test_pure_spin_equal_wheel_speeds(geom):
    w = 0.7
    phi = kin.inverse(0.0, 0.0, w, geom)
    np.testing.assert_allclose(phi, np.full(3, geom.base_radius * w / geom.wheel_radius), atol=1e-12)
    vx, vy, ww = kin.forward(np.full(3, 2.0), geom)
    assert abs(vx) < 1e-12 and abs(vy) < 1e-12
    assert ww == pytest.approx(2.0 * geom.wheel_radius / geom.base_radius, abs=1e-12)


@pytest.mark.parametrize("k", range(8))
def test_pure_translation_eight_directions(geom, k):
    """Heading beta = k*45 deg at speed s: phi_dot_i = s*sin(beta - a_i)/r, and it sums to zero."""
    s, beta = 0.4, k * math.pi / 4
    vx, vy = s * math.cos(beta), s * math.sin(beta)
    phi = kin.inverse(vx, vy, 0.0, geom)
    expect = s * np.sin(beta - geom.wheel_alpha) / geom.wheel_radius
    np.testing.assert_allclose(phi, expect, atol=1e-12)
    assert abs(phi.sum()) < 1e-12            # no rotation
    out = kin.forward(phi, geom)
    np.testing.assert_allclose(out, (vx, vy, 0.0), atol=1e-12)


def test_specific_wheels_front_translation(geom):
    """alpha0 = 60 deg: driving forward turns wheel_1 (rear, 180 deg) not at all."""
    phi = kin.inverse(0.5, 0.0, 0.0, geom)
    assert abs(phi[1]) < 1e-12
    assert phi[0] == pytest.approx(-0.5 * math.sin(math.radians(60)) / geom.wheel_radius, abs=1e-12)
    assert phi[2] == pytest.approx(+0.5 * math.sin(math.radians(60)) / geom.wheel_radius, abs=1e-12)


def test_saturation(geom):
    vmax = geom.wheel_max_speed
    vx, vy, w = kin.saturate_twist(5.0, 1.0, 2.0, geom)
    phi = kin.inverse(vx, vy, w, geom)
    assert np.max(np.abs(phi)) == pytest.approx(vmax, rel=1e-12)
    # direction kept
    np.testing.assert_allclose(np.array([vx, vy, w]) / vx, np.array([5.0, 1.0, 2.0]) / 5.0, atol=1e-12)
    # inside: untouched
    assert kin.saturate_twist(0.1, 0.0, 0.1, geom) == (0.1, 0.0, 0.1)
    assert kin.saturate_twist(5.0, 0.0, 0.0, geom, max_rate=1.0)[0] == pytest.approx(
        1.0 * geom.wheel_radius / math.sin(math.radians(60)), rel=1e-12)
    with pytest.raises(ValueError):
        kin.saturation_scale(np.ones(3), 0.0)


def test_bad_geometry():
    class G:
        wheel_alpha = np.zeros(2)
        base_radius = 0.25
        wheel_radius = 0.05
    with pytest.raises(ValueError):
        kin.inverse_matrix(G())
    G.wheel_alpha = np.zeros(3)
    G.wheel_radius = -1.0
    with pytest.raises(ValueError):
        kin.inverse_matrix(G())


def test_core_modules_do_not_import_rclpy():
    code = ("import sys; import mobi_base.kinematics, mobi_base.odometry, mobi_base.velocity_limits, "
            "mobi_common.se2; assert 'rclpy' not in sys.modules, 'rclpy imported'")
    subprocess.run([sys.executable, "-c", code], check=True)

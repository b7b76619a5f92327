"""Uncertain SE(2) transforms: closed forms, finite-difference Jacobians, Monte Carlo covariances."""
import math

import numpy as np
import pytest

from mobi_common import se2


def _fd_jacobian(f, x, h=1e-6):
    x = np.asarray(x, float)
    y0 = f(x)
    J = np.zeros((len(y0), len(x)))
    for k in range(len(x)):
        e = np.zeros_like(x)
        e[k] = h
        d = f(x + e) - f(x - e)
        d[2] = se2.wrap(d[2])
        J[:, k] = d / (2 * h)
    return J


def _random_cov(rng, scale):
    n = len(scale)
    a = scale[:, None] * rng.normal(size=(n, n)) / math.sqrt(n)
    return a @ a.T + np.diag(scale ** 2) * 0.1


POSES = [np.array([1.0, 2.0, 0.3]), np.array([-0.4, 0.7, 2.9]), np.array([3.0, -1.0, -2.5]),
         np.array([0.0, 0.0, math.pi])]


def test_wrap():
    assert se2.wrap(math.pi) == pytest.approx(math.pi)
    assert se2.wrap(-math.pi) == pytest.approx(math.pi)
    assert se2.wrap(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert se2.wrap(0.0) == 0.0
    a = np.linspace(-20, 20, 1001)
    w = se2.wrap(a)
    assert np.all(w > -math.pi) and np.all(w <= math.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-12)


def test_compose_closed_form():
    x = se2.compose([1.0, 2.0, math.pi / 2], [3.0, 1.0, math.pi])
    np.testing.assert_allclose(x, [1.0 - 1.0, 2.0 + 3.0, -math.pi / 2], atol=1e-12)
    # angle wraps into (-pi, pi]
    assert se2.compose([0, 0, 3.0], [0, 0, 0.5])[2] == pytest.approx(3.5 - 2 * math.pi)


def test_inverse_identity_and_broadcast():
    for p in POSES:
        np.testing.assert_allclose(se2.compose(p, se2.inverse(p)), [0, 0, 0], atol=1e-12)
        np.testing.assert_allclose(se2.compose(se2.inverse(p), p), [0, 0, 0], atol=1e-12)
    batch = np.array(POSES)
    out = se2.compose(batch, se2.inverse(batch))
    np.testing.assert_allclose(out[:, :2], 0.0, atol=1e-12)
    np.testing.assert_allclose(np.cos(out[:, 2]), 1.0, atol=1e-12)


@pytest.mark.parametrize("i", range(len(POSES)))
def test_jacobians_finite_difference(i):
    x1 = POSES[i]
    x2 = POSES[(i + 1) % len(POSES)]
    j1, j2 = se2.compose_jacobians(x1, x2)
    np.testing.assert_allclose(j1, _fd_jacobian(lambda a: se2.compose(a, x2), x1), atol=1e-8)
    np.testing.assert_allclose(j2, _fd_jacobian(lambda b: se2.compose(x1, b), x2), atol=1e-8)
    ji = se2.inverse_jacobian(x1)
    np.testing.assert_allclose(ji, _fd_jacobian(se2.inverse, x1), atol=1e-8)
    jij, jik = se2.tail_to_tail_jacobians(x1, x2)
    np.testing.assert_allclose(jij, _fd_jacobian(lambda a: se2.compose(se2.inverse(a), x2), x1), atol=1e-8)
    np.testing.assert_allclose(jik, _fd_jacobian(lambda b: se2.compose(se2.inverse(x1), b), x2), atol=1e-8)


def _mc_cov(samples, mean):
    d = samples - mean
    d[:, 2] = se2.wrap(d[:, 2])
    return d.T @ d / len(d)


def _assert_cov_close(mc, lin, n):
    """Monte Carlo vs linearized covariance: each entry within 5 standard errors of the sample
    covariance (se(C_ab) = sqrt((C_aa C_bb + C_ab^2)/n)) plus 3 % for the linearization."""
    d = np.sqrt(np.diag(lin))
    se = np.sqrt((np.outer(d, d) ** 2 + lin ** 2) / n)
    assert np.all(np.abs(mc - lin) <= 5 * se + 0.03 * np.outer(d, d)), f"\nMC\n{mc}\nlinear\n{lin}"


def test_compose_cov_monte_carlo_independent_and_correlated():
    rng = np.random.default_rng(7)
    n = 200000
    x1, x2 = np.array([1.0, 0.5, 0.4]), np.array([2.0, -0.3, -0.2])
    scale = np.array([0.02, 0.02, 0.01])
    c1, c2 = _random_cov(rng, scale), _random_cov(rng, scale)
    # independent
    a = rng.multivariate_normal(x1, c1, n)
    b = rng.multivariate_normal(x2, c2, n)
    mean, c3 = se2.compose_cov(x1, c1, x2, c2)
    _assert_cov_close(_mc_cov(se2.compose(a, b), mean), c3, n)
    # correlated: joint 6-d Gaussian
    big = _random_cov(rng, np.concatenate([scale, scale]))
    s = rng.multivariate_normal(np.concatenate([x1, x2]), big, n)
    mean, c3 = se2.compose_cov(x1, big[:3, :3], x2, big[3:, 3:], big[:3, 3:])
    _assert_cov_close(_mc_cov(se2.compose(s[:, :3], s[:, 3:]), mean), c3, n)
    # and ignoring the correlation must give a different (wrong) answer here
    _, c_ind = se2.compose_cov(x1, big[:3, :3], x2, big[3:, 3:])
    assert np.max(np.abs(c_ind - c3)) > 0.2 * np.max(np.abs(c3))


def test_inverse_cov_monte_carlo():
    rng = np.random.default_rng(8)
    n = 200000
    x = np.array([2.0, -1.0, 0.8])
    c = _random_cov(rng, np.array([0.03, 0.02, 0.01]))
    mean, ci = se2.inverse_cov(x, c)
    s = se2.inverse(rng.multivariate_normal(x, c, n))
    _assert_cov_close(_mc_cov(s, mean), ci, n)


def test_tail_to_tail_closed_form_and_monte_carlo():
    rng = np.random.default_rng(9)
    # frames j and k known in i: j at (1,0,90deg), k at (1,2,180deg) -> k in j is (2, 0, 90deg)
    xjk, _ = se2.tail_to_tail([1, 0, math.pi / 2], np.eye(3) * 1e-4, [1, 2, math.pi], np.eye(3) * 1e-4)
    np.testing.assert_allclose(xjk, [2.0, 0.0, math.pi / 2], atol=1e-12)
    n = 200000
    xij, xik = np.array([1.0, 0.5, 0.4]), np.array([3.0, 1.5, -0.6])
    big = _random_cov(rng, np.array([0.02, 0.02, 0.01, 0.02, 0.02, 0.01]))
    mean, c = se2.tail_to_tail(xij, big[:3, :3], xik, big[3:, 3:], big[:3, 3:])
    s = rng.multivariate_normal(np.concatenate([xij, xik]), big, n)
    _assert_cov_close(_mc_cov(se2.compose(se2.inverse(s[:, :3]), s[:, 3:]), mean), c, n)


def test_merge():
    # equal covariances: mean halfway, covariance halved
    c = np.diag([0.04, 0.01, 0.0025])
    x, cm = se2.merge([0.0, 0.0, 0.1], c, [1.0, 2.0, 0.3], c)
    np.testing.assert_allclose(x, [0.5, 1.0, 0.2], atol=1e-12)
    np.testing.assert_allclose(cm, c / 2, atol=1e-15)
    # angle across the cut: +179 deg and -179 deg merge to 180 deg, not 0
    x, _ = se2.merge([0, 0, math.radians(179)], c, [0, 0, math.radians(-179)], c)
    assert abs(se2.wrap(x[2] - math.pi)) < 1e-12
    # general: matches the information-form fusion
    rng = np.random.default_rng(3)
    c1 = _random_cov(rng, np.array([0.1, 0.2, 0.05]))
    c2 = _random_cov(rng, np.array([0.2, 0.1, 0.02]))
    x1, x2 = np.array([1.0, 2.0, 0.5]), np.array([1.1, 1.8, 0.55])
    x, cm = se2.merge(x1, c1, x2, c2)
    info = np.linalg.inv(c1) + np.linalg.inv(c2)
    np.testing.assert_allclose(cm, np.linalg.inv(info), atol=1e-12)
    np.testing.assert_allclose(x, np.linalg.solve(info, np.linalg.solve(c1, x1) + np.linalg.solve(c2, x2)),
                               atol=1e-12)
    # the merge is no less certain than either input
    assert np.all(np.linalg.eigvalsh(c1 - cm) > -1e-15) and np.all(np.linalg.eigvalsh(c2 - cm) > -1e-15)
    with pytest.raises(ValueError):
        se2.merge(x1, np.zeros((3, 3)), x2, np.zeros((3, 3)))


def test_bad_shapes():
    with pytest.raises(ValueError):
        se2.compose([1, 2], [1, 2, 3])
    with pytest.raises(ValueError):
        se2.compose_cov([0, 0, 0], np.eye(2), [0, 0, 0], np.eye(3))


def test_relative_cov_is_the_odometrys_growth_in_the_frame_it_started_from():
    phi = 0.7
    c, s = math.cos(phi), math.sin(phi)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])   # that frame's axes in odom
    grown = np.diag([4e-4, 1e-4, 2e-5])                             # growth along / across its heading
    C_i = np.diag([1e-4, 3e-4, 1e-5])
    np.testing.assert_allclose(se2.relative_cov([2.0, -1.0, phi], C_i, C_i + R @ grown @ R.T), grown, atol=1e-15)
    # a covariance that shrank (a reset) is clipped: never negative, at least the floor
    shrunk = se2.relative_cov([0.0, 0.0, 0.0], C_i, C_i - np.diag([1e-5, 0.0, 0.0]), floor=1e-12)
    assert np.min(np.linalg.eigvalsh(shrunk)) >= 1e-12 - 1e-18

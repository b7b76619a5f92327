"""Relational frames: Jacobians against finite differences, compounding against tail to tail,
point queries against Monte Carlo."""
import numpy as np
import pytest

from mobi_common import se2
from mobi_worldmodel.frames import (FrameGraph, observe_point, observe_point_jacobians, transform_point,
                                    transform_point_jacobians)


def fd(f, x, eps=1e-7):
    x = np.asarray(x, float)
    f0 = np.asarray(f(x))
    J = np.zeros((len(f0), len(x)))
    for k in range(len(x)):
        d = np.zeros(len(x))
        d[k] = eps
        J[:, k] = (np.asarray(f(x + d)) - np.asarray(f(x - d))) / (2 * eps)
    return J


@pytest.mark.parametrize("seed", range(5))
def test_compose_and_inverse_jacobians_match_finite_differences(seed):
    rng = np.random.default_rng(seed)
    a, b = rng.normal(size=3) * [2, 2, 1.5], rng.normal(size=3) * [2, 2, 1.5]
    J1, J2 = se2.compose_jacobians(a, b)
    np.testing.assert_allclose(J1, fd(lambda x: se2.compose(x, b), a), atol=1e-7)
    np.testing.assert_allclose(J2, fd(lambda x: se2.compose(a, x), b), atol=1e-7)
    np.testing.assert_allclose(se2.inverse_jacobian(a), fd(se2.inverse, a), atol=1e-7)
    Ja, Jb = se2.tail_to_tail_jacobians(a, b)
    np.testing.assert_allclose(Ja, fd(lambda x: se2.compose(se2.inverse(x), b), a), atol=1e-7)
    np.testing.assert_allclose(Jb, fd(lambda x: se2.compose(se2.inverse(a), x), b), atol=1e-7)


@pytest.mark.parametrize("seed", range(5))
def test_point_jacobians_match_finite_differences(seed):
    rng = np.random.default_rng(seed)
    T, p = rng.normal(size=3) * [2, 2, 1.5], rng.normal(size=2) * 3
    gT, gp = transform_point_jacobians(T, p)
    np.testing.assert_allclose(gT, fd(lambda x: transform_point(x, p), T), atol=1e-7)
    np.testing.assert_allclose(gp, fd(lambda x: transform_point(T, x), p), atol=1e-7)
    hX, hp = observe_point_jacobians(T, p)
    np.testing.assert_allclose(hX, fd(lambda x: observe_point(x, p), T), atol=1e-7)
    np.testing.assert_allclose(hp, fd(lambda x: observe_point(T, x), p), atol=1e-7)
    np.testing.assert_allclose(observe_point(T, transform_point(T, p)), p, atol=1e-12)


def graph(rng, n=5):
    g = FrameGraph()
    for i in range(n):
        C = np.diag([1e-4, 4e-4, 3e-4]) + 1e-5
        g.add_frame([1.2 + 0.1 * rng.normal(), 0.1 * rng.normal(), 0.2 * rng.normal()], C)
    return g


def test_relation_by_compounding_equals_tail_to_tail_via_map():
    g = graph(np.random.default_rng(3))
    for i, k in ((1, 4), (4, 1), (2, 5), (0, 3), (3, 3)):
        T1, C1 = g.relation(i, k)
        T2, C2 = g.relation_via_map(i, k)
        np.testing.assert_allclose(T1, T2, atol=1e-12)
        np.testing.assert_allclose(C1, C2, atol=1e-12)
    T, C = g.relation(1, 4)
    Ti, Ci = g.relation(4, 1)
    np.testing.assert_allclose(se2.compose(T, Ti), 0, atol=1e-12)
    np.testing.assert_allclose(Ci, se2.inverse_cov(T, C)[1], atol=1e-15)


def test_point_in_frame_covariance_by_monte_carlo():
    rng = np.random.default_rng(7)
    g = graph(rng, 3)
    rid = g.add_reading(3, [2.0, 1.0], np.diag([4e-4, 1e-4]))
    mean, cov = g.point_in_frame(rid, 1)
    # sample the links and the reading, chain them
    M = 40000
    T = np.zeros((M, 3))                      # every sample at once: T ⊕ D, then T applied to the point
    draws = []
    for (L, C) in g.links[1:3]:
        D = rng.multivariate_normal(L, C, size=M)
        draws.append(D)
        c, s = np.cos(T[:, 2]), np.sin(T[:, 2])
        T = np.column_stack([T[:, 0] + c * D[:, 0] - s * D[:, 1], T[:, 1] + s * D[:, 0] + c * D[:, 1],
                             T[:, 2] + D[:, 2]])
    p = rng.multivariate_normal([2.0, 1.0], np.diag([4e-4, 1e-4]), size=M)
    c, s = np.cos(T[:, 2]), np.sin(T[:, 2])
    samples = np.column_stack([T[:, 0] + c * p[:, 0] - s * p[:, 1], T[:, 1] + s * p[:, 0] + c * p[:, 1]])
    for m in range(5):                        # the same chain as the module's compose and transform_point
        Tm = np.zeros(3)
        for D in draws:
            Tm = se2.compose(Tm, D[m])
        np.testing.assert_allclose(transform_point(Tm, p[m]), samples[m], atol=1e-12)
    np.testing.assert_allclose(samples.mean(axis=0), mean, atol=3e-3)
    np.testing.assert_allclose(np.cov(samples.T), cov, rtol=0.08, atol=2e-5)
    assert [r.id for r in g.readings_of(3)] == [rid]


def test_bad_input_raises():
    g = FrameGraph()
    with pytest.raises(ValueError):
        g.add_frame([1, 0, 0], -np.eye(3))
    with pytest.raises(IndexError):
        g.add_reading(2, [0, 0], np.eye(2))
    with pytest.raises(IndexError):
        g.relation(0, 1)


def test_core_does_not_import_rclpy():
    import subprocess
    import sys
    code = ("import sys, mobi_worldmodel.frames, mobi_worldmodel.merge, mobi_worldmodel.correspond, "
            "mobi_worldmodel.fig11; sys.exit('rclpy' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0

"""The interpretation rules of mobi_bumpers.contacts on the real dodecagon: closed forms per kind,
runs and ambiguity, polygon moments against Monte Carlo, and no rclpy in the core."""
import math
import subprocess
import sys

import numpy as np
import pytest

from mobi_bumpers.contacts import (KIND_CORNER, KIND_PLANAR, KIND_SINGLE, BumperGeometry, interpret,
                                   polygon_moments, pressed_runs)
from mobi_common.description import load_robot

ROBOT = load_robot()
GEOM = BumperGeometry.from_robot(ROBOT)
D, T = GEOM.depth, GEOM.travel
RC = ROBOT["bumpers"]["circumradius"]
HALF = [ROBOT["bumpers"]["half_span_even"] if k % 2 == 0 else ROBOT["bumpers"]["half_span_odd"] for k in range(12)]
BETA = math.pi / 6                      # every exterior angle of the dodecagon


def pressed(*ks):
    p = np.zeros(12, bool)
    p[list(ks)] = True
    return p


def unit(a):
    return np.array([math.cos(a), math.sin(a)])


def frame(k):
    """Bumper k's (t, n) and length from the description's closed form."""
    phi = k * math.pi / 6
    return unit(phi + math.pi / 2), unit(phi), 2 * RC * math.sin(HALF[k])


def test_core_does_not_import_rclpy():
    code = "import sys, mobi_bumpers.contacts; sys.exit(1 if 'rclpy' in sys.modules else 0)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_polygon_moments_match_monte_carlo():
    P = np.array([[0.0, 0.0], [2.0, 0.0], [1.5, 1.0], [0.2, 1.3]])
    m, S = polygon_moments(P)
    rng = np.random.default_rng(0)
    q = rng.uniform([0, 0], [2, 1.3], (400_000, 2))
    # inside the convex quadrilateral: left of every counter-clockwise edge
    e = np.roll(P, -1, 0) - P
    inside = np.all([(e[i, 0] * (q[:, 1] - P[i, 1]) - e[i, 1] * (q[:, 0] - P[i, 0])) >= 0 for i in range(4)], axis=0)
    q = q[inside]
    np.testing.assert_allclose(m, q.mean(0), atol=3e-3)
    np.testing.assert_allclose(S, np.cov(q.T), atol=3e-3)
    # a rectangle L x h: the uniform variances L^2/12, h^2/12
    m, S = polygon_moments(np.array([[0, 0], [3.0, 0], [3.0, 0.5], [0, 0.5]]))
    np.testing.assert_allclose(m, [1.5, 0.25])
    np.testing.assert_allclose(S, np.diag([9 / 12, 0.25 / 12]), atol=1e-12)


@pytest.mark.parametrize("k", range(12))
def test_single_is_uniform_along_and_across_the_bumper(k):
    t, n, L = frame(k)
    c = interpret(pressed(k), GEOM).contacts[0]
    assert c.kind == KIND_SINGLE and c.bumpers == (k,)
    mid = (RC * math.cos(HALF[k])) * n
    # the trapezoid delta tan(beta) <= s <= L - delta tan(beta), delta in [t, d], integrated in
    # delta: width l = L - 2 delta tan(beta); mean depth E_l[delta]; across var_l(delta); along
    # var = E[l^3]/(12 E[l]) (a little under the paper's L^2/12); no correlation (symmetric)
    dd = np.linspace(T, D, 200001)
    ll = L - 2 * dd * math.tan(BETA)
    m_d = np.sum(ll * dd) / np.sum(ll)
    np.testing.assert_allclose(c.mean, mid - m_d * n, atol=1e-8)
    assert abs(m_d - 0.5 * (T + D)) < 3e-4                                # ~ the middle of [t, d]
    assert n @ c.cov @ n == pytest.approx(np.sum(ll * (dd - m_d) ** 2) / np.sum(ll), rel=1e-4)
    assert n @ c.cov @ n == pytest.approx((D - T) ** 2 / 12, rel=0.01)   # ~ uniform over [t, d]
    assert t @ c.cov @ t == pytest.approx(np.mean(ll ** 3) / (12 * np.mean(ll)), rel=1e-6)
    assert 0.7 * L * L / 12 < t @ c.cov @ t < 0.85 * L * L / 12     # 0.79 (long) / 0.73 (short) of L^2/12
    assert t @ c.cov @ n == pytest.approx(0.0, abs=1e-15)
    assert np.allclose(unit(c.normal), n)
    assert c.normal_sigma == pytest.approx(BETA / math.sqrt(3))


@pytest.mark.parametrize("k", range(12))
def test_corner_is_the_vertex_between_two_adjacent_bumpers(k):
    it = interpret(pressed(k, (k + 1) % 12), GEOM)
    assert it.ambiguous == () and len(it.contacts) == 1
    c = it.contacts[0]
    assert c.kind == KIND_CORNER and c.bumpers == (k, (k + 1) % 12)
    V = GEOM.polygon[(k + 1) % 12]
    b = unit((k + 0.5) * math.pi / 6)                      # bisector of the two normals
    cb, sb = math.cos(BETA / 2), math.sin(BETA / 2)
    r_bar = 0.5 * (T + D) / cb
    np.testing.assert_allclose(c.mean, V - r_bar * cb * b, atol=1e-12)
    var_r = (D - T) ** 2 / (12 * cb * cb)
    bp = np.array([-b[1], b[0]])
    assert b @ c.cov @ b == pytest.approx(var_r * cb * cb, rel=1e-9)
    assert bp @ c.cov @ bp == pytest.approx((r_bar ** 2 + var_r) * sb * sb, rel=1e-9)
    # localized tightly: within a centimetre (1 sigma) in every direction
    assert np.sqrt(np.linalg.eigvalsh(c.cov).max()) < 0.01
    assert np.allclose(unit(c.normal), b)
    assert c.normal_sigma == pytest.approx(BETA / 2 / math.sqrt(3))   # bound +-15 deg = sqrt(3) sigma


@pytest.mark.parametrize("k", range(12))
def test_planar_is_a_plane_facing_the_central_bumper(k):
    c = interpret(pressed((k - 1) % 12, k, (k + 1) % 12), GEOM).contacts[0]
    t, n, L = frame(k)
    assert c.kind == KIND_PLANAR and c.bumpers == ((k - 1) % 12, k, (k + 1) % 12)
    np.testing.assert_allclose(c.mean, (RC * math.cos(HALF[k]) - 0.5 * (T + D)) * n, atol=1e-12)
    assert t @ c.cov @ t == pytest.approx(L * L / 4, rel=1e-9)
    assert n @ c.cov @ n == pytest.approx((D - T) ** 2 / 12, rel=1e-9)
    assert np.allclose(unit(c.normal), n)
    psi_max = math.asin((D - T * math.cos(BETA)) / L)
    assert c.normal_sigma == pytest.approx(psi_max / math.sqrt(6))
    assert math.radians(2) < c.normal_sigma < math.radians(4)        # a few degrees from a 2 cm shell


def test_runs_are_cyclic_and_in_counter_clockwise_order():
    assert pressed_runs(pressed()) == []
    assert pressed_runs(pressed(11, 0, 1)) == [[11, 0, 1]]
    assert pressed_runs(pressed(2, 3, 7)) == [[2, 3], [7]]
    assert pressed_runs(np.ones(12, bool)) == [list(range(12))]
    # a corner and a plane across the 11 -> 0 wrap
    assert interpret(pressed(11, 0), GEOM).contacts[0].bumpers == (11, 0)
    assert interpret(pressed(11, 0, 1), GEOM).contacts[0].bumpers == (11, 0, 1)


@pytest.mark.parametrize("ks", [(0, 1, 2, 3), (4, 5, 6, 7, 8), tuple(range(12)), (3, 5), (0, 2, 3), (10, 0)])
def test_other_combinations_are_ambiguous_and_nothing_is_invented(ks):
    it = interpret(pressed(*ks), GEOM)
    assert it.contacts == ()
    assert it.ambiguous == tuple(sorted(ks))


def test_runs_two_or_more_apart_are_separate_objects():
    it = interpret(pressed(1, 4, 5, 8, 9, 10), GEOM)
    assert it.ambiguous == ()
    assert [(c.kind, c.bumpers) for c in it.contacts] == [
        (KIND_SINGLE, (1,)), (KIND_CORNER, (4, 5)), (KIND_PLANAR, (8, 9, 10))]
    # a run of four among separate runs: only that run is ambiguous
    it = interpret(pressed(0, 3, 4, 5, 6, 9), GEOM)
    assert it.ambiguous == (3, 4, 5, 6)
    assert [c.bumpers for c in it.contacts] == [(0,), (9,)]


def test_nothing_pressed_and_bad_inputs():
    assert interpret(pressed(), GEOM).contacts == () and interpret(pressed(), GEOM).ambiguous == ()
    with pytest.raises(ValueError, match="switches"):
        interpret(np.zeros(11, bool), GEOM)
    with pytest.raises(ValueError, match="travel"):
        BumperGeometry(GEOM.polygon, depth=0.01, travel=0.02)
    with pytest.raises(ValueError, match="counter-clockwise"):
        BumperGeometry(GEOM.polygon[::-1], depth=0.03, travel=0.01)


def test_every_covariance_is_symmetric_positive_definite():
    for k in range(12):
        for c in (GEOM.single(k), GEOM.corner(k), GEOM.planar(k)):
            np.testing.assert_allclose(c.cov, c.cov.T, atol=1e-18)
            assert np.all(np.linalg.eigvalsh(c.cov) > 0)
            assert 0 < c.normal_sigma < math.pi

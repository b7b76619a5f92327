"""B-spline mode: the spline passes its knots, is C2 (finite differences across the segment joins),
its arc length and curvature are right, and its time profile respects the limits."""
import math
import subprocess
import sys

import numpy as np
import pytest
from scipy.integrate import quad

from mobi_base.bspline import M, UniformBSpline, bspline_trajectory, control_points
from mobi_base.trajectory import (HEADING_FIXED, HEADING_INTERPOLATE, HEADING_TANGENT, MODE_BSPLINE, Limits,
                                  plan, wrap_angle)

KNOTS = np.array([[0.0, 0.0], [1.0, 0.6], [2.2, 0.1], [2.8, 1.5], [1.5, 2.5], [0.5, 2.0]])
LIM = Limits(max_speed=0.5, max_accel=0.4, max_lat_accel=0.3, max_lat_jerk=1.0, max_yaw_rate=0.8)


def test_core_modules_do_not_import_rclpy():
    code = ("import sys, mobi_base.bspline, mobi_base.smooth_driver, mobi_base.trajectory, mobi_base.follower;"
            "assert 'rclpy' not in sys.modules, 'rclpy imported'")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_control_points_solve_the_knot_equation():
    Q = control_points(KNOTS)
    # (Q_{i-1} + 4 Q_i + Q_{i+1}) / 6 = K_i, Q stored from Q_{-1}
    lhs = (Q[:-2] + 4 * Q[1:-1] + Q[2:]) / 6
    np.testing.assert_allclose(lhs, KNOTS, atol=1e-12)
    # natural ends: Q_{-1} - 2 Q_0 + Q_1 = 0
    np.testing.assert_allclose(Q[0] - 2 * Q[1] + Q[2], 0.0, atol=1e-12)
    np.testing.assert_allclose(Q[-1] - 2 * Q[-2] + Q[-3], 0.0, atol=1e-12)


def test_basis_matrix_is_the_uniform_cubic_bspline():
    # the four basis functions sum to one for every u (partition of unity) and are >= 0
    for u in np.linspace(0, 1, 11):
        w = np.array([u ** 3, u ** 2, u, 1]) @ M
        assert abs(w.sum() - 1.0) < 1e-15
        assert (w >= -1e-15).all()


def test_passes_its_knots():
    sp = UniformBSpline(KNOTS)
    np.testing.assert_allclose(sp.position(np.arange(len(KNOTS))), KNOTS, atol=1e-12)
    # by arc length too
    np.testing.assert_allclose(sp.evaluate(sp.knot_s).xy, KNOTS, atol=1e-9)


def test_position_velocity_acceleration_continuous_across_joins():
    sp = UniformBSpline(KNOTS)
    eps = 1e-7
    j3 = np.abs(sp.jerk(np.linspace(0, sp.n - 1e-9, 400))).max()
    for i in range(1, sp.n):
        lo, hi = np.array([i - eps]), np.array([i + eps])
        for f, bound in ((sp.position, 2 * eps * 50), (sp.velocity, 2 * eps * 50), (sp.acceleration, 2.5 * eps * j3)):
            jump = np.abs(f(hi) - f(lo)).max()
            assert jump <= bound, (i, f.__name__, jump)
        # the third derivative is *not* continuous in general: the check above can tell
        assert np.abs(sp.jerk(hi) - sp.jerk(lo)).max() > 1e-3
    # finite differences agree with the analytic derivatives on both sides of every join
    h = 1e-5
    for U in [0.3, 1.0 - 3 * h, 1.0 + 3 * h, 2.0 - 3 * h, 2.0 + 3 * h, 3.7, 4.0 + 3 * h]:
        Ua = np.array([U])
        fd_v = (sp.position(Ua + h) - sp.position(Ua - h)) / (2 * h)
        fd_a = (sp.velocity(Ua + h) - sp.velocity(Ua - h)) / (2 * h)
        np.testing.assert_allclose(fd_v, sp.velocity(Ua), atol=1e-8)
        np.testing.assert_allclose(fd_a, sp.acceleration(Ua), atol=1e-6)


def test_natural_ends_and_two_knots_make_a_line():
    sp = UniformBSpline(KNOTS)
    g = sp.evaluate(np.array([0.0, sp.length]))
    np.testing.assert_allclose(g.kappa, 0.0, atol=1e-9)
    line = UniformBSpline([[1.0, 1.0], [4.0, 5.0]])
    assert line.length == pytest.approx(5.0, abs=1e-12)
    np.testing.assert_allclose(line.position([0.5]), [[2.5, 3.0]], atol=1e-12)
    np.testing.assert_allclose(line.evaluate(np.linspace(0, 5, 7)).kappa, 0.0, atol=1e-12)


def test_arc_length_and_its_inverse():
    sp = UniformBSpline(KNOTS)
    for i in range(sp.n):
        exact, _ = quad(lambda U: float(np.hypot(*sp.velocity([U])[0])), i, i + 1, epsabs=1e-13)
        assert sp.knot_s[i + 1] - sp.knot_s[i] == pytest.approx(exact, abs=1e-10)
    s = np.linspace(0, sp.length, 97)
    np.testing.assert_allclose(sp.s_of_u(sp.u_of_s(s)), s, atol=1e-10)
    # arc-length parametrisation: unit speed by finite differences of the position in s
    h = 1e-6
    ss = np.linspace(0.1, sp.length - 0.1, 23)
    d = (sp.evaluate(ss + h).xy - sp.evaluate(ss - h).xy) / (2 * h)
    np.testing.assert_allclose(np.hypot(d[:, 0], d[:, 1]), 1.0, atol=1e-6)


def test_curvature_and_its_derivative_match_finite_differences():
    sp = UniformBSpline(KNOTS)
    h = 1e-5
    ss = np.linspace(0.2, sp.length - 0.2, 31)
    g, gp, gm = sp.evaluate(ss), sp.evaluate(ss + h), sp.evaluate(ss - h)
    np.testing.assert_allclose((gp.tangent - gm.tangent) / (2 * h), g.kappa, atol=1e-6)
    # dkappa/ds (the third derivative jumps at joins, so stay off them)
    U = sp.u_of_s(ss)
    off = np.abs(U - np.round(U)) > 1e-3
    np.testing.assert_allclose(((gp.kappa - gm.kappa) / (2 * h))[off], g.dkappa[off], atol=1e-4)


def test_trajectory_continuous_in_time_and_through_the_knots():
    tr = bspline_trajectory(KNOTS, LIM, HEADING_TANGENT, dt=0.01)
    dt = tr.dt
    # finite differences of the samples reproduce velocity and acceleration
    fd_v = (tr.pose[2:] - tr.pose[:-2]) / (2 * dt)
    vmid = tr.vel[1:-1]
    assert np.abs(fd_v - vmid).max() < 0.5 * LIM.max_accel * dt + 2 * LIM.max_lat_accel * dt
    # velocity continuous: no step larger than what |acc| allows in one sample
    dv = np.abs(np.diff(tr.vel[:, :2], axis=0)).max()
    assert dv <= (LIM.max_accel + LIM.max_lat_accel) * dt * 1.01
    # the path passes each knot: some sample within half a step of travel
    for K in KNOTS:
        d = np.hypot(*(tr.pose[:, :2] - K).T).min()
        assert d <= 0.5 * LIM.max_speed * dt + 1e-9
    np.testing.assert_allclose(tr.pose[0, :2], KNOTS[0], atol=1e-12)
    np.testing.assert_allclose(tr.pose[-1, :2], KNOTS[-1], atol=1e-9)
    assert tr.speed[0] == 0.0 and tr.speed[-1] == pytest.approx(0.0, abs=1e-12)


def test_trajectory_respects_limits_and_uses_them():
    tr = bspline_trajectory(KNOTS, LIM, HEADING_TANGENT, dt=0.01)
    assert tr.speed.max() <= LIM.max_speed * (1 + 1e-9)
    assert np.abs(tr.tangential_accel).max() <= LIM.max_accel * (1 + 1e-9)
    assert np.abs(tr.lateral_accel).max() <= LIM.max_lat_accel * (1 + 1e-3)
    assert np.abs(tr.yaw_rate).max() <= LIM.max_yaw_rate * (1 + 1e-3)
    # not trivially slow: some limit is active somewhere
    assert tr.speed.max() > 0.9 * LIM.max_speed or np.abs(tr.lateral_accel).max() > 0.9 * LIM.max_lat_accel


def test_heading_modes_on_the_spline():
    pts = np.column_stack([KNOTS, [0.0, 0.5, 1.0, -0.5, 2.0, 3.0]])
    tr = bspline_trajectory(pts, LIM, HEADING_INTERPOLATE)
    sp = UniformBSpline(KNOTS)
    for s_k, th in zip(sp.knot_s, pts[:, 2]):
        k = int(np.argmin(np.abs(tr.s - s_k)))
        # near the knot the yaw rate is zero (smoothstep), so the sampled heading equals the target
        assert abs(wrap_angle(tr.pose[k, 2] - th)) < 1e-3
    assert np.abs(tr.yaw_rate).max() <= LIM.max_yaw_rate * (1 + 1e-3)
    fixed = bspline_trajectory(pts, LIM, HEADING_FIXED)
    np.testing.assert_allclose(fixed.pose[:, 2], 0.0, atol=0)
    np.testing.assert_allclose(fixed.vel[:, 2], 0.0, atol=0)


def test_plan_dispatches_bspline():
    tr = plan(MODE_BSPLINE, KNOTS, LIM)
    assert tr.kind == "bspline"


@pytest.mark.parametrize("points, match", [
    ([[0.0, 0.0]], "fewer than 2 points"),
    ([], "shape"),
    ([[0.0, 0.0], [1.0, math.nan]], "point 1 has a NaN"),
    ([[0.0, 0.0], [1.0, math.inf]], "point 1 has a NaN or infinite"),
    ([[0.0, 0.0], [1.0, 1.0], [1.0, 1.0]], "points 1 and 2 coincide"),
])
def test_invalid_goals_rejected_with_reason(points, match):
    with pytest.raises(ValueError, match=match):
        bspline_trajectory(points, LIM, HEADING_TANGENT)


@pytest.mark.parametrize("field, value, match", [
    ("max_speed", 0.0, "max_speed must be > 0"),
    ("max_accel", -1.0, "max_accel must be > 0"),
    ("max_lat_accel", math.nan, "max_lat_accel must be finite"),
    ("max_yaw_rate", math.inf, "max_yaw_rate must be finite"),
])
def test_non_positive_limits_rejected(field, value, match):
    with pytest.raises(ValueError, match=match):
        Limits(**{field: value})


def test_bad_heading_mode_rejected():
    with pytest.raises(ValueError, match="heading mode must be one of"):
        bspline_trajectory(KNOTS, LIM, 7)

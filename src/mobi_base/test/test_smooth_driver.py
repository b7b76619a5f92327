"""Smooth Driver and ROTATE: clothoid closed forms, curvature continuity, every limit along the whole
profile, trapezoidal speed on the straights, heading independent of the tangent, rejections."""
import math

import numpy as np
import pytest
from scipy.integrate import quad

from mobi_base.smooth_driver import (SmoothDriverSettings, clothoid_pair, plan_corners, sharpest,
                                     smooth_driver_trajectory)
from mobi_base.trajectory import (HEADING_FIXED, HEADING_INTERPOLATE, HEADING_TANGENT, MODE_ROTATE,
                                  MODE_SMOOTH_DRIVER, Limits, plan, rotate_in_place, trapezoid_profile, wrap_angle)

L_PATH = np.array([[0.0, 0.0, 0.0], [4.0, 0.0, 0.0], [4.0, 3.0, 0.0]])
ZIGZAG = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.5], [4.0, 2.0, 1.0], [6.5, 2.5, -0.5], [7.0, 5.0, 0.0]])
LIM = Limits(max_speed=0.5, max_accel=0.4, max_lat_accel=0.3, max_lat_jerk=0.5, max_yaw_rate=0.8)


def assert_limits(tr, lim, rel=1e-9):
    assert tr.speed.max() <= lim.max_speed * (1 + rel)
    assert np.abs(tr.tangential_accel).max() <= lim.max_accel * (1 + rel)
    assert np.abs(tr.lateral_accel).max() <= lim.max_lat_accel * (1 + rel)
    assert np.abs(tr.lat_jerk).max() <= lim.max_lat_jerk * (1 + rel)
    assert np.abs(tr.yaw_rate).max() <= lim.max_yaw_rate * (1 + rel)


def test_clothoid_closed_form_against_quadrature():
    for delta, c in [(math.pi / 2, 2.0), (0.3, 0.7), (2.5, 5.0)]:
        g = clothoid_pair(delta, c)
        assert g.L == pytest.approx(math.sqrt(delta / c), rel=1e-15)
        assert g.kappa_peak == pytest.approx(math.sqrt(c * delta), rel=1e-15)
        X, _ = quad(lambda s: math.cos(c * s * s / 2), 0, g.L, epsabs=1e-14)
        Y, _ = quad(lambda s: math.sin(c * s * s / 2), 0, g.L, epsabs=1e-14)
        assert g.X == pytest.approx(X, abs=1e-12)
        assert g.Y == pytest.approx(Y, abs=1e-12)
        assert g.d_T == pytest.approx(X + Y * math.tan(delta / 2), abs=1e-12)
        # scaling: every length goes as 1/sqrt(c)
        assert clothoid_pair(delta, 4 * c).d_T == pytest.approx(g.d_T / 2, rel=1e-12)


def test_tangent_lengths_equal_the_closed_form_on_the_built_path():
    path = plan_corners(ZIGZAG, LIM)
    V = ZIGZAG[:, :2]
    assert len(path.corners) == 3
    for k in path.corners:
        i = k.index
        d_T = clothoid_pair(k.delta, k.c).d_T
        g = path.evaluate(np.array([k.s_start, k.s_start + 2 * k.geometry.L]))
        # where the clothoids leave / rejoin the straights: d_T from the vertex, on the segments
        assert np.hypot(*(g.xy[0] - V[i])) == pytest.approx(d_T, abs=1e-9)
        assert np.hypot(*(g.xy[1] - V[i])) == pytest.approx(d_T, abs=1e-9)
        u_in = (V[i] - V[i - 1]) / np.hypot(*(V[i] - V[i - 1]))
        u_out = (V[i + 1] - V[i]) / np.hypot(*(V[i + 1] - V[i]))
        np.testing.assert_allclose(g.xy[0], V[i] - d_T * u_in, atol=1e-9)
        np.testing.assert_allclose(g.xy[1], V[i] + d_T * u_out, atol=1e-9)
        # the corner's middle lies on the bisector at the closed-form distance
        mid = path.evaluate(np.array([k.s_mid])).xy[0]
        bis = (u_out - u_in) / np.hypot(*(u_out - u_in))
        Y, half = k.geometry.Y, abs(k.delta) / 2
        depth = Y / math.cos(half)       # |V M| = |(-Y tan(D/2), Y)| from the vertex along the bisector
        np.testing.assert_allclose(mid, V[i] + depth * bis, atol=1e-9)
        # turns by the deflection, peak curvature sqrt(c Delta)
        g2 = path.evaluate(np.array([k.s_start, k.s_mid, k.s_start + 2 * k.geometry.L]))
        assert g2.tangent[2] - g2.tangent[0] == pytest.approx(k.delta, abs=1e-12)
        assert abs(g2.kappa[1]) == pytest.approx(math.sqrt(k.c * abs(k.delta)), rel=1e-12)


def test_path_is_continuous_with_unit_speed_in_s():
    path = plan_corners(ZIGZAG, LIM)
    s = np.linspace(0, path.length, 20001)
    g = path.evaluate(s)
    ds = s[1] - s[0]
    step = np.hypot(*np.diff(g.xy, axis=0).T)
    np.testing.assert_allclose(step, ds, rtol=1e-6)         # no gaps between pieces, |dp/ds| = 1
    # dtheta/ds = kappa: the trapezoid rule is exact to 1e-6 except in cells where kappa has a kink
    # (piece boundaries), where it is off by at most c ds / 4
    cmax = max(k.c for k in path.corners)
    np.testing.assert_allclose(np.diff(g.tangent) / ds, 0.5 * (g.kappa[1:] + g.kappa[:-1]), atol=cmax * ds / 4 + 1e-6)
    np.testing.assert_allclose(g.xy[-1], ZIGZAG[-1, :2], atol=1e-9)


def test_curvature_continuous_no_jump_larger_than_c_ds():
    tr = smooth_driver_trajectory(ZIGZAG, LIM, dt=0.01)
    path = plan_corners(ZIGZAG, LIM)
    cmax = max(k.c for k in path.corners)
    dk = np.abs(np.diff(tr.curvature))
    ds = np.abs(np.diff(tr.s))
    assert (dk <= cmax * ds + 1e-12).all()
    # on a fine grid in s as well, and across every piece boundary
    s = np.linspace(0, path.length, 50001)
    kap = path.evaluate(s).kappa
    assert (np.abs(np.diff(kap)) <= cmax * np.diff(s) + 1e-12).all()
    for pc in path.pieces[1:]:
        a, b = path.evaluate(np.array([pc.s0 - 1e-9, pc.s0 + 1e-9])).kappa
        assert abs(a - b) <= cmax * 2e-9 + 1e-12
    # while a polyline's corner (no clothoid) would jump: the check can fail
    assert np.abs(kap).max() > 0.5


@pytest.mark.parametrize("seed", range(6))
def test_every_limit_holds_along_the_whole_profile(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 7))
    heading = rng.uniform(-0.6, 0.6, n - 1).cumsum() + rng.choice([-1.0, 1.0], n - 1) * rng.uniform(0.3, 1.4, n - 1)
    steps = rng.uniform(2.0, 4.0, n - 1)[:, None] * np.column_stack([np.cos(heading), np.sin(heading)])
    pts = np.vstack([[0.0, 0.0], np.cumsum(steps, axis=0)])
    lim = Limits(max_speed=float(rng.uniform(0.3, 1.0)), max_accel=float(rng.uniform(0.2, 0.8)),
                 max_lat_accel=float(rng.uniform(0.2, 0.8)), max_lat_jerk=float(rng.uniform(0.2, 2.0)),
                 max_yaw_rate=float(rng.uniform(0.5, 2.0)))
    for mode in (HEADING_TANGENT, HEADING_INTERPOLATE, HEADING_FIXED):
        p3 = np.column_stack([pts, rng.uniform(-3, 3, len(pts))])
        tr = smooth_driver_trajectory(p3, lim, mode, dt=0.01)
        assert_limits(tr, lim)
        np.testing.assert_allclose(tr.pose[-1, :2], pts[-1], atol=1e-9)
        assert tr.speed[-1] == pytest.approx(0.0, abs=1e-12)
    # per corner: c <= j/v^3 and v^2 sqrt(c Delta) <= a_lat (the SCIENCE.md rules)
    for k in plan_corners(pts, lim).corners:
        assert k.c <= lim.max_lat_jerk / k.speed ** 3 * (1 + 1e-12)
        assert k.speed ** 2 * math.sqrt(k.c * abs(k.delta)) <= lim.max_lat_accel * (1 + 1e-12)


def test_trapezoid_on_straights_constant_speed_in_corners():
    lim = Limits(max_speed=0.5, max_accel=0.25, max_lat_accel=0.3, max_lat_jerk=0.5, max_yaw_rate=2.0)
    tr = smooth_driver_trajectory(L_PATH, lim, dt=0.01)
    path = plan_corners(L_PATH, lim)
    k = path.corners[0]
    inside = (tr.s > k.s_start + 1e-9) & (tr.s < k.s_start + 2 * k.geometry.L - 1e-9)
    assert inside.sum() > 10
    np.testing.assert_allclose(tr.speed[inside], tr.speed[inside][0], rtol=1e-12)
    at = tr.tangential_accel[~inside & (tr.speed > 1e-9)]
    # tangential acceleration on the straights: +a, 0 or -a, except one transition sample per switch
    off = ~(np.isclose(at, lim.max_accel) | np.isclose(at, 0.0, atol=1e-9) | np.isclose(at, -lim.max_accel))
    assert off.sum() <= 4
    assert tr.speed.max() == pytest.approx(lim.max_speed, rel=1e-9)        # cruises on the first straight
    # the corner is at the fastest speed its limits allow there: lat accel or lat jerk is active
    v = k.speed
    assert max(v ** 2 * math.sqrt(k.c * abs(k.delta)) / lim.max_lat_accel,
               v ** 3 * k.c / lim.max_lat_jerk) == pytest.approx(1.0, rel=1e-9)


def test_heading_profile_independent_of_the_tangent():
    pts = L_PATH.copy()
    fixed = smooth_driver_trajectory(pts, LIM, HEADING_FIXED)
    np.testing.assert_allclose(fixed.pose[:, 2], 0.0, atol=0)              # tangent turns 90 deg, heading stays
    tang = np.arctan2(fixed.vel[:, 1], fixed.vel[:, 0])[fixed.speed > 1e-6]
    assert tang.max() - tang.min() > math.radians(85)
    pts[:, 2] = [0.0, -1.0, 2.5]
    tr = smooth_driver_trajectory(pts, LIM, HEADING_INTERPOLATE)
    path = plan_corners(pts, LIM, HEADING_INTERPOLATE)
    for s_v, th in zip(path.vertex_s, pts[:, 2]):
        k = int(np.argmin(np.abs(tr.s - s_v)))
        assert abs(wrap_angle(tr.pose[k, 2] - th)) < 1e-3
    assert_limits(tr, LIM)
    tan = smooth_driver_trajectory(L_PATH, LIM, HEADING_TANGENT)
    moving = tan.speed > 1e-6
    np.testing.assert_allclose(tan.pose[moving, 2], np.arctan2(tan.vel[moving, 1], tan.vel[moving, 0]), atol=1e-9)


def test_start_heading_overrides_fixed_heading():
    tr = smooth_driver_trajectory(L_PATH, LIM, HEADING_FIXED, start_heading=1.25)
    np.testing.assert_allclose(tr.pose[:, 2], 1.25)
    # plan(): "keep the start heading" = the robot's heading at the start pose
    tr = plan(MODE_SMOOTH_DRIVER, L_PATH, LIM, HEADING_FIXED, start_pose=[0.0, 0.0, -0.4])
    np.testing.assert_allclose(tr.pose[:, 2], -0.4)


def test_collinear_point_is_not_a_corner():
    tr = smooth_driver_trajectory([[0, 0], [1, 0], [3, 0]], LIM)
    assert np.abs(tr.curvature).max() == 0.0
    assert tr.length == pytest.approx(3.0, abs=1e-12)


def test_two_points_rest_to_rest_trapezoid_closed_form():
    lim = Limits(max_speed=0.5, max_accel=0.25)
    tr = smooth_driver_trajectory([[0, 0], [3, 4]], lim, dt=0.01)
    # T = d/v + v/a for a trapezoid that reaches v
    assert tr.duration == pytest.approx(5.0 / 0.5 + 0.5 / 0.25, abs=0.01 + 1e-9)
    np.testing.assert_allclose(tr.pose[-1, :2], [3.0, 4.0], atol=1e-9)


def test_corner_that_does_not_fit_is_rejected_with_reason():
    with pytest.raises(ValueError, match=r"corner at point 1 .* does not fit between its segments"):
        smooth_driver_trajectory([[0, 0], [0.05, 0], [0.05, 0.05], [1, 1]],
                                 Limits(max_lat_jerk=0.05, max_lat_accel=0.05),
                                 settings=SmoothDriverSettings(min_corner_speed=0.2))
    with pytest.raises(ValueError, match="reverses direction"):
        smooth_driver_trajectory([[0, 0], [1, 0], [0.5, 0]], LIM)


@pytest.mark.parametrize("points, match", [
    ([[0.0, 0.0]], "fewer than 2 points"),
    ([[0.0, 0.0], [math.nan, 1.0]], "point 1 has a NaN"),
    ([[0.0, 0.0], [0.0, 0.0]], "points 0 and 1 coincide"),
    ([[0.0, 0.0, 0.0, 0.0]], "shape"),
])
def test_invalid_goals_rejected_with_reason(points, match):
    with pytest.raises(ValueError, match=match):
        smooth_driver_trajectory(points, LIM)
    with pytest.raises(ValueError, match=match):
        plan(MODE_SMOOTH_DRIVER, points, LIM)


@pytest.mark.parametrize("field", ["max_speed", "max_accel", "max_lat_accel", "max_lat_jerk", "max_yaw_rate",
                                   "max_yaw_accel"])
def test_limit_not_positive_rejected(field):
    with pytest.raises(ValueError, match=f"{field} must be > 0"):
        Limits(**{field: -0.1})


def test_settings_validated():
    with pytest.raises(ValueError, match="min_corner_speed"):
        SmoothDriverSettings(min_corner_speed=0.0)


def test_sharpest_is_the_binding_rule():
    lim = Limits(max_lat_accel=0.3, max_lat_jerk=0.5, max_yaw_rate=10.0)
    v, d = 0.4, 1.0
    c = sharpest(v, d, lim, tangent_heading=True)
    assert c == pytest.approx(min(0.5 / v ** 3, 0.3 ** 2 / (v ** 4 * d)), rel=1e-15)


# -- ROTATE ---------------------------------------------------------------------------------------

def test_rotate_trapezoidal_yaw_profile():
    lim = Limits(max_yaw_rate=0.8, max_yaw_accel=1.6)
    angle = -2.0
    tr = rotate_in_place([1.0, 2.0, 0.3], angle, lim, dt=0.01)
    np.testing.assert_allclose(tr.pose[:, :2], [[1.0, 2.0]] * len(tr.t), atol=0)
    assert tr.pose[-1, 2] == pytest.approx(0.3 + angle, abs=1e-12)
    # T = |angle|/w + w/a (trapezoid reaches the rate since |angle| > w^2/a)
    assert tr.duration == pytest.approx(2.0 / 0.8 + 0.8 / 1.6, abs=0.01 + 1e-9)
    assert np.abs(tr.vel[:, 2]).max() == pytest.approx(0.8, rel=1e-12)
    assert np.abs(tr.acc[:, 2]).max() <= 1.6 * (1 + 1e-12)
    fd = np.diff(tr.pose[:, 2]) / tr.dt
    assert np.abs(fd).max() <= 0.8 * (1 + 1e-9)
    tri = rotate_in_place([0, 0, 0], 0.1, lim)                   # triangular: peak sqrt(a angle)
    assert np.abs(tri.vel[:, 2]).max() == pytest.approx(math.sqrt(1.6 * 0.1), rel=0.02)
    t, q, qd, qdd = trapezoid_profile(0.0, 1.0, 1.0, 0.01)
    assert len(t) == 1 and q[0] == 0.0


def test_rotate_via_plan_and_rejections():
    tr = plan(MODE_ROTATE, [[0.5, 0.5, 1.0]], LIM, rotate_angle=math.pi)
    assert tr.pose[-1, 2] == pytest.approx(1.0 + math.pi, abs=1e-12)
    with pytest.raises(ValueError, match="rotate_angle must be finite"):
        plan(MODE_ROTATE, [[0.0, 0.0, 0.0]], LIM, rotate_angle=math.nan)
    with pytest.raises(ValueError, match="mode must be"):
        plan(9, [[0.0, 0.0], [1.0, 0.0]], LIM)


def test_back_to_back_corners_share_their_segment():
    # an S-bend whose middle segment is too short for both corners at full speed: split, no straight left
    lim = Limits(max_speed=1.0, max_accel=0.5, max_lat_accel=0.5, max_lat_jerk=0.5, max_yaw_rate=2.0)
    pts = [[0, 0], [3, 0], [3.5, 0.5], [6.5, 0.5]]
    path = plan_corners(pts, lim)
    a, b = path.corners
    assert a.geometry.d_T + b.geometry.d_T == pytest.approx(math.hypot(0.5, 0.5), rel=1e-9)
    assert [pc.kind for pc in path.pieces] == ["line", "in", "out", "in", "out", "line"]
    tr = smooth_driver_trajectory(pts, lim)
    assert_limits(tr, lim)
    inside = (tr.s > a.s_start) & (tr.s < b.s_start + 2 * b.geometry.L)
    np.testing.assert_allclose(tr.speed[inside], min(a.speed, b.speed), rtol=1e-12)
    dk = np.abs(np.diff(tr.curvature))
    assert (dk <= max(a.c, b.c) * np.abs(np.diff(tr.s)) + 1e-12).all()

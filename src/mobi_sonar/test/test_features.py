"""The pure sonar interpreter: each step on synthetic readings with known answers (fits, covariances by
Monte Carlo, frame changes by finite differences, rejections), then on seeded scans of the simulator's
echo physics against its truth labels (the interpreter never reads them)."""
import math
import subprocess
import sys

import numpy as np
import pytest

from mobi_common.description import load_robot
from mobi_sonar.features import (Corner, InterpretSettings, Line, Region, Ring, chord_patch, fit_corner, fit_plane,
                                 interpret, line_to_frame, map_walls_in_scan, point_to_frame, prepare,
                                 resolve_two_views)

ROBOT = load_robot()
RING = Ring.from_robot(ROBOT)
S = InterpretSettings()


def test_module_does_not_import_rclpy():
    code = "import sys, mobi_sonar.features, mobi_sonar.evaluation; print('rclpy' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip() == "False"


def turn_in_place(steps=72, step=math.radians(5), reads=2):
    """Sensor/bearing/pose arrays of a rotational scan at the origin (readings filled by the caller)."""
    sensor, bearing, pose = [], [], []
    for i in range(steps):
        yaw = i * step
        for _ in range(reads):
            for k in range(RING.count):
                sensor.append(k)
                bearing.append(yaw + RING.angles[k])
                pose.append([0.0, 0.0, yaw])
    return np.array(sensor), np.array(bearing), np.array(pose, float)


def synthetic(rho=None, alpha=None, vertex=None, seed=0, sigma_rel=0.01, steps=72):
    """Readings of one specular plane (rho, alpha) or one dihedral vertex, first echo where the normal /
    the vertex lies inside the cone; +inf elsewhere."""
    rng = np.random.default_rng(seed)
    sensor, bearing, pose = turn_in_place(steps)
    origin = pose[:, :2] + RING.mount_radius * np.column_stack([np.cos(bearing), np.sin(bearing)])
    r = np.full(len(sensor), np.inf)
    for i, (Sx, Sy) in enumerate(origin):
        if rho is not None:
            off = abs(math.remainder(bearing[i] - alpha, 2 * math.pi))
            if off <= RING.half_angle:
                r[i] = rho - (Sx * math.cos(alpha) + Sy * math.sin(alpha))
        else:
            d = np.asarray(vertex) - [Sx, Sy]
            if abs(math.remainder(math.atan2(d[1], d[0]) - bearing[i], 2 * math.pi)) <= RING.half_angle:
                r[i] = float(np.hypot(*d))
    fin = np.isfinite(r)
    r[fin] = r[fin] * (1 + sigma_rel * rng.standard_normal(fin.sum()))
    return prepare(sensor, bearing, r, pose, None, RING, S)


def one_region(scan):
    from mobi_sonar.features import bearing_groups, regions
    regs = regions(bearing_groups(scan, S), scan, RING, S)
    assert len(regs) == 1, [(math.degrees(r.b_min), math.degrees(r.b_max)) for r in regs]
    return regs[0]


def test_plane_fit_recovers_the_wall_and_its_covariance_is_consistent():
    rho, alpha = 1.0, math.radians(80.0)
    nees = []
    for seed in range(200):
        scan = synthetic(rho=rho, alpha=alpha, seed=seed)
        ln = fit_plane(scan, one_region(scan), RING, S)
        d = np.array([ln.rho - rho, math.remainder(ln.alpha - alpha, 2 * math.pi)])
        nees.append(float(d @ np.linalg.solve(ln.cov, d)))
    # 200 fits: the mean NEES of 2 dof inside its 99 % band (chi2(400)/200)
    assert 1.67 < np.mean(nees) < 2.37, np.mean(nees)
    # noise-free: exact
    scan = synthetic(rho=rho, alpha=alpha, sigma_rel=0.0)
    ln = fit_plane(scan, one_region(scan), RING, S)
    assert ln.rho == pytest.approx(rho, abs=1e-6)


def test_a_wall_is_refitted_to_its_plane_echoes():
    """A rough wall's diffuse echoes from the cone's edge, at bearings up to 8 deg past the cone of
    its normal, at ranges a little longer than its plane echoes: one region with them. Fitted to
    all, the wall tilts towards them; refitted to the readings whose axis lies within h (+ 2 sigma
    of its alpha) of its normal, it keeps its plane echoes only and recovers the wall."""
    from mobi_sonar.features import trim_to_cone
    rho, alpha = 1.0, math.radians(80.0)
    rng = np.random.default_rng(4)
    sensor, bearing, pose = turn_in_place()
    origin = pose[:, :2] + RING.mount_radius * np.column_stack([np.cos(bearing), np.sin(bearing)])
    off = np.array([math.remainder(b - alpha, 2 * math.pi) for b in bearing])
    foot = rho - (origin[:, 0] * math.cos(alpha) + origin[:, 1] * math.sin(alpha))
    r = np.full(len(sensor), np.inf)
    plane = np.abs(off) <= RING.half_angle
    edge = (off > RING.half_angle) & (off <= RING.half_angle + math.radians(8.0))
    r[plane] = foot[plane]
    r[edge] = foot[edge] / np.cos(off[edge] - RING.half_angle)     # the cone's edge meets the face
    fin = np.isfinite(r)
    r[fin] *= 1 + 0.01 * rng.standard_normal(fin.sum())
    scan = prepare(sensor, bearing, r, pose, None, RING, S)
    reg = one_region(scan)
    whole = fit_plane(scan, reg, RING, S)
    trimmed = trim_to_cone(scan, reg, whole, RING, S)
    kept = set(scan.index[trimmed.used].tolist())
    assert kept and kept <= set(np.nonzero(plane)[0].tolist())          # plane echoes only
    assert len(kept) >= 0.9 * plane.sum()
    err = lambda ln: abs(math.remainder(ln.alpha - alpha, 2 * math.pi))
    assert err(trimmed) < 0.5 * err(whole)
    d = np.array([trimmed.rho - rho, math.remainder(trimmed.alpha - alpha, 2 * math.pi)])
    assert float(d @ np.linalg.solve(trimmed.cov, d)) < 13.8
    # a clean wall is left as it was
    clean = synthetic(rho=rho, alpha=alpha, seed=5)
    reg = one_region(clean)
    ln = fit_plane(clean, reg, RING, S)
    assert trim_to_cone(clean, reg, ln, RING, S) is ln


def test_free_space_pulls_a_walls_feet_in_by_its_alpha_too():
    """A wall's feet stand where the line is known to lie: at u along it the offset moves by
    (-1, u) . (d rho, d alpha). With 20 deg more alpha sigma, the feet at the ends of the seen
    extent (|u| about 8 cm: the sensors that face the wall) come in by 3 |u| sigma_alpha, the one
    at the middle not at all (there the reading's own range noise still rules)."""
    from dataclasses import replace
    from mobi_sonar.features import _free_space, bearing_groups, regions
    scan = synthetic(rho=1.0, alpha=math.radians(80.0), seed=3)
    groups = bearing_groups(scan, S)
    regs = regions(groups, scan, RING, S)
    ln = interpret(scan, RING, S).lines[0]
    extra = math.radians(20.0)
    loose = replace(ln, cov=ln.cov + np.diag([0.0, extra ** 2]))

    def feet(line):
        poly = _free_space(scan, groups, regs, ["plane"], [line], [], RING)
        r = np.hypot(*poly.T)
        on = r > RING.mount_radius + 1e-9           # the body's vertices elsewhere
        return r[on], np.arctan2(poly[on, 1], poly[on, 0])

    r0, b0 = feet(ln)
    r1, b1 = feet(loose)
    assert len(r0) == len(r1) == 7 and np.allclose(b0, b1)
    u = np.abs(r0 * np.sin(b0 - ln.alpha))          # along the line, from the robot's foot on it
    shrink = r0 - r1
    assert np.all(shrink >= -1e-9)
    ends = u > 0.06
    assert ends.sum() >= 2
    # 3 u sigma_alpha in place of 3 x the reading's range noise (1 % of about 0.7 m)
    assert np.all(shrink[ends] >= 3.0 * u[ends] * extra - 0.03)
    assert np.all(shrink[ends] <= 3.0 * u[ends] * extra + 0.01)
    assert np.all(shrink[ends] > 0.04)
    assert shrink[np.argmin(u)] < 0.005


def test_corner_fit_recovers_the_vertex_and_its_covariance_is_consistent():
    V = np.array([1.2, 0.9])
    nees = []
    for seed in range(200):
        scan = synthetic(vertex=V, seed=seed)
        c = fit_corner(scan, one_region(scan), RING, S)
        d = c.point - V
        nees.append(float(d @ np.linalg.solve(c.cov, d)))
    assert 1.67 < np.mean(nees) < 2.37, np.mean(nees)


def test_near_plane_and_corner_are_told_apart_by_their_ranges():
    from mobi_sonar.features import curvature_test
    plane = synthetic(rho=0.9, alpha=0.3, seed=1)
    reg = one_region(plane)
    assert curvature_test(plane, reg, fit_plane(plane, reg, RING, S), fit_corner(plane, reg, RING, S)) < -S.curvature_chi2
    f = interpret(plane, RING, S)
    assert len(f.lines) == 1 and not f.lines[0].may_be_corner and not f.corners
    # far away the ranges cannot tell: one ambiguous line and one ambiguous corner
    far = synthetic(rho=5.0, alpha=0.3, seed=1)
    f = interpret(far, RING, S)
    assert len(f.lines) == 1 and f.lines[0].may_be_corner and len(f.corners) == 1 and f.corners[0].ambiguous


def test_chord_patch_is_the_arc_as_a_gaussian():
    mean, cov = chord_patch([0.0, 0.0], 0.0, 2.0, 0.02, math.radians(15))
    assert mean == pytest.approx([2.0, 0.0])
    assert cov[0, 0] == pytest.approx(0.02 ** 2)
    assert math.sqrt(cov[1, 1]) == pytest.approx(2.0 * math.sin(math.radians(15)) / math.sqrt(3))


def _num_jac(f, x, eps=1e-6):
    x = np.asarray(x, float)
    cols = []
    for i in range(len(x)):
        d = np.zeros(len(x))
        d[i] = eps
        cols.append((np.asarray(f(x + d)) - np.asarray(f(x - d))) / (2 * eps))
    return np.column_stack(cols)


def test_frame_changes_match_finite_differences():
    T = np.array([0.7, -0.4, 0.5])
    l_cov = np.diag([1e-4, 1e-5])
    T_cov = np.diag([1e-3, 2e-3, 1e-4])
    rho2, a2, c = line_to_frame(1.3, 0.2, l_cov, T, T_cov)
    # the same line: points on it in B land on it in A
    p_b = np.array([1.3 * math.cos(0.2), 1.3 * math.sin(0.2)]) + 0.8 * np.array([-math.sin(0.2), math.cos(0.2)])
    q, _ = point_to_frame(p_b, np.zeros((2, 2)), T)
    assert q @ [math.cos(a2), math.sin(a2)] == pytest.approx(rho2, abs=1e-12)
    J = _num_jac(lambda v: line_to_frame(v[0], v[1], np.zeros((2, 2)), v[2:])[:2], [1.3, 0.2, *T])
    want = J[:, :2] @ l_cov @ J[:, :2].T + J[:, 2:] @ T_cov @ J[:, 2:].T
    np.testing.assert_allclose(c, want, rtol=1e-5, atol=1e-12)
    Jp = _num_jac(lambda v: point_to_frame(v[:2], np.zeros((2, 2)), v[2:])[0], [*p_b, *T])
    _, cp = point_to_frame(p_b, np.eye(2) * 1e-4, T, T_cov)
    np.testing.assert_allclose(cp, Jp[:, :2] @ (np.eye(2) * 1e-4) @ Jp[:, :2].T + Jp[:, 2:] @ T_cov @ Jp[:, 2:].T,
                               rtol=1e-5, atol=1e-12)


def test_map_walls_land_where_the_scan_sees_them():
    """A wall of the map (x = 3 in map) in a rotational scan's frame: through map -> odom and the
    odometry at the scan's start; its covariance grows with the stop's and with the odometry's
    since map -> odom was published; a passive scan (frame odom) takes map -> odom alone."""
    from mobi_common import se2

    wall = (3.0, 0.0, np.array([3.0, -2.0]), np.array([3.0, 2.0]), np.diag([1e-6, 1e-8]))
    T_mo = np.array([1.0, 2.0, 0.3])
    pose0 = np.array([0.6, -1.5, 0.4])                     # the scan's start in odom
    C_stop = np.diag([4e-4, 4e-4, 1e-4])
    then = (np.array([0.5, -1.4, 0.35]), np.diag([1e-4, 1e-4, 1e-5]))
    cov0 = np.diag([3e-4, 2e-4, 4e-5])
    (rho, alpha, st, en, c), = map_walls_in_scan([wall], T_mo, C_stop, then, (pose0, cov0))
    T_map_scan = se2.compose(T_mo, pose0)
    for p_map in (np.array([3.0, -1.0]), np.array([3.0, 1.5])):      # points of the wall, in the scan's frame
        q, _ = point_to_frame(p_map, np.zeros((2, 2)), se2.inverse(T_map_scan))
        assert q @ [math.cos(alpha), math.sin(alpha)] == pytest.approx(rho, abs=1e-12)
    q, _ = point_to_frame(wall[2], np.zeros((2, 2)), se2.inverse(T_map_scan))
    np.testing.assert_allclose(st, q, atol=1e-12)
    # uncertainty: the wall's own, then the stop's, then the odometry's growth since
    (_, _, _, _, c_none), = map_walls_in_scan([wall], T_mo, np.zeros((3, 3)), (pose0, cov0), (pose0, cov0))
    (_, _, _, _, c_stop), = map_walls_in_scan([wall], T_mo, C_stop, (pose0, cov0), (pose0, cov0))
    np.testing.assert_allclose(c_none, line_to_frame(3.0, 0.0, wall[4], se2.inverse(T_map_scan))[2], rtol=1e-9)
    assert c_stop[0, 0] > c_none[0, 0] + 1e-4 and c[0, 0] > c_stop[0, 0] and c[1, 1] > c_stop[1, 1]
    # a passive scan is in odom
    (rho_o, alpha_o, *_), = map_walls_in_scan([wall], T_mo, C_stop, None, None)
    q, _ = point_to_frame(np.array([3.0, 0.0]), np.zeros((2, 2)), se2.inverse(T_mo))
    assert q @ [math.cos(alpha_o), math.sin(alpha_o)] == pytest.approx(rho_o, abs=1e-12)


def _view(world_pose, rho=None, alpha=None, vertex=None, seed=0):
    """Both hypotheses of the one region a plane / vertex (given in map) makes from ``world_pose``,
    expressed in that view's frame."""
    x, y, th = world_pose
    c, s = math.cos(th), math.sin(th)
    if rho is not None:
        a_b = alpha - th
        r_b = rho - (x * math.cos(alpha) + y * math.sin(alpha))
        scan = synthetic(rho=r_b, alpha=a_b, seed=seed)
    else:
        d = np.asarray(vertex) - [x, y]
        scan = synthetic(vertex=[c * d[0] + s * d[1], -s * d[0] + c * d[1]], seed=seed)
    reg = one_region(scan)
    return fit_plane(scan, reg, RING, S), fit_corner(scan, reg, RING, S)


@pytest.mark.parametrize("truth", ["plane", "corner"])
def test_two_viewpoints_resolve_a_one_beam_segment(truth):
    """Seen from 5 m, a wall and a corner make the same one-beam segment (ambiguous); seen again from
    a stop 1.5 m aside (with the motion's uncertainty), only the right hypothesis agrees."""
    A, B = np.array([0.0, 0.0, 0.0]), np.array([0.3, 1.5, 0.2])
    T_cov = np.diag([0.02 ** 2, 0.02 ** 2, math.radians(1.0) ** 2])
    kw = {"rho": 5.0, "alpha": 0.1} if truth == "plane" else {"vertex": [5.0, 0.5]}
    la, ca = _view(A, seed=1, **kw)
    lb, cb = _view(B, seed=2, **kw)
    kind, d2p, d2c = resolve_two_views(la, ca, lb, cb, B, T_cov)
    assert kind == truth, (d2p, d2c)


def test_bad_readings_are_refused_and_counted():
    sensor, bearing, pose = turn_in_place(steps=2, reads=1)
    r = np.full(len(sensor), 2.0)
    r[0] = np.nan                                      # REP-117 invalid
    r[1] = 50.0                                        # beyond max_range: should have been +inf
    r[2] = 0.01                                        # below min_range: should have been -inf
    r[3] = np.inf                                      # no echo: a reading, not an error
    r[4] = -np.inf
    pose = pose.copy()
    pose[5] = np.nan                                   # a reading with no pose
    bearing = bearing.copy()
    bearing[6] += 1.0                                  # not sensor k's bearing at that pose (a wrong frame)
    sensor = sensor.copy()
    sensor[7] = 40                                     # no such sensor
    cov = np.zeros((len(sensor), 3, 3))
    cov[8] = np.nan
    scan = prepare(sensor, bearing, r, pose, cov, RING, S)
    assert scan.rejected == {"nan_range": 1, "range_out_of_limits": 2, "missing_pose": 1, "bearing_mismatch": 1,
                             "bad_sensor": 1, "bad_pose_covariance": 1}
    assert len(scan) == len(sensor) - 7
    f = interpret(scan, RING, S)                       # and interpreting the rest does not fail
    assert f.n_rejected == 7
    assert interpret(prepare([], [], [], np.zeros((0, 3)), None, RING, S), RING, S).lines == []


def test_settings_refuse_nonsense():
    with pytest.raises(ValueError, match="sigma_rel"):
        InterpretSettings(sigma_rel=float("nan"))
    with pytest.raises(ValueError, match="min_region_groups"):
        InterpretSettings(min_region_groups=1)


def test_the_misfit_bound_follows_the_spread_of_a_small_region():
    """The misfit gate's bound is the larger of misfit_chi2r and the 99.9 % point of chi2/dof: a
    mission's stop scans regions of 15-35 readings, whose reduced chi2 spreads far wider than that
    of the experiment's 200-400 (a wall of 35 readings at 1.84 is no mixture)."""
    from scipy.stats import chi2

    from mobi_sonar.features import chi2r_bound
    for k in (14, 20, 33, 100, 234, 400):
        assert chi2r_bound(k) == pytest.approx(chi2.ppf(0.999, k) / k, rel=0.005)
    assert chi2r_bound(33) > 1.84 > S.misfit_chi2r > chi2r_bound(234)


def test_a_vertex_just_behind_a_known_wall_is_its_corner_far_behind_an_image():
    """A vertex seen 12 deg off a known wall's direction from 5 m: 7 cm behind the wall it is a
    door's recess corner of that wall (33 cm past the wall along the axis, 7 cm across it); 50 cm
    behind, more than ``recess_max``, it is a mirror image and its readings are specular."""
    wall = [(1.0, math.pi / 2, np.array([-5.0, 1.0]), np.array([10.0, 1.0]), np.diag([1e-6, 1e-8]))]
    for depth, image in ((0.07, False), (0.5, True)):
        V = np.array([5.0, 1.0 + depth])
        scan = synthetic(vertex=V, seed=3)
        feats = interpret(scan, RING, S, map_lines=wall)
        near = [c for c in feats.corners if np.hypot(*(c.point - V)) < 0.5]
        assert (len(feats.specular) > 0.8 * np.isfinite(scan.range).sum()) == image
        assert bool(near) != image

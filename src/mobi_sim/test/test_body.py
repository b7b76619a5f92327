"""OmniBody: exact kinematics with noise off, motor limits, the error model's statistics, seeded
repeatability, and walls that stop the body without ever being overlapped."""
import math
import subprocess
import sys

import numpy as np
import pytest

from mobi_base.kinematics import forward, inverse, inverse_matrix
from mobi_common import se2
from mobi_common.description import RobotGeometry, bumper_polygon, load_robot
from mobi_sim.omni_body import BodySettings, OmniBody, penetration, se2_step
from mobi_sim.world import load_world, parse_world

ROBOT = load_robot()
GEOM = RobotGeometry.from_description(ROBOT)
EXACT = BodySettings(radius_sigma=0.0, slip_sigma=0.0, motor_tau=0.0)
DEPTH = float(ROBOT["bumpers"]["depth"])


def world_of(walls, posts=()):
    return parse_world({"format": "mobi_world/1", "materials": {"m": {"grey": 100}},
                        "walls": [{"id": f"w{i}", "points": p, "material": "m"} for i, p in enumerate(walls)],
                        "posts": [dict(p, material="m") for p in posts]}, "test_world")


def arc(twist, T):
    """Closed form: body-frame displacement after T s at constant body twist (vx, vy, w)."""
    vx, vy, w = twist
    th = w * T
    if abs(w) < 1e-15:
        return np.array([vx * T, vy * T, 0.0])
    return np.array([(vx * math.sin(th) - vy * (1 - math.cos(th))) / w,
                     (vx * (1 - math.cos(th)) + vy * math.sin(th)) / w, th])


def relative(p1, p2):
    """p2 seen from p1 (p1^-1 composed with p2)."""
    return se2.compose(se2.inverse(p1), p2)


def test_core_modules_do_not_import_rclpy():
    code = "import sys, mobi_sim.omni_body, mobi_sim.encoders; assert 'rclpy' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_se2_step_is_the_constant_twist_arc():
    p = np.array([1.0, -2.0, 0.7])
    for tw in [(0.4, 0.1, 0.9), (0.3, -0.2, 1e-12), (0.0, 0.0, -2.0), (0.5, 0.0, 0.0)]:
        q = se2_step(p, 0.8 * np.array(tw))          # twist * dt in, arc out
        np.testing.assert_allclose(relative(p, q), arc(tw, 0.8), atol=1e-12)
    # composition of two half steps equals one whole step
    tw = 0.4 * np.array([0.4, 0.1, 0.9])
    np.testing.assert_allclose(se2_step(se2_step(p, tw), tw), se2_step(p, 2 * tw), atol=1e-12)


@pytest.mark.parametrize("twist", [(0.3, -0.2, 0.4), (0.0, 0.5, 0.0), (-0.4, 0.0, 0.0), (0.0, 0.0, -1.2),
                                   (0.2, 0.2, 0.8)])
def test_noise_off_motion_matches_kinematics(twist):
    body = OmniBody(ROBOT, None, [2.0, 1.0, 0.3], EXACT, np.random.default_rng(0))
    cmd = inverse(*twist, GEOM)
    assert np.all(np.abs(cmd) < GEOM.wheel_max_speed)
    dt = 0.005
    for _ in range(200):         # the accel-limited ramp (< 0.6 s) is over
        body.step(dt, cmd)
    np.testing.assert_allclose(body.wheel_rate, cmd, atol=1e-12)
    np.testing.assert_allclose(body.twist, forward(cmd, GEOM), atol=1e-12)
    p1, a1 = body.pose.copy(), body.wheel_angle.copy()
    n = 300
    for _ in range(n):
        body.step(dt, cmd)
    np.testing.assert_allclose(relative(p1, body.pose), arc(forward(cmd, GEOM), n * dt), atol=1e-9)
    np.testing.assert_allclose(body.wheel_angle - a1, cmd * n * dt, atol=1e-9)


def test_motor_limits_and_first_order_response():
    s = BodySettings(radius_sigma=0.0, slip_sigma=0.0, motor_tau=0.05)
    body = OmniBody(ROBOT, None, [0, 0, 0], s, np.random.default_rng(0))
    dt = 0.005
    rates = [body.wheel_rate.copy()]
    for _ in range(400):
        body.step(dt, [100.0, -100.0, 5.0])
        rates.append(body.wheel_rate.copy())
    rates = np.array(rates)
    assert np.all(np.abs(np.diff(rates, axis=0)) <= GEOM.wheel_max_accel * dt + 1e-12)
    np.testing.assert_allclose(rates[-1], [GEOM.wheel_max_speed, -GEOM.wheel_max_speed, 5.0], atol=1e-9)
    # an unsaturated small step follows 1 - exp(-t / tau) exactly (discretely)
    body = OmniBody(ROBOT, None, [0, 0, 0], s, np.random.default_rng(0))
    for k in range(1, 21):
        body.step(dt, [0.5, 0.5, 0.5])
        np.testing.assert_allclose(body.wheel_rate, 0.5 * (1 - math.exp(-k * dt / 0.05)), atol=1e-12)


def test_radius_errors_are_drawn_once_and_enter_the_motion():
    s = BodySettings(radius_sigma=0.01, slip_sigma=0.0, motor_tau=0.0)
    body = OmniBody(ROBOT, None, [0, 0, 0], s, np.random.default_rng(5))
    eps = np.random.default_rng(5).normal(0.0, 0.01, 3)
    np.testing.assert_allclose(body.eps, eps)
    np.testing.assert_allclose(body.true_radii, GEOM.wheel_radius * (1 + eps))
    cmd = inverse(0.5, 0.0, 0.0, GEOM)
    for _ in range(200):
        body.step(0.005, cmd)
    p1 = body.pose.copy()
    for _ in range(200):
        body.step(0.005, cmd)
    true_twist = forward((1 + eps) * cmd, GEOM)
    np.testing.assert_allclose(relative(p1, body.pose), arc(true_twist, 1.0), atol=1e-9)


def test_seeded_repeatability():
    w = load_world()

    def run(seed):
        b = OmniBody(ROBOT, w, w.robot_start, BodySettings(), np.random.default_rng(seed))
        cmd = inverse(0.4, 0.05, 0.1, GEOM)
        for _ in range(500):
            b.step(0.005, cmd)
        return b.pose, b.wheel_angle

    a, b, c = run(3), run(3), run(4)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert np.abs(a[0] - c[0]).max() > 1e-6


def test_error_model_statistics_heading_drifts_distance_accurate():
    """Monte Carlo against the docstring's closed forms (slip only): var(th) = (r/3R)^2 slip^2 sum|dphi|,
    var(along) = (2r/3)^2 slip^2 sum sin^2(a_i)|dphi_i|; heading error makes cross-track dominate."""
    slip = 0.045
    s = BodySettings(radius_sigma=0.0, slip_sigma=slip, motor_tau=0.0)
    r, R, a = GEOM.wheel_radius, GEOM.base_radius, GEOM.wheel_alpha
    rng = np.random.default_rng(11)
    cmd = inverse(0.5, 0.0, 0.0, GEOM)
    N, steps, dt = 300, 100, 0.1            # 5 m each; slip is independent of dt
    ends = []
    absphi = None
    for _ in range(N):
        b = OmniBody(ROBOT, None, [0, 0, 0], s, rng)
        for _ in range(steps):
            b.step(dt, cmd)
        ends.append(b.pose.copy())
        absphi = np.abs(b.wheel_angle)      # shaft angles are noise-free: identical every run
    ends = np.array(ends)
    var_th = (r / (3 * R)) ** 2 * slip ** 2 * absphi.sum()
    var_al = (2 * r / 3) ** 2 * slip ** 2 * float(np.sum(np.sin(a) ** 2 * absphi))
    # sample variances of N = 300: relative sigma sqrt(2/N) = 8 %; allow 4 sigma
    assert abs(np.var(ends[:, 2]) / var_th - 1) < 0.33
    exact_x = relative(np.zeros(3), ends[0])[0]  # noise-free along-track reference below
    b0 = OmniBody(ROBOT, None, [0, 0, 0], EXACT, rng)
    for _ in range(steps):
        b0.step(dt, cmd)
    assert abs(np.var(ends[:, 0] - b0.pose[0]) / var_al - 1) < 0.5   # x also gets a tiny 2nd-order term
    del exact_x
    # per metre figures in the docstring
    dist = b0.pose[0]
    assert math.isclose(var_th / dist, 0.154 * slip ** 2, rel_tol=0.02)
    # distance accurate, heading drifts: cross-track sigma several times the along-track sigma
    assert np.std(ends[:, 1]) > 4 * np.std(ends[:, 0] - b0.pose[0])
    assert math.degrees(np.std(ends[:, 2])) > 1.0


def _drive_until_stopped(body, twist_map, steps=2000, dt=0.005, world=None):
    """Drive with a map-frame velocity (converted to the body frame every step); check the
    penetration bound at every step. Returns the list of penetrations."""
    pens = []
    for _ in range(steps):
        c, s = math.cos(body.pose[2]), math.sin(body.pose[2])
        vx = c * twist_map[0] + s * twist_map[1]
        vy = -s * twist_map[0] + c * twist_map[1]
        body.step(dt, inverse(vx, vy, twist_map[2], GEOM))
        d, _ = body.penetration()
        pens.append(d)
        assert d <= DEPTH + 1e-9
    return pens


@pytest.mark.parametrize("approach_deg", list(range(-75, 76, 15)))
@pytest.mark.parametrize("heading_deg", [0, 17, 45])
def test_body_stops_at_a_wall_and_never_overlaps_it(approach_deg, heading_deg):
    world = world_of([[[-20.0, 1.0], [20.0, 1.0]]])
    body = OmniBody(ROBOT, world, [0.0, 0.45, math.radians(heading_deg)], EXACT, np.random.default_rng(0))
    ang = math.radians(90 + approach_deg)
    v = 0.6
    pens = _drive_until_stopped(body, (v * math.cos(ang), v * math.sin(ang), 0.0), steps=500)
    assert body.in_contact and body.contact_owner == "w0"
    assert pens[-1] == pytest.approx(DEPTH, abs=1e-6)      # stopped at contact, shell compressed
    outline = body.outline_map()
    assert outline[:, 1].max() <= 1.0 + DEPTH + 1e-9 and body.pose[1] < 1.0
    p = body.pose.copy()
    for _ in range(20):
        body.step(0.005, body.wheel_rate * 0 + inverse(0.0, 0.0, 0.0, GEOM) + inverse(
            *(np.array([[math.cos(p[2]), math.sin(p[2])], [-math.sin(p[2]), math.cos(p[2])]]) @
              [v * math.cos(ang), v * math.sin(ang)]), 0.0, GEOM))
    np.testing.assert_allclose(body.pose, p, atol=1e-12)    # pushing further: it stays
    np.testing.assert_allclose(body.wheel_rate, 0.0, atol=1e-12)


def test_contact_allows_backing_off_and_sliding():
    world = world_of([[[-20.0, 1.0], [20.0, 1.0]]])
    body = OmniBody(ROBOT, world, [0.0, 0.0, 0.0], EXACT, np.random.default_rng(0))
    _drive_until_stopped(body, (0.0, 0.5, 0.0), steps=600)
    y_contact = body.pose[1]
    _drive_until_stopped(body, (0.5, 0.0, 0.0), steps=200)       # slide along the wall
    assert body.pose[0] > 0.3 and body.pose[1] == pytest.approx(y_contact, abs=1e-9)
    _drive_until_stopped(body, (0.0, -0.5, 0.0), steps=200)      # back off
    assert body.pose[1] < y_contact - 0.2 and body.penetration()[0] == 0.0


@pytest.mark.parametrize("target", ["wall_end", "round_post", "concave_corner", "spin_at_wall"])
def test_edges_posts_corners_never_overlap(target):
    if target == "wall_end":    # a convex edge met by a bumper face and by a dodecagon vertex
        world = world_of([[[1.0, -3.0], [1.0, 0.1]]])
        starts = [(0.0, 0.0, 0.0), (0.0, 0.0, math.radians(15)), (0.0, 0.3, math.radians(40))]
        vel = (0.5, 0.0, 0.0)
    elif target == "round_post":
        world = world_of([[[-9.0, 9.0], [9.0, 9.0]]], posts=[{"id": "p", "center": [1.0, 0.05], "radius": 0.12}])
        starts = [(0.0, 0.0, 0.0), (0.0, 0.0, math.radians(20)), (0.0, -0.2, math.radians(-33))]
        vel = (0.5, 0.0, 0.0)
    elif target == "concave_corner":
        world = world_of([[[1.0, -3.0], [1.0, 1.0], [-3.0, 1.0]]])
        starts = [(0.0, 0.0, 0.0), (0.0, 0.0, math.radians(30)), (-0.5, -0.4, math.radians(-10))]
        vel = (0.4, 0.4, 0.0)
    else:                        # rotate in place while pressed on a wall
        world = world_of([[[-20.0, 1.0], [20.0, 1.0]]])
        starts = [(0.0, 0.0, 0.1)]
        vel = (0.0, 0.5, 0.0)
    for st in starts:
        body = OmniBody(ROBOT, world, st, EXACT, np.random.default_rng(0))
        pens = _drive_until_stopped(body, vel, steps=1000)
        assert body.in_contact and max(pens) <= DEPTH + 1e-9
        if target == "spin_at_wall":
            pens = _drive_until_stopped(body, (0.0, 0.0, 1.0), steps=400)
            assert max(pens) <= DEPTH + 1e-9
        if target == "round_post":
            assert np.hypot(*(body.pose[:2] - [1.0, 0.05])) > 0.12 + 0.3
        # an independent check of the outline against the obstacle geometry
        poly = body.outline_map()
        d, who = penetration(world, bumper_polygon(ROBOT), body.pose)
        assert d <= DEPTH + 1e-9 and who is not None
        assert np.all(np.isfinite(poly))


def test_default_world_hallway_drive_hits_nothing_and_start_overlap_is_refused():
    w = load_world()
    body = OmniBody(ROBOT, w, w.robot_start, BodySettings(), np.random.default_rng(2))
    cmd = inverse(0.8, 0.0, 0.0, GEOM)
    for _ in range(500):
        body.step(0.01, cmd)
    assert body.pose[0] > 4.0 and body.penetration()[0] <= DEPTH + 1e-9
    with pytest.raises(ValueError, match=r"start pose .* overlaps 'corridor_north'"):
        OmniBody(ROBOT, w, [5.0, 0.9, 0.0], BodySettings(), np.random.default_rng(0))
    with pytest.raises(ValueError, match="slip_sigma"):
        BodySettings(slip_sigma=-1.0)
    body = OmniBody(ROBOT, w, w.robot_start, BodySettings(), np.random.default_rng(2))
    with pytest.raises(ValueError, match="finite"):
        body.step(0.01, [float("nan"), 0.0, 0.0])
    # the kinematics the body uses is the base's
    np.testing.assert_allclose(np.linalg.inv(body.K_fwd), inverse_matrix(GEOM), atol=1e-12)

"""Trajectory follower in a pure closed loop: a perfect omnidirectional base (the body twist
integrated exactly over each cycle) plus disturbances, at 100 Hz."""
import math

import numpy as np
import pytest

from mobi_base import kinematics
from mobi_base.follower import Follower, FollowerSettings
from mobi_base.smooth_driver import smooth_driver_trajectory
from mobi_base.trajectory import (HEADING_FIXED, HEADING_INTERPOLATE, HEADING_TANGENT, Limits,
                                  rotate_in_place, wrap_angle)
from mobi_common.description import RobotGeometry, load_robot

GEOM = RobotGeometry.from_description(load_robot())
DT = 0.01
L_HALL = [[0.0, 0.0, 0.0], [6.0, 0.0, 0.0], [6.0, 4.0, 0.0]]     # an L-shaped hallway path
LIM = Limits(max_speed=0.5, max_accel=0.5, max_lat_accel=0.5, max_lat_jerk=1.0, max_yaw_rate=1.0)


def integrate(p, twist, dt):
    """Exact SE(2) motion under a constant body twist (vx, vy, w) for dt."""
    vx, vy, w = twist
    ph = w * dt
    a, b = (1.0, 0.0) if abs(ph) < 1e-12 else (math.sin(ph) / ph, (1 - math.cos(ph)) / ph)
    dx, dy = (a * vx - b * vy) * dt, (b * vx + a * vy) * dt
    c, s = math.cos(p[2]), math.sin(p[2])
    return np.array([p[0] + c * dx - s * dy, p[1] + s * dx + c * dy, p[2] + ph])


def run(f, p0, disturb=None, max_steps=100000):
    """Closed loop; disturb(k, p, twist) -> (p, twist) may alter the state or the executed twist."""
    p = np.asarray(p0, dtype=float)
    log = []
    for k in range(max_steps):
        o = f.step(p, DT)
        log.append((p.copy(), o))
        if o.done:
            return p, log
        tw = o.twist
        if disturb is not None:
            p, tw = disturb(k, p, tw)
        p = integrate(p, tw, DT)
    raise AssertionError("follower never finished")


def cross_track(traj, xy):
    """Distance from each point (n, 2) to the densely sampled geometric path."""
    d = np.hypot(traj.pose[None, :, 0] - xy[:, None, 0], traj.pose[None, :, 1] - xy[:, None, 1])
    return d.min(axis=1)


def test_perfect_base_tracks_the_L_path_exactly():
    tr = smooth_driver_trajectory(L_HALL, LIM, HEADING_TANGENT, dt=DT)
    f = Follower(tr, GEOM)
    p, log = run(f, tr.pose[0])
    assert log[-1][1].converged
    assert f.rms_error < 1e-6                      # feed-forward alone is exact in the pure simulation
    assert np.hypot(*(p[:2] - tr.pose[-1, :2])) < 1e-6
    assert len(log) <= round(tr.duration / DT) + 2


def test_error_converges_at_the_gain_rate():
    # a straight at constant heading: e_{n} = (1 - k dt)^n e_0 per body axis, exactly
    kx, ky, kth = 3.0, 5.0, 4.0
    tr = smooth_driver_trajectory([[0, 0, 0], [5, 0, 0]], LIM, HEADING_FIXED, dt=DT)
    f = Follower(tr, GEOM, FollowerSettings(k_x=kx, k_y=ky, k_theta=kth))
    e0 = np.array([0.02, -0.03])                   # small enough that the feedback is not clipped
    p = np.array([-e0[0], -e0[1], 0.0])
    for n in range(1, 150):
        o = f.step(p, DT)
        p = integrate(p, o.twist, DT)
        ref, _ = tr.sample(f.tau)
        e = ref[:2] - p[:2]
        np.testing.assert_allclose(e, [e0[0] * (1 - kx * DT) ** n, e0[1] * (1 - ky * DT) ** n], atol=1e-12)
    # a heading error decays at k_theta while the position keeps tracking
    tr2 = smooth_driver_trajectory([[0, 0, 0], [5, 0, 0]], LIM, HEADING_FIXED, dt=DT)
    f2 = Follower(tr2, GEOM, FollowerSettings(k_theta=kth))
    p = np.array([0.0, 0.0, 0.05])
    for n in range(1, 100):
        p = integrate(p, f2.step(p, DT).twist, DT)
        assert wrap_angle(tr2.sample(f2.tau)[0][2] - p[2]) == pytest.approx(-0.05 * (1 - kth * DT) ** n, abs=1e-12)


def test_L_path_with_disturbances_within_2cm_and_1deg():
    rng = np.random.default_rng(7)
    tr = smooth_driver_trajectory(L_HALL, LIM, HEADING_TANGENT, dt=DT)
    f = Follower(tr, GEOM)
    kick_step = 800

    def disturb(k, p, tw):
        tw = tw * np.array([0.97, 1.02, 0.98])                      # wheel slip / calibration error
        tw = tw + np.array([0.0, 0.01, 0.0])                         # a steady lateral push [m/s]
        tw = tw + rng.normal(0.0, [0.005, 0.005, 0.005])             # motor noise
        if k == kick_step:                                           # a knock: 3 cm and 1 deg
            p = p + np.array([0.03, -0.02, math.radians(1.0)])
        return p, tw

    p, log = run(f, tr.pose[0], disturb)
    errs = np.array([o.position_error for _, o in log])
    assert log[-1][1].converged
    assert f.rms_error <= 0.02
    assert np.hypot(*(p[:2] - tr.pose[-1, :2])) <= 0.02
    assert abs(wrap_angle(p[2] - tr.pose[-1, 2])) <= math.radians(1.0)
    # after the knock the error comes back below 5 mm within 1.5 s (rate k = 4/s: e^-6 of 3.6 cm)
    assert errs[kick_step + 1] > 0.03
    assert errs[kick_step + 150] < 0.005


def test_saturated_wheels_slow_along_the_path_instead_of_leaving_it():
    fast = Limits(max_speed=2.0, max_accel=1.0, max_lat_accel=1.0, max_lat_jerk=2.0, max_yaw_rate=2.0)
    pts = [[0, 0, 0], [8, 0, 0], [8, 5, 0]]
    tr = smooth_driver_trajectory(pts, fast, HEADING_INTERPOLATE, dt=DT)
    # the trajectory itself asks for more than the wheels can give
    need = np.abs(kinematics.inverse_matrix(GEOM) @ np.column_stack([
        np.cos(tr.pose[:, 2]) * tr.vel[:, 0] + np.sin(tr.pose[:, 2]) * tr.vel[:, 1],
        -np.sin(tr.pose[:, 2]) * tr.vel[:, 0] + np.cos(tr.pose[:, 2]) * tr.vel[:, 1], tr.vel[:, 2]]).T).max()
    assert need > 1.2 * GEOM.wheel_max_speed
    f = Follower(tr, GEOM)
    p, log = run(f, tr.pose[0])
    wheels = np.array([o.wheel_rates for _, o in log])
    assert np.abs(wheels).max() <= f.wheel_limit * (1 + 1e-9)
    assert any(o.saturated for _, o in log) and min(o.time_scale for _, o in log) < 0.8
    # slower in time, but on the path: the reference waited for the robot
    assert len(log) * DT > tr.duration + 1.0
    assert max(o.position_error for _, o in log) < 0.01
    xy = np.array([q[:2] for q, _ in log])
    assert cross_track(tr, xy[::5]).max() < 0.01
    assert log[-1][1].converged


def test_body_twist_caps_met_by_time_scaling():
    # the base clamps every twist to its own velocity limits: the follower meets them by slowing the
    # reference, so the clamp never bites and the robot stays on the path
    tr = smooth_driver_trajectory(L_HALL, LIM, HEADING_TANGENT, dt=DT)
    f = Follower(tr, GEOM, max_speed=0.3, max_yaw_rate=0.4)
    p, log = run(f, tr.pose[0] + np.array([0.0, 0.01, 0.0]))
    tw = np.array([o.twist for _, o in log])
    assert np.hypot(tw[:, 0], tw[:, 1]).max() <= 0.3 * (1 + 1e-9)
    assert np.abs(tw[:, 2]).max() <= 0.4 * (1 + 1e-9)
    assert len(log) * DT > tr.duration + 10.0                 # 0.5 m/s asked, 0.3 m/s allowed
    assert max(o.position_error for _, o in log[100:]) < 1e-3  # once the 1 cm start offset is gone
    assert log[-1][1].converged
    with pytest.raises(ValueError, match="max_speed must be a finite number > 0"):
        Follower(tr, GEOM, max_speed=0.0)


def test_heading_profile_followed_independently():
    pts = np.array([[0.0, 0.0, 0.0], [4.0, 0.0, math.pi / 2], [4.0, 3.0, -math.pi / 2]])
    tr = smooth_driver_trajectory(pts, LIM, HEADING_INTERPOLATE, dt=DT)
    f = Follower(tr, GEOM)
    p, log = run(f, tr.pose[0])
    poses = np.array([q for q, _ in log])
    twists = np.array([o.twist for _, o in log])
    # the robot really translates sideways and backwards at times while it rotates
    assert (twists[:, 1] < -0.2).any() or (twists[:, 1] > 0.2).any()
    assert (np.abs(twists[:, 2]) > 0.2).any()
    heading_err = np.abs(wrap_angle(poses[:, 2] - np.interp(np.arange(len(poses)) * DT, tr.t, tr.pose[:, 2])))
    assert heading_err.max() < math.radians(0.5)
    assert abs(wrap_angle(p[2] + math.pi / 2)) < math.radians(1.0)
    assert f.rms_error < 1e-3


def test_rotate_in_place_followed():
    tr = rotate_in_place([1.0, -1.0, 0.2], 2.5, LIM, dt=DT)
    f = Follower(tr, GEOM)
    p, log = run(f, [1.0, -1.0, 0.2])
    assert abs(wrap_angle(p[2] - 2.7)) < math.radians(0.3)
    assert max(np.hypot(q[0] - 1.0, q[1] + 1.0) for q, _ in log) < 1e-9
    assert log[-1][1].progress == 1.0


def test_progress_and_settle_timeout_when_blocked():
    tr = smooth_driver_trajectory([[0, 0], [1, 0]], LIM, dt=DT)
    f = Follower(tr, GEOM, FollowerSettings(settle_timeout=0.5))
    p = np.zeros(3)                       # the base never moves (stuck)
    prog = []
    for _ in range(10000):
        o = f.step(p, DT)
        prog.append(o.progress)
        if o.done:
            break
    assert o.done and not o.converged
    assert np.all(np.diff(prog) >= 0) and prog[-1] == 1.0
    assert o.position_error == pytest.approx(1.0, abs=1e-9)
    assert len(prog) * DT == pytest.approx(tr.duration + 0.5, abs=2 * DT)
    # the feedback is clipped: never more than max_correction_speed beyond the reference
    np.testing.assert_allclose(f.step(p, DT).twist, 0.0)


def test_wheel_rates_are_the_inverse_kinematics_of_the_twist():
    tr = smooth_driver_trajectory(L_HALL, LIM, dt=DT)
    f = Follower(tr, GEOM)
    o = f.step([0.01, 0.0, 0.0], DT)
    np.testing.assert_allclose(o.wheel_rates, kinematics.inverse(*o.twist, GEOM), atol=1e-12)


def test_bad_inputs_rejected():
    tr = smooth_driver_trajectory(L_HALL, LIM, dt=DT)
    f = Follower(tr, GEOM)
    with pytest.raises(ValueError, match="pose must be 3 finite numbers"):
        f.step([0.0, math.nan, 0.0], DT)
    with pytest.raises(ValueError, match="dt must be > 0"):
        f.step([0.0, 0.0, 0.0], 0.0)
    with pytest.raises(ValueError, match="k_x must be a finite number > 0"):
        FollowerSettings(k_x=0.0)
    with pytest.raises(ValueError, match="wheel_speed_margin"):
        FollowerSettings(wheel_speed_margin=1.5)

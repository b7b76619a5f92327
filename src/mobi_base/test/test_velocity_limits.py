"""cmd_vel limiter and watchdog: limits hold exactly, silence stops the robot within 0.5 s."""
import math

import numpy as np
import pytest

from mobi_base.velocity_limits import TwistLimiter, VelocityLimits, clamp_twist, ramp_towards

LIM = VelocityLimits()
DT = 0.01


def test_clamp_keeps_direction():
    t = clamp_twist([3.0, 4.0, 5.0], LIM)
    assert math.hypot(t[0], t[1]) == pytest.approx(LIM.max_speed)
    assert t[0] / t[1] == pytest.approx(0.75)
    assert t[2] == LIM.max_yaw_rate
    assert clamp_twist([0.1, 0.0, -9.0], LIM)[2] == -LIM.max_yaw_rate
    np.testing.assert_array_equal(clamp_twist([0.1, -0.2, 0.3], LIM), [0.1, -0.2, 0.3])


def test_ramp_vector():
    out = ramp_towards([0, 0, 0], [3.0, 4.0, 1.0], 0.5, 0.1)
    np.testing.assert_allclose(out, [0.3, 0.4, 0.1])
    np.testing.assert_allclose(ramp_towards([0, 0, 0], [0.1, 0, -0.05], 0.5, 0.1), [0.1, 0, -0.05])


def test_acceleration_and_speed_limits_hold():
    lim = TwistLimiter(LIM)
    t = 0.0
    lim.command([2.0, 1.0, 3.0], t)
    prev = np.zeros(3)
    for k in range(300):
        t += DT
        lim.command([2.0, 1.0, 3.0], t)
        out, timed_out = lim.step(t, DT)
        assert not timed_out
        dv = out - prev
        assert math.hypot(dv[0], dv[1]) <= LIM.max_accel * DT + 1e-12
        assert abs(dv[2]) <= LIM.max_yaw_accel * DT + 1e-12
        assert math.hypot(out[0], out[1]) <= LIM.max_speed + 1e-12
        assert abs(out[2]) <= LIM.max_yaw_rate + 1e-12
        prev = out
    # reached the clamped target: speed limit along (2, 1), yaw at its limit
    np.testing.assert_allclose(out[:2], LIM.max_speed * np.array([2.0, 1.0]) / math.sqrt(5), atol=1e-12)
    assert out[2] == pytest.approx(LIM.max_yaw_rate)
    # 1 s at 0.5 m/s^2 reaches 0.5 m/s: the first 100 steps ramp linearly
    lim2 = TwistLimiter(LIM)
    lim2.command([1.0, 0.0, 0.0], 0.0)
    for k in range(50):
        lim2.command([1.0, 0.0, 0.0], k * DT)
        out, _ = lim2.step(k * DT, DT)
    assert out[0] == pytest.approx(50 * DT * LIM.max_accel, abs=1e-12)


@pytest.mark.parametrize("cmd", [[0.5, 0.0, 0.0], [0.0, -0.5, 0.8], [0.3, 0.4, -0.8], [0.0, 0.0, 0.8]])
def test_silence_stops_within_half_a_second(cmd):
    lim = TwistLimiter(LIM)
    t = 0.0
    for k in range(400):            # 4 s at full speed
        t = k * DT
        lim.command(cmd, t)
        out, _ = lim.step(t, DT)
    np.testing.assert_allclose(out, clamp_twist(cmd, LIM), atol=1e-12)
    t_last = t
    stopped_at = None
    direction = out / np.linalg.norm(out)
    while t < t_last + 1.0:
        t += DT
        out, timed_out = lim.step(t, DT)
        assert timed_out == (t - t_last > LIM.cmd_timeout)
        if np.linalg.norm(out) > 0:     # the stop keeps the path direction
            np.testing.assert_allclose(out / np.linalg.norm(out), direction, atol=1e-12)
        if stopped_at is None and not np.any(out):
            stopped_at = t
    assert stopped_at is not None
    assert stopped_at - t_last <= LIM.cmd_timeout + LIM.stop_time + 1.5 * DT
    assert stopped_at - t_last <= 0.45
    # holds zero and a new command revives it
    out, _ = lim.step(t + DT, DT)
    assert not np.any(out)
    lim.command([0.2, 0, 0], t + 2 * DT)
    out, timed_out = lim.step(t + 2 * DT, DT)
    assert not timed_out and out[0] == pytest.approx(LIM.max_accel * DT)


def test_clock_going_back_counts_as_silence():
    lim = TwistLimiter(LIM)
    lim.command([0.3, 0.0, 0.0], 10.0)
    assert not lim.timed_out(10.05)
    assert lim.timed_out(9.0)


def test_no_command_ever_is_stopped():
    lim = TwistLimiter(LIM)
    out, timed_out = lim.step(5.0, DT)
    assert timed_out and not np.any(out)


def test_stop_and_bad_input():
    lim = TwistLimiter(LIM)
    lim.command([0.3, 0, 0], 0.0)
    lim.step(0.01, DT)
    lim.stop()
    assert not np.any(lim.output) and lim.timed_out(0.02)
    with pytest.raises(ValueError):
        lim.command([float("nan"), 0, 0], 0.0)
    with pytest.raises(ValueError):
        lim.command([0, float("inf"), 0], 0.0)
    with pytest.raises(ValueError):
        lim.step(0.0, 0.0)
    with pytest.raises(ValueError, match="max_speed"):
        VelocityLimits(max_speed=0.0)
    with pytest.raises(ValueError, match="cmd_timeout"):
        VelocityLimits(cmd_timeout=float("nan"))


def test_stop_latency_bound_of_defaults():
    from mobi_common.description import RobotGeometry, load_robot
    from mobi_base.velocity_limits import stop_latency_bound
    geom = RobotGeometry.from_description(load_robot())
    b = stop_latency_bound(LIM, geom)
    # 0.1 + max(0.15, (0.4 + 0.25 * 0.6) / 0.05 / 40) + 0.1 = 0.475
    assert b == pytest.approx(0.1 + 0.275 + 0.1, abs=1e-12)
    assert b <= 0.5
    assert stop_latency_bound(VelocityLimits(max_speed=1.2, max_yaw_rate=2.0), geom) > 0.5


@pytest.mark.parametrize("cmd", [[0.4, 0.0, 0.0], [0.0, -0.4, 0.0], [0.0, 0.0, 0.6],
                                 [0.28, 0.28, 0.6], [-0.4, 0.0, -0.6], [0.2, -0.35, 0.6]])
def test_simulated_body_stops_within_half_a_second(cmd):
    """Through mobi_sim's OmniBody (first-order motors with their acceleration limit): once cmd_vel
    falls silent, body speed < 1 cm/s and yaw rate < 0.02 rad/s within 0.5 s."""
    omni_body = pytest.importorskip("mobi_sim.omni_body")
    from mobi_common.description import RobotGeometry, load_robot
    from mobi_base import kinematics as kin
    robot = load_robot()
    geom = RobotGeometry.from_description(robot)
    body = omni_body.OmniBody(robot, None, np.zeros(3), omni_body.BodySettings(slip_sigma=0.0, radius_sigma=0.0))
    lim = TwistLimiter(LIM)
    t = 0.0
    for _ in range(300):
        lim.command(cmd, t)
        v, _ = lim.step(t, DT)
        body.step(DT, kin.inverse(*v, geom))
        t += DT
    assert np.linalg.norm(body.twist) > 0.3          # really moving
    t_last = t - DT
    while t - t_last <= 0.5 + 1e-9:
        v, _ = lim.step(t, DT)
        body.step(DT, kin.inverse(*v, geom))
        t += DT
    assert math.hypot(body.twist[0], body.twist[1]) < 0.01 and abs(body.twist[2]) < 0.02, body.twist


def test_base_yaml_matches_settings():
    """config/base.yaml: node name 'base', sim time, and exactly the settings' fields with their defaults."""
    import dataclasses
    from pathlib import Path

    import yaml

    from mobi_base.odometry import OdometrySettings

    path = Path(__file__).resolve().parents[1] / "config" / "base.yaml"
    params = yaml.safe_load(path.read_text())["base"]["ros__parameters"]
    assert params.pop("use_sim_time") is True
    for key, cls in (("limits", VelocityLimits), ("odometry", OdometrySettings)):
        sub = params.pop(key)
        assert set(sub) == {f.name for f in dataclasses.fields(cls)}, key
        for f in dataclasses.fields(cls):
            assert sub[f.name] == pytest.approx(f.default, rel=1e-12), f"{key}.{f.name}"
    import importlib
    base_node = importlib.import_module("mobi_base.base_node")
    fields = {f.name: f.default for f in dataclasses.fields(base_node.BaseSettings)}
    assert set(params) == set(fields)
    for k, v in params.items():
        assert v == fields[k], k

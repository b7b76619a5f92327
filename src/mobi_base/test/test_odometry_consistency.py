"""Odometry consistency against the simulator's error model (no ROS; mobi_sim's pure modules).

50 seeded runs each of a 10 m straight drive and of a 2 m square (four legs, a 90 deg turn in place
at each corner) through mobi_sim.omni_body.OmniBody (motors, per-run wheel radius errors, slip) and
mobi_sim.encoders.Encoders (ticks); the odometry core with the shipped OdometrySettings estimates
the end pose and its covariance. The mean NEES over N = 50 runs (3 dof) must lie in the 95 % band
[2.36, 3.72] (SCIENCE.md §9), and the cross-track error must dominate the along-track error.
Seeds here are disjoint from the ones tools/fit_odometry.py fitted on.
"""
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from mobi_common import se2
from mobi_common.description import RobotGeometry, load_robot
from mobi_base import kinematics
from mobi_base.odometry import Odometry, OdometrySettings, dead_reckon
from mobi_base.velocity_limits import wheel_schedule

omni_body = pytest.importorskip("mobi_sim.omni_body")
encoders = pytest.importorskip("mobi_sim.encoders")

DT = 0.02             # physics step and encoder reading period [s] (the slip model is step-size free)
N_RUNS = 50
BAND = (2.36, 3.72)   # chi^2_150 / 50, 95 %
SPEED, YAW_RATE = 0.4, 0.6


def _straight():
    return [((SPEED, 0.0, 0.0), 10.0 / SPEED)]


def _square():
    legs = []
    for _ in range(4):
        legs += [((SPEED, 0.0, 0.0), 2.0 / SPEED), ((0.0, 0.0, YAW_RATE), 0.5 * math.pi / YAW_RATE)]
    return legs


def _run(robot, commands, seed):
    """Encoder angles (K+1, 3) read every step and the true end pose (start = origin = odom)."""
    rng = np.random.default_rng(seed)
    body = omni_body.OmniBody(robot, None, np.zeros(3), omni_body.BodySettings(), rng)
    enc = encoders.Encoders(robot, None, rng)
    angles = [body.wheel_angle.copy()]
    for cmd in commands:
        body.step(DT, cmd)
        angles.append(body.wheel_angle.copy())
    return enc.read(np.array(angles)), body.pose.copy()


@pytest.fixture(scope="module")
def robot():
    return load_robot()


@pytest.fixture(scope="module")
def results(robot):
    geom = RobotGeometry.from_description(robot)
    k_fwd = kinematics.forward_matrix(geom)
    s = OdometrySettings()
    out = {}
    for ri, (name, legs) in enumerate((("straight", _straight()), ("square", _square()))):
        cmds = wheel_schedule(geom, legs, DT)
        rows = []
        for r in range(N_RUNS):
            measured, truth = _run(robot, cmds, 7_000_000 + 1000 * ri + r)
            poses, cov = dead_reckon(np.diff(measured, axis=0) @ k_fwd.T, s)
            rows.append((se2.difference(poses[-1], truth), cov, truth, measured))
        out[name] = rows
    return out


def _mean_nees(rows):
    return float(np.mean([e @ np.linalg.solve(c, e) for e, c, _, _ in rows]))


@pytest.mark.parametrize("name", ["straight", "square"])
def test_mean_nees_inside_95_percent_band(results, name):
    m = _mean_nees(results[name])
    print(f"{name}: mean NEES {m:.3f} over {N_RUNS} runs (band {BAND})")
    assert BAND[0] <= m <= BAND[1], f"{name}: mean NEES {m:.3f} outside {BAND}"


def test_cross_track_dominates_along_track(results):
    rows = results["straight"]
    truth = np.array([t for _, _, t, _ in rows])
    assert np.all(np.abs(truth[:, 0] - 10.0) < 0.15)            # it did drive 10 m
    err = np.array([e for e, _, _, _ in rows])
    rms_along, rms_cross, rms_head = np.sqrt(np.mean(err ** 2, axis=0))
    print(f"straight 10 m: RMS along {rms_along:.4f} m, cross {rms_cross:.4f} m, "
          f"heading {math.degrees(rms_head):.2f} deg")
    assert rms_cross > 3.0 * rms_along                          # the paper: distance good, heading drifts
    assert 1.0 < math.degrees(rms_head) < 8.0                   # "a few degrees"
    # the model says the same, to within the sampling error of an RMS over 50 runs (~ +-20 %)
    c = np.mean([c for _, c, _, _ in rows], axis=0)
    assert rms_cross == pytest.approx(math.sqrt(c[1, 1]), rel=0.3)
    assert rms_along == pytest.approx(math.sqrt(c[0, 0]), rel=0.3)


def test_sequential_node_path_equals_batch(results, robot):
    """The Odometry class (what the node runs) gives the batch result on a simulated run."""
    geom = RobotGeometry.from_description(robot)
    _, cov, _, measured = results["square"][0]
    od = Odometry(geom, OdometrySettings())
    for a in measured:
        od.update(a)
    poses, cb = dead_reckon(np.diff(measured, axis=0) @ kinematics.forward_matrix(geom).T, OdometrySettings())
    np.testing.assert_allclose(od.pose[:2], poses[-1, :2], atol=1e-9)
    assert se2.wrap(od.pose[2] - poses[-1, 2]) == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(od.cov, cb, rtol=1e-8, atol=1e-15)


def test_shipped_yaml_matches_settings_defaults():
    cfg = yaml.safe_load((Path(__file__).resolve().parents[1] / "config" / "base.yaml").read_text())
    odo = cfg["base"]["ros__parameters"]["odometry"]
    d = OdometrySettings()
    for k in ("k_r", "q", "k_phi", "k_xy_phi"):
        assert odo[k] == pytest.approx(getattr(d, k), rel=1e-12), k

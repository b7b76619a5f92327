"""`mobi demo`: the main job.

First version (issue 2): start the `robot` profile (sim + base, separate processes over DDS)
through the real launcher, drive a rectangular loop in the default hallway with ``cmd_vel``
(closed on odometry, as a robot that does not know the truth would), and print odometry against
the simulator's ground truth at every corner with the uncertainty the base reports (1-sigma and
the NEES of the error). The simulator's truth is read here only to report, never to drive.
"""
from __future__ import annotations

import argparse
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

DEMO_DOC = __doc__


@dataclass(frozen=True)
class LoopSettings:
    """A rectangle in odom: `length` along +x from the start, `width` to the left."""

    length: float = 6.0          # [m]
    width: float = 0.5           # [m] (the default hallway is 2 m wide, the robot 0.69 m)
    speed: float = 0.4           # [m/s] cruise
    tolerance: float = 0.02      # [m] waypoint reached
    gain: float = 1.5            # [1/s] proportional gain on the odom error
    yaw_gain: float = 2.0        # [1/s]


def waypoints(s: LoopSettings, start: np.ndarray) -> list[np.ndarray]:
    """Corners of the loop in odom, starting and ending at ``start`` (3,) [m, m, rad]."""
    x0, y0, th = start
    c, sn = math.cos(th), math.sin(th)
    local = [(s.length, 0.0), (s.length, s.width), (0.0, s.width), (0.0, 0.0)]
    return [np.array([x0 + c * a - sn * b, y0 + sn * a + c * b, th]) for a, b in local]


def command_towards(pose: np.ndarray, goal: np.ndarray, s: LoopSettings) -> tuple[float, float, float]:
    """Body twist (vx, vy, w) driving ``pose`` to ``goal`` (both (3,) in odom), speed-capped."""
    dx, dy = goal[0] - pose[0], goal[1] - pose[1]
    c, sn = math.cos(pose[2]), math.sin(pose[2])
    ex, ey = c * dx + sn * dy, -sn * dx + c * dy          # error in the body frame
    vx, vy = s.gain * ex, s.gain * ey
    norm = math.hypot(vx, vy)
    if norm > s.speed:
        vx, vy = vx * s.speed / norm, vy * s.speed / norm
    eth = math.atan2(math.sin(goal[2] - pose[2]), math.cos(goal[2] - pose[2]))
    return vx, vy, s.yaw_gain * eth


def _pose_of(odom_msg) -> np.ndarray:
    p = odom_msg.pose.pose
    yaw = 2.0 * math.atan2(p.orientation.z, p.orientation.w)
    return np.array([p.position.x, p.position.y, math.atan2(math.sin(yaw), math.cos(yaw))])


def _cov3(odom_msg) -> np.ndarray:
    c = np.array(odom_msg.pose.covariance).reshape(6, 6)
    idx = [0, 1, 5]
    return c[np.ix_(idx, idx)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="mobi demo", description=DEMO_DOC,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--world", help="world file (default: the shipped hallway)")
    ap.add_argument("--rate", type=float, default=0.0, help="simulator real-time factor (0: as fast as possible)")
    ap.add_argument("--domain", type=int, default=None, help="ROS_DOMAIN_ID (default: from the pid)")
    ap.add_argument("--run-dir", default=None, help="run directory (default runs/demo-<time>)")
    ap.add_argument("--seed", type=int, default=1, help="simulator seed")
    ap.add_argument("--length", type=float, default=LoopSettings.length)
    ap.add_argument("--width", type=float, default=LoopSettings.width)
    ap.add_argument("--speed", type=float, default=LoopSettings.speed)
    ap.add_argument("--timeout", type=float, default=300.0, help="wall-clock limit [s]")
    ap.add_argument("--no-record", action="store_true", help="do not record the run as an MCAP bag")
    args = ap.parse_args(argv)

    from mobi_common.testing import Probe, isolated_ros_env, pick_domain_id

    domain = args.domain if args.domain is not None else pick_domain_id()
    run_dir = Path(args.run_dir or Path("runs") / time.strftime("demo-%Y%m%d-%H%M%S")).resolve()
    run_dir.mkdir(parents=True, exist_ok=True)
    env = isolated_ros_env(domain)
    os.environ.update(env)
    cmd = [sys.executable, "-m", "mobi_launch.cli", "launch", "robot", "--domain", str(domain),
           "--rate", str(args.rate), "--run-dir", str(run_dir), "--set", f"sim.seed={args.seed}"]
    if args.world:
        cmd += ["--world", args.world]
    record = not args.no_record and _have_recorder()
    if record:
        cmd.append("--record")
    print(f"[demo] run dir {run_dir} (ROS_DOMAIN_ID={domain}); starting: robot profile{' + recorder' if record else ''}")
    launcher = subprocess.Popen(cmd, env=env, start_new_session=True)
    s = LoopSettings(width=args.width, length=args.length, speed=args.speed)
    code = 1
    probe = None
    try:
        probe = Probe("demo", use_sim_time=True)
        code = _drive(probe, s, args.timeout, launcher)
    finally:
        if probe is not None:
            probe.close()
        if launcher.poll() is None:
            launcher.send_signal(signal.SIGINT)
            try:
                launcher.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(launcher.pid, signal.SIGKILL)
                launcher.wait()
    bag = run_dir / "bag"
    if record and bag.exists():
        print(f"[demo] bag: {bag}  (inspect with: scripts/mobi bag info {bag})")
    print(f"[demo] logs: {run_dir}")
    return code


def _have_recorder() -> bool:
    import importlib.util

    return importlib.util.find_spec("mobi_bag.record") is not None


def _drive(probe, s: LoopSettings, timeout: float, launcher) -> int:
    from geometry_msgs.msg import TwistStamped
    from nav_msgs.msg import Odometry

    probe.subscribe("odom", Odometry, keep=10)
    probe.subscribe("sim/ground_truth", Odometry, keep=10)
    pub = probe.node.create_publisher(TwistStamped, "cmd_vel", 10)
    t_end = time.monotonic() + timeout
    print("[demo] waiting for odom and ground truth ...")
    probe.wait_for(lambda: probe.last("odom") is not None and probe.last("sim/ground_truth") is not None
                   or launcher.poll() is not None, 60.0, "odom and ground truth")
    if launcher.poll() is not None:
        print(f"[demo] launcher exited early with code {launcher.returncode}")
        return 1
    start = _pose_of(probe.last("odom"))
    truth0 = _pose_of(probe.last("sim/ground_truth"))
    corners = waypoints(s, start)
    rows = []
    print(f"[demo] driving a {s.length:.1f} m x {s.width:.1f} m loop at {s.speed:.2f} m/s")
    for i, goal in enumerate(corners):
        while True:
            if time.monotonic() > t_end or launcher.poll() is not None:
                print("[demo] gave up: timeout or launcher stopped")
                return 1
            od = probe.last("odom")
            pose = _pose_of(od)
            if math.hypot(goal[0] - pose[0], goal[1] - pose[1]) < s.tolerance:
                break
            vx, vy, w = command_towards(pose, goal, s)
            msg = TwistStamped()
            msg.header.stamp = od.header.stamp
            msg.header.frame_id = "base_link"
            msg.twist.linear.x, msg.twist.linear.y, msg.twist.angular.z = vx, vy, w
            pub.publish(msg)
            stamp = od.header.stamp
            # the next odometry message (event-driven): the loop runs at the odometry rate
            probe.wait_for(lambda stamp=stamp: probe.last("odom").header.stamp != stamp, 10.0, "odometry")
        pub.publish(TwistStamped())
        od, gt = probe.last("odom"), probe.last("sim/ground_truth")
        rows.append(_row(i, od, gt, start, truth0))
        print(rows[-1][0])
    nees = [r[1] for r in rows]
    print(f"[demo] mean NEES over the corners {np.mean(nees):.2f} (3 dof: expect about 3 over many runs)")
    return 0


def _row(i, od, gt, start, truth0):
    """Compare odom and truth, both relative to their start poses (odom starts at the truth start)."""
    from mobi_common import se2

    p_odom = se2.compose(se2.inverse(start), _pose_of(od))
    p_true = se2.compose(se2.inverse(truth0), _pose_of(gt))
    cov = _cov3(od)
    err = p_odom - p_true
    err[2] = math.atan2(math.sin(err[2]), math.cos(err[2]))
    nees = float(err @ np.linalg.solve(cov, err)) if np.linalg.det(cov) > 0 else float("nan")
    sd = np.sqrt(np.diag(cov))
    text = (f"corner {i + 1}: odom ({p_odom[0]:6.3f}, {p_odom[1]:6.3f}, {math.degrees(p_odom[2]):6.2f} deg)"
            f"  truth ({p_true[0]:6.3f}, {p_true[1]:6.3f}, {math.degrees(p_true[2]):6.2f} deg)"
            f"  error ({err[0] * 100:5.1f} cm, {err[1] * 100:5.1f} cm, {math.degrees(err[2]):5.2f} deg)"
            f"  1-sigma ({sd[0] * 100:4.1f} cm, {sd[1] * 100:4.1f} cm, {math.degrees(sd[2]):4.2f} deg)"
            f"  NEES {nees:5.2f}")
    return text, nees


if __name__ == "__main__":
    sys.exit(main())

"""`mobi demo`: the main job.

First version (issue 2): start the `robot` profile (sim + base, separate processes over DDS)
through the real launcher, drive a rectangular loop in the default hallway (each leg a FollowPath
goal the onboard base follows on odometry, as a robot that does not know the truth would; a
heartbeat keeps its link watchdog fed), and print odometry against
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

    length: float = 5.0          # [m]
    width: float = 0.3           # [m] the default hallway is 2 m wide and the robot 0.69 m: the
    #                              odometry's cross-track drift (~11 cm 1-sigma after 5 m) must fit too
    speed: float = 0.4           # [m/s] cruise
    accel: float = 0.4           # [m/s^2] tangential and lateral limit of the legs
    heartbeat_period: float = 0.1  # [s] sim time, keeps the base's link watchdog fed


def waypoints(s: LoopSettings, start: np.ndarray) -> list[np.ndarray]:
    """Corners of the loop in odom, starting and ending at ``start`` (3,) [m, m, rad]."""
    x0, y0, th = start
    c, sn = math.cos(th), math.sin(th)
    local = [(s.length, 0.0), (s.length, s.width), (0.0, s.width), (0.0, 0.0)]
    return [np.array([x0 + c * a - sn * b, y0 + sn * a + c * b, th]) for a, b in local]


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
    ap.add_argument("--rate", type=float, default=4.0,
                    help="simulator real-time factor (0: as fast as possible; the offboard side here is one "
                         "Python process that must keep the base's 1 s link watchdog fed, so keep it modest)")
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
    """The offboard side, as in 1987: send each leg of the loop to the onboard base as a
    FollowPath goal (the base plans and follows it on its own, on sim time, so the run is the
    same at any real-time factor), keep the link alive with a heartbeat, and compare odometry
    with the truth at every corner."""
    from geometry_msgs.msg import Pose2D
    from nav_msgs.msg import Odometry
    from rclpy.action import ActionClient
    from std_msgs.msg import Header

    from mobi_common.node_util import LATCHED_QOS, RELIABLE_QOS, SENSOR_QOS
    from mobi_interfaces.action import FollowPath
    from mobi_interfaces.msg import EStop

    node = probe.node
    probe.subscribe("base/estop", EStop, qos=LATCHED_QOS, keep=10)
    probe.subscribe("odom", Odometry, qos=SENSOR_QOS, keep=10)
    probe.subscribe("sim/ground_truth", Odometry, qos=SENSOR_QOS, keep=10)
    heartbeat = node.create_publisher(Header, "base/heartbeat", RELIABLE_QOS)

    def beat():
        m = Header()
        m.stamp = node.get_clock().now().to_msg()
        heartbeat.publish(m)

    node.create_timer(s.heartbeat_period, beat)       # sim time: keeps pace at any rate
    client = ActionClient(node, FollowPath, "base/follow_path")
    t_end = time.monotonic() + timeout
    print("[demo] waiting for odom, ground truth and the base's follow_path server ...")
    probe.wait_for(lambda: (probe.last("odom") is not None and probe.last("sim/ground_truth") is not None
                            and client.server_is_ready()) or launcher.poll() is not None,
                   60.0, "odom, ground truth and base/follow_path")
    if launcher.poll() is not None:
        print(f"[demo] launcher exited early with code {launcher.returncode}")
        return 1
    start = _pose_of(probe.last("odom"))
    truth0 = _pose_of(probe.last("sim/ground_truth"))
    corners = waypoints(s, start)
    rows = []
    print(f"[demo] driving a {s.length:.1f} m x {s.width:.1f} m loop at {s.speed:.2f} m/s "
          f"(Smooth Driver legs followed onboard)")
    for i, goal_pose in enumerate(corners):
        here = _pose_of(probe.last("odom"))
        goal = FollowPath.Goal(frame_id="odom", mode=FollowPath.Goal.MODE_SMOOTH_DRIVER,
                               heading_mode=FollowPath.Goal.HEADING_FIXED, max_speed=s.speed,
                               max_accel=s.accel, max_lat_accel=s.accel, max_lat_jerk=1.0,
                               max_yaw_rate=0.5)
        goal.points = [Pose2D(x=float(here[0]), y=float(here[1]), theta=float(here[2])),
                       Pose2D(x=float(goal_pose[0]), y=float(goal_pose[1]), theta=float(goal_pose[2]))]
        sent = client.send_goal_async(goal)
        handle = probe.wait_for_future(sent, 30.0, f"leg {i + 1} accepted")
        if not handle.accepted:
            print(f"[demo] leg {i + 1} rejected by the base")
            return 1
        done = handle.get_result_async()
        remaining = max(1.0, t_end - time.monotonic())
        probe.wait_for(lambda: done.done() or launcher.poll() is not None, remaining, f"leg {i + 1}")
        if not done.done():
            print("[demo] the launcher stopped during the run")
            return 1
        result = done.result().result
        if result.outcome != FollowPath.Result.OUTCOME_SUCCEEDED:
            estop = probe.last("base/estop")
            why = estop.reason_text if estop is not None and estop.active else result.message
            print(f"[demo] leg {i + 1} ended with outcome {result.outcome}: {why}"
                  + (" - Mobi crashed in this run" if result.outcome == FollowPath.Result.OUTCOME_ESTOPPED else ""))
            return 1
        od, gt = probe.last("odom"), probe.last("sim/ground_truth")
        rows.append(_row(i, od, gt, start, truth0))
        print(rows[-1][0] + f"  tracking RMS {result.rms_tracking_error * 100:.1f} cm")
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

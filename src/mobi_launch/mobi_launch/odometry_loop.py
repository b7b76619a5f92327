"""`mobi loop`: a rectangular loop on odometry alone, in lockstep (the main job before the planner).

Start the `robot` profile (sim + base, separate processes over DDS) through the real launcher, in
lockstep at rate 0 with this program as one more lockstep participant ("demo"), drive a
rectangular loop in the default hallway (each leg a FollowPath goal the onboard base follows on
odometry, as a robot that does not know the truth would; a heartbeat stamped with the sim time
keeps its link watchdog fed), and print odometry against the simulator's ground truth at every
corner with the uncertainty the base reports (1-sigma and the NEES of the error). The simulator's
truth is read here only to report, never to drive.

In lockstep the run is the same, bit for bit, for the same seed, whatever the machine's load:
each leg starts at a sim time fixed by the previous leg's end (FollowPath's start_time), and the
corner reports read odometry and truth at the sim time the leg ended.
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
PARTICIPANT = "demo"                 # this program's name among the lockstep participants
GOAL_RETRY_S = 5.0                   # [s wall] without an answer to a goal before it is sent again


@dataclass(frozen=True)
class LoopSettings:
    """A rectangle in odom: `length` along +x from the start, `width` to the left."""

    length: float = 3.0          # [m]
    width: float = 0.3           # [m] the default hallway is 2 m wide and the robot 0.65 m: the
    #                              odometry's cross-track drift (~6 cm 1-sigma after 3 m) must fit too
    speed: float = 0.4           # [m/s] cruise
    accel: float = 0.4           # [m/s^2] tangential and lateral limit of the legs
    heartbeat_period: float = 0.1  # [s] sim time, keeps the base's link watchdog fed
    first_start: float = 1.0     # [s] sim time the first leg starts at
    pause: float = 0.5           # [s] sim time between the end of a leg and the start of the next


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
    ap = argparse.ArgumentParser(prog="mobi loop", description=DEMO_DOC,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--world", help="world file (default: the shipped hallway)")
    ap.add_argument("--rate", type=float, default=0.0,
                    help="simulator real-time factor (0, the default: as fast as the lockstep participants go)")
    ap.add_argument("--no-lockstep", action="store_true",
                    help="run the simulator free (not waiting for the base and the demo): the run then "
                         "depends on the machine's load")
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
    run_dir = Path(args.run_dir or Path("runs") / time.strftime("loop-%Y%m%d-%H%M%S")).resolve()
    run_dir.mkdir(parents=True, exist_ok=True)
    env = isolated_ros_env(domain)
    os.environ.update(env)
    cmd = [sys.executable, "-m", "mobi_launch.cli", "launch", "robot", "--domain", str(domain),
           "--rate", str(args.rate), "--run-dir", str(run_dir), "--set", f"sim.seed={args.seed}"]
    lockstep = not args.no_lockstep
    cmd += ["--lockstep-with", PARTICIPANT] if lockstep else ["--no-lockstep"]
    if args.world:
        cmd += ["--world", args.world]
    record = not args.no_record and _have_recorder()
    if record:
        cmd.append("--record")
    print(f"[loop] run dir {run_dir} (ROS_DOMAIN_ID={domain}); starting: robot profile{' + recorder' if record else ''}")
    from .launcher import Terminated, child_preexec, stop_launched, terminate_as_interrupt
    s = LoopSettings(width=args.width, length=args.length, speed=args.speed)
    code = 1
    probe = None
    with terminate_as_interrupt():             # SIGTERM/SIGHUP stop the launcher as Ctrl-C does
        launcher = subprocess.Popen(cmd, env=env, start_new_session=True,
                                    preexec_fn=lambda p=os.getpid(): child_preexec(p))
        try:
            probe = Probe("demo", use_sim_time=True)
            code = _drive(probe, s, args.timeout, launcher, lockstep, record)
        except TimeoutError as e:
            print(f"[loop] gave up: {e}")
            code = 1
        except KeyboardInterrupt as e:
            term = isinstance(e, Terminated)
            print(f"[loop] {e if term else 'SIGINT'}: stopping the stack", flush=True)
            code = 128 + (signal.SIGTERM if term else signal.SIGINT)
        finally:
            if probe is not None:
                probe.close()
            stop_launched(launcher, 30.0)
    bag = run_dir / "bag"
    if record and bag.exists():
        print(f"[loop] bag: {bag}  (inspect with: scripts/mobi bag info {bag})")
    print(f"[loop] logs: {run_dir}")
    return code


def _have_recorder() -> bool:
    import importlib.util

    return importlib.util.find_spec("mobi_bag.record") is not None


def _stamp_ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def _drive(probe, s: LoopSettings, timeout: float, launcher, lockstep: bool = True, record: bool = False) -> int:
    """The offboard side, as in 1987: send each leg of the loop to the onboard base as a
    FollowPath goal (the base plans and follows it on its own, on sim time), keep the link alive
    with a heartbeat, and compare odometry with the truth at every corner.

    As a lockstep participant the demo holds the simulation while it decides: from the moment a
    leg's result has arrived until the next leg is accepted by the base (and at the start until the
    first leg is). Each leg starts ``pause`` after the previous one ended, in sim time."""
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import Pose2D
    from nav_msgs.msg import Odometry
    from rclpy.action import ActionClient
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Header

    from mobi_common.node_util import LATCHED_QOS, RELIABLE_QOS, SENSOR_QOS
    from mobi_common.participant import LockstepParticipant
    from mobi_interfaces.action import FollowPath
    from mobi_interfaces.msg import EStop

    node = probe.node
    probe.subscribe("base/estop", EStop, qos=LATCHED_QOS, keep=10)
    # every message, whenever this process gets to take them: the report reads them by stamp
    deep = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
    probe.subscribe("odom", Odometry, qos=deep)
    probe.subscribe("sim/ground_truth", Odometry, qos=deep)
    heartbeat = node.create_publisher(Header, "base/heartbeat", RELIABLE_QOS)
    beat_ns = int(round(s.heartbeat_period * 1e9))
    state = {"done": None, "consumed": True}

    def beat(stamp) -> None:
        heartbeat.publish(Header(stamp=stamp))

    def on_tick(stamp) -> None:                    # every heartbeat_period of sim time, at the tick
        if _stamp_ns(stamp) % beat_ns == 0:
            beat(stamp)

    def gate() -> bool:                            # hold the sim from a leg's result to the next goal
        d = state["done"]
        return state["consumed"] or d is None or not d.done()

    participant = None
    if lockstep:
        participant = LockstepParticipant(node, PARTICIPANT, on_tick=on_tick, gate=gate,
                                          lookahead=0.5 * s.pause)
        participant.hold()
    else:
        node.create_timer(s.heartbeat_period, lambda: beat(node.get_clock().now().to_msg()))
    client = ActionClient(node, FollowPath, "base/follow_path")
    t_end = time.monotonic() + timeout
    print("[loop] waiting for the base's follow_path server ...")
    probe.wait_for(lambda: client.server_is_ready() or launcher.poll() is not None,
                   60.0, "base/follow_path")
    if launcher.poll() is not None:
        print(f"[loop] launcher exited early with code {launcher.returncode}")
        return 1
    if record and lockstep:                        # the bag holds the run from t = 0: wait for the recorder
        from mobi_bag.matching import watch_recording
        from mobi_launch.cli import RECORDER_NODE

        missing = watch_recording(probe, RECORDER_NODE, ("/odom", "/wheels/command", "/sim/ground_truth"))
        try:
            probe.wait_for(lambda: not missing() or launcher.poll() is not None, 60.0, "the recorder")
        except TimeoutError:
            print(f"[loop] the recorder is not matched yet ({'; '.join(missing())}): the bag may miss the "
                  f"start of the run")
        finally:
            missing.close()

    def at(topic: str, t_ns: int, what: str):
        """The message of ``topic`` stamped ``t_ns`` (the newest at or before it when free running)."""
        def find():
            buf = probe.messages.get(topic) or []
            for m in reversed(buf):
                ns = _stamp_ns(m.header.stamp)
                if ns == t_ns or (not lockstep and ns <= t_ns):
                    return m
            return None
        return probe.wait_for(lambda: find() or launcher.poll() is not None, 30.0, what)

    def send(i: int, here: np.ndarray, goal_pose: np.ndarray, start_ns: int):
        goal = FollowPath.Goal(frame_id="odom", mode=FollowPath.Goal.MODE_SMOOTH_DRIVER,
                               heading_mode=FollowPath.Goal.HEADING_FIXED, max_speed=s.speed,
                               max_accel=s.accel, max_lat_accel=s.accel, max_lat_jerk=1.0,
                               max_yaw_rate=0.5)
        if lockstep:
            goal.start_time = Time(sec=start_ns // 1_000_000_000, nanosec=start_ns % 1_000_000_000)
        goal.points = [Pose2D(x=float(here[0]), y=float(here[1]), theta=float(here[2])),
                       Pose2D(x=float(goal_pose[0]), y=float(goal_pose[1]), theta=float(goal_pose[2]))]
        # server_is_ready() can be true before the base's request reader has matched ours: a request
        # sent then is lost. No response within GOAL_RETRY_S: send it again (the newest accepted one
        # is followed; an older one that also got through is preempted by it before it starts)
        sent = []
        for _ in range(6):
            sent.append(probe.in_spin(lambda: client.send_goal_async(goal), 30.0, f"leg {i + 1} sent"))
            try:
                probe.wait_for(lambda: any(f.done() for f in sent), GOAL_RETRY_S, f"leg {i + 1} accepted")
                break
            except TimeoutError:
                print(f"[loop] no answer to leg {i + 1} within {GOAL_RETRY_S:g} s: sending it again")
        else:
            raise TimeoutError(f"leg {i + 1} was never answered by the base")
        handle = [f for f in sent if f.done()][-1].result()
        if not handle.accepted:
            return None
        state["done"], state["consumed"] = probe.in_spin(handle.get_result_async), False
        return state["done"]

    start_ns = int(round(s.first_start * 1e9))
    here = np.zeros(3)                             # the base's odometry starts at the origin of odom
    corners = waypoints(s, here)
    rows = []
    print(f"[loop] driving a {s.length:.1f} m x {s.width:.1f} m loop at {s.speed:.2f} m/s "
          f"(Smooth Driver legs followed onboard{', lockstep' if lockstep else ''})")
    start = truth0 = None
    for i, goal_pose in enumerate(corners):
        done = send(i, here, goal_pose, start_ns)
        if done is None:
            print(f"[loop] leg {i + 1} rejected by the base")
            return 1
        if participant is not None:                # sent and accepted: the sim may go on
            participant.release() if i == 0 else participant.poke()
        if start is None:
            od0 = at("odom", start_ns, "odom at the first leg's start")
            gt0 = at("sim/ground_truth", start_ns, "ground truth at the first leg's start")
            if launcher.poll() is not None:
                print(f"[loop] launcher exited early with code {launcher.returncode}")
                return 1
            start, truth0 = _pose_of(od0), _pose_of(gt0)
        remaining = max(1.0, t_end - time.monotonic())
        probe.wait_for(lambda: done.done() or launcher.poll() is not None, remaining, f"leg {i + 1}")
        if not done.done():
            print("[loop] the launcher stopped during the run")
            return 1
        result = done.result().result
        if result.outcome != FollowPath.Result.OUTCOME_SUCCEEDED:
            estop = probe.last("base/estop")
            why = estop.reason_text if estop is not None and estop.active else result.message
            print(f"[loop] leg {i + 1} ended with outcome {result.outcome}: {why}"
                  + (" - Mobi crashed in this run" if result.outcome == FollowPath.Result.OUTCOME_ESTOPPED else ""))
            return 1
        end_ns = _stamp_ns(result.end_time) if lockstep else _stamp_ns(node.get_clock().now().to_msg())
        od = at("odom", end_ns, f"odom at the end of leg {i + 1}")
        gt = at("sim/ground_truth", end_ns, f"ground truth at the end of leg {i + 1}")
        if launcher.poll() is not None:
            print("[loop] the launcher stopped during the run")
            return 1
        rows.append(_row(i, od, gt, start, truth0))
        print(rows[-1][0] + f"  tracking RMS {result.rms_tracking_error * 100:.1f} cm")
        here = _pose_of(od)
        start_ns = end_ns + int(round(s.pause * 1e9))
    state["consumed"] = True
    if participant is not None:
        participant.poke()
    nees = [r[1] for r in rows]
    print(f"[loop] mean NEES over the corners {np.mean(nees):.2f} (3 dof: expect about 3 over many runs)")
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

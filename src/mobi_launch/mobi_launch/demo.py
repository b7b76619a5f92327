"""`mobi demo`: the main job — the paper's mission (ARCHITECTURE.md §6, docs/demo.md).

Starts the whole `sim` profile (sim, base, stereo, sonar, bumpers, worldmodel, planner; every node
its own process over DDS) through the real launcher, at rate 0 in lockstep, records the run as an
MCAP bag, and asks the planner to go to a named office (`planner/go_to`, default office_105 of the
default building): the planner searches the route over the a-priori plan (building, hall, path
levels), drives it in legs, stops and senses on the way (stereo, sonar; the world model merges
each stop with a Kalman filter and finds walls, halls and doors), finds the door open and passes
it by guarded creep to the room's goal pose.

Progress is printed as it goes (the planner's feedback). At the end it reports: odometry alone
against the filtered pose at the goal, each against the simulator's truth; the error of the final
pose to the room's goal pose (from the world file's door: the truth, read here only to report);
the route taken; the number of stops merged; and where the bag and the logs are. The simulator's
truth (`sim/ground_truth`, the world file) is read by the demo only to report, never by a robot
node.
"""
from __future__ import annotations

import argparse
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

DEMO_DOC = __doc__
DEFAULT_GOAL = "office_105"


def _pose_of(odom_msg) -> np.ndarray:
    p = odom_msg.pose.pose
    yaw = 2.0 * math.atan2(p.orientation.z, p.orientation.w)
    return np.array([p.position.x, p.position.y, math.atan2(math.sin(yaw), math.cos(yaw))])


def true_goal_pose(world, door_id: str, depth: float) -> np.ndarray:
    """The room's goal pose in the world's frame: ``depth`` in through the door's centre on its
    axis, facing in (the side of the door that is inside its room)."""
    from mobi_sim.world import point_in_polygon

    d = next(d for d in world.doors if d["id"] == door_id)
    c = np.asarray(d["center"], float)
    n = np.asarray(d["normal"], float)
    room = world.rooms.get(d["leads_to"])
    if room is not None and not point_in_polygon(c + 0.5 * n, np.asarray(room)):
        n = -n
    p = c + depth * n
    return np.array([p[0], p[1], math.atan2(n[1], n[0])])


def in_start_frame(start_world: np.ndarray, pose_world: np.ndarray) -> np.ndarray:
    from mobi_common import se2
    return se2.compose(se2.inverse(start_world), pose_world)


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mobi demo", description=DEMO_DOC,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--goal", default=DEFAULT_GOAL, help=f"place to go to (default {DEFAULT_GOAL})")
    ap.add_argument("--world", help="world file (default: the shipped default building)")
    ap.add_argument("--plan", help="a-priori plan (default: the shipped one, or drafted from --world)")
    ap.add_argument("--rate", type=float, default=0.0,
                    help="simulator real-time factor (0, the default: as fast as the lockstep participants go)")
    ap.add_argument("--no-lockstep", action="store_true", help="run the simulator free (load-dependent)")
    ap.add_argument("--no-merge", action="store_true",
                    help="odometry and the sketch alone: the planner never senses (planner.use_worldmodel=false)")
    ap.add_argument("--seed", type=int, default=1, help="simulator seed")
    ap.add_argument("--domain", type=int, default=None, help="ROS_DOMAIN_ID (default: from the pid)")
    ap.add_argument("--run-dir", default=None, help="run directory (default runs/demo-<time>)")
    ap.add_argument("--timeout", type=float, default=900.0, help="wall-clock limit [s]")
    ap.add_argument("--no-record", action="store_true", help="do not record the run as an MCAP bag")
    ap.add_argument("--set", action="append", default=[], dest="sets", metavar="NODE.PARAM=VALUE",
                    help="passed to the launcher (repeatable)")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    from mobi_common.testing import Probe, isolated_ros_env, pick_domain_id

    domain = args.domain if args.domain is not None else pick_domain_id()
    run_dir = Path(args.run_dir or Path("runs") / time.strftime("demo-%Y%m%d-%H%M%S")).resolve()
    run_dir.mkdir(parents=True, exist_ok=True)
    args.run_dir = str(run_dir)
    env = isolated_ros_env(domain)
    os.environ.update(env)
    cmd = [sys.executable, "-m", "mobi_launch.cli", "launch", "sim", "--domain", str(domain),
           "--rate", str(args.rate), "--run-dir", str(run_dir), "--set", f"sim.seed={args.seed}"]
    if args.no_lockstep:
        cmd.append("--no-lockstep")
    if args.world:
        cmd += ["--world", args.world]
    if args.plan:
        cmd += ["--plan", args.plan]
    if args.no_merge:
        cmd += ["--set", "planner.use_worldmodel=false"]
    for s in args.sets:
        cmd += ["--set", s]
    record = not args.no_record
    if record:
        cmd.append("--record")
    print(f"[demo] run dir {run_dir} (ROS_DOMAIN_ID={domain}); starting the sim profile"
          f"{' + recorder' if record else ''}{', lockstep at rate ' + format(args.rate, 'g') if not args.no_lockstep else ''}",
          flush=True)
    launcher = subprocess.Popen(cmd, env=env, start_new_session=True)
    code, probe = 1, None
    t0 = time.monotonic()
    try:
        probe = Probe("demo", use_sim_time=True)
        try:
            code = _mission(probe, args, launcher, record, t0)
        except TimeoutError as e:
            print(f"[demo] gave up: {e}")
    finally:
        if probe is not None:
            probe.close()
        if launcher.poll() is None:
            launcher.send_signal(signal.SIGINT)
            try:
                launcher.wait(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(launcher.pid, signal.SIGKILL)
                launcher.wait()
    bag = run_dir / "bag"
    if record and bag.exists():
        print(f"[demo] bag: {bag}  (inspect with: scripts/mobi bag info {bag})")
    print(f"[demo] logs: {run_dir}  (wall {time.monotonic() - t0:.0f} s)")
    return code


def _mission(probe, args, launcher, record: bool, t0: float) -> int:
    from nav_msgs.msg import Odometry
    from rclpy.action import ActionClient
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from mobi_common import se2
    from mobi_common.node_util import LATCHED_QOS
    from mobi_interfaces.action import GoTo
    from mobi_interfaces.msg import EStop, WorldModel

    deep = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
    probe.subscribe("odom", Odometry, qos=deep, keep=50)
    probe.subscribe("sim/ground_truth", Odometry, qos=deep, keep=50)
    probe.subscribe("worldmodel/map", WorldModel, qos=LATCHED_QOS)
    probe.subscribe("base/estop", EStop, qos=LATCHED_QOS, keep=10)
    client = probe.in_spin(lambda: ActionClient(probe.node, GoTo, "planner/go_to"))
    print("[demo] waiting for the planner ...", flush=True)
    probe.wait_for(lambda: (client.server_is_ready() and probe.last("sim/ground_truth") is not None
                            and probe.last("odom") is not None) or launcher.poll() is not None, 180.0,
                   "planner/go_to, odometry and the simulator")
    if launcher.poll() is not None:
        print(f"[demo] the launcher exited early with code {launcher.returncode}")
        return 1
    if record:                                 # the bag should hold the run from the start
        from mobi_launch.cli import RECORDER_NODE

        def recording() -> bool:
            return all(any(i.node_name.startswith(RECORDER_NODE) for i in probe.node.get_subscriptions_info_by_topic(t))
                       for t in ("/odom", "/sim/ground_truth", "/worldmodel/map"))
        try:
            probe.wait_for(lambda: recording() or launcher.poll() is not None, 60.0, "the recorder")
        except TimeoutError:
            print("[demo] the recorder has not subscribed yet: the bag may miss the start of the run")
    truth0 = _pose_of(probe.last("sim/ground_truth"))      # the robot has not moved: no goal yet
    print(f"[demo] go_to {args.goal}", flush=True)
    last = {"line": None}

    def on_feedback(fb):
        f = fb.feedback
        if f.level == "path":
            line = f"[demo] [{time.monotonic() - t0:5.0f} s] leg {f.current_leg}: {f.current_leg_name}"
        else:
            line = f"[demo] route ({f.level} level): {' -> '.join(f.route)}"
        if line != last["line"]:
            print(line, flush=True)
            last["line"] = line
    goal = GoTo.Goal(place=args.goal)
    sent = probe.in_spin(lambda: client.send_goal_async(goal, feedback_callback=on_feedback))
    handle = probe.wait_for_future(sent, 60.0, "go_to accepted")
    if not handle.accepted:
        print(f"[demo] the planner refused go_to {args.goal!r}")
        return 1
    fut = probe.in_spin(handle.get_result_async)
    remaining = max(10.0, args.timeout - (time.monotonic() - t0))
    probe.wait_for(lambda: fut.done() or launcher.poll() is not None, remaining, f"the mission to {args.goal}")
    if not fut.done():
        print(f"[demo] the launcher stopped during the mission (code {launcher.returncode})")
        return 1
    res = fut.result().result
    # the robot at rest after the mission: the latest odometry and truth
    od, gt = probe.last("odom"), probe.last("sim/ground_truth")
    wm = probe.last("worldmodel/map")
    print(f"[demo] {'ARRIVED' if res.success else 'FAILED'}: {res.message}")
    print(f"[demo] route taken (building level): {' -> '.join(res.route) or '-'}")
    true_now = in_start_frame(truth0, _pose_of(gt))
    odo = _pose_of(od)                         # odom starts where map does (the robot's start)
    est = np.array([res.final_pose.x, res.final_pose.y, res.final_pose.theta])

    def err(a, b):
        d = se2.difference(a, b)
        return f"{100 * math.hypot(d[0], d[1]):5.1f} cm, {math.degrees(d[2]):5.2f} deg"
    print(f"[demo] truth          ({true_now[0]:7.3f}, {true_now[1]:7.3f}, {math.degrees(true_now[2]):6.1f} deg) in map")
    print(f"[demo] odometry alone ({odo[0]:7.3f}, {odo[1]:7.3f}, {math.degrees(odo[2]):6.1f} deg)  error to truth {err(odo, true_now)}")
    if wm is not None and wm.frames:
        print(f"[demo] filtered       ({est[0]:7.3f}, {est[1]:7.3f}, {math.degrees(est[2]):6.1f} deg)  error to truth {err(est, true_now)}")
        merged = sum(p.observations > 1 for p in wm.points)
        print(f"[demo] stops sensed and merged: {len(wm.frames)} frames ({max(0, len(wm.frames) - 1)} merges), "
              f"{len(wm.points)} points, {merged} seen from more than one stop; "
              f"{sum(o.kind == o.KIND_WALL for o in wm.objects)} walls, {sum(o.kind == o.KIND_HALL for o in wm.objects)} halls, "
              f"{sum(o.kind == o.KIND_DOOR for o in wm.objects)} doors found")
    if res.success:
        try:
            from mobi_planner.plan import load_plan
            from mobi_sim.world import load_world
            world = load_world(args.world)
            plan = load_plan(_plan_path(args))
            room = plan.rooms.get(args.goal)
            door = room.doors[0] if room is not None else None
            door = next((d for d in (room.doors if room else ()) if d in res.message), door)
            if door is not None:
                g_world = true_goal_pose(world, door, room.goal_depth)
                g_map = in_start_frame(truth0, g_world)
                d = se2.difference(true_now, g_map)
                print(f"[demo] final pose to {args.goal}'s goal pose ({room.goal_depth:g} m in through {door}): "
                      f"{100 * math.hypot(d[0], d[1]):.1f} cm, {math.degrees(d[2]):.1f} deg (truth)")
        except Exception as e:                 # the report must not hide the mission's outcome
            print(f"[demo] (no goal-pose error: {type(e).__name__}: {e})")
    es = probe.last("base/estop")
    if es is not None and es.active:
        print(f"[demo] e-stop active at the end: {es.reason_text}")
    return 0 if res.success else 1


def _plan_path(args):
    if args.plan:
        return args.plan
    if args.world:
        drafted = Path(args.run_dir) / "plan.yaml"        # what the launcher drafted from the world
        if drafted.exists():
            return str(drafted)
    return None


if __name__ == "__main__":
    sys.exit(main())

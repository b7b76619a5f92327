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
the route taken; the number of stops merged; and where the bag and the logs are; then it writes
`mobi report` of the bag into <run-dir>/report (docs/report.md). The simulator's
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

from mobi_bag.report_metrics import in_start_frame, true_goal_pose  # noqa: F401 (shared with mobi report)
from mobi_bag.report_metrics import pose_of as _pose_of

DEMO_DOC = __doc__
DEFAULT_GOAL = "office_105"
#: the line the demo prints when its stack is up and it sends the mission (read by `mobi experiment missions`)
GO_TO_LINE = "[demo] go_to "


def goal_pose(text: str):
    """``X,Y[,THETA_DEG]`` -> (x, y, theta [rad]) in map; None for a place name."""
    parts = text.split(",")
    if len(parts) not in (2, 3):
        return None
    try:
        v = [float(x) for x in parts]
    except ValueError:
        return None
    if not all(math.isfinite(x) for x in v):
        raise ValueError(f"goal pose {text!r}: not finite")
    return (v[0], v[1], math.radians(v[2]) if len(v) == 3 else 0.0)


def _goal_arg(text: str) -> str:
    import argparse
    try:
        goal_pose(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty goal")
    return text


def _domain_arg(text: str) -> int:
    from mobi_launch.cli import domain_arg
    return domain_arg(text)


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mobi demo", description=DEMO_DOC,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--goal", default=DEFAULT_GOAL, type=_goal_arg,
                    help=f"place to go to (default {DEFAULT_GOAL}), or a pose in map (the start frame) "
                         f"as X,Y[,THETA_DEG] [m, deg]")
    ap.add_argument("--then", action="append", default=[], type=_goal_arg, metavar="GOAL",
                    help="another go_to after the first (a place or a pose; repeatable): e.g. to an office "
                         "and back, '--goal office_105 --then 0,0,0'; each mission starts where the last "
                         "ended (out of a room through its door)")
    ap.add_argument("--world", help="world file (default: the shipped default building)")
    ap.add_argument("--plan", help="a-priori plan (default: the shipped one, or drafted from --world)")
    ap.add_argument("--rate", type=float, default=0.0,
                    help="simulator real-time factor (0, the default: as fast as the lockstep participants go)")
    ap.add_argument("--no-lockstep", action="store_true", help="run the simulator free (load-dependent)")
    ap.add_argument("--no-merge", action="store_true",
                    help="odometry and the sketch alone: the planner never senses (planner.use_worldmodel=false)")
    ap.add_argument("--seed", type=int, default=1, help="simulator seed")
    ap.add_argument("--domain", type=_domain_arg, default=None,
                    help="ROS_DOMAIN_ID (refused if a Mobi stack is on it already); default: the first "
                         "domain from the pid's on with no ROS node on it (docs/demo.md)")
    ap.add_argument("--run-dir", default=None, help="run directory (default runs/demo-<time>)")
    ap.add_argument("--timeout", type=float, default=900.0, help="wall-clock limit [s]")
    ap.add_argument("--no-record", action="store_true", help="do not record the run as an MCAP bag")
    ap.add_argument("--no-report", action="store_true",
                    help="do not write the report of the bag (report.md, metrics.json, figures) into <run-dir>/report")
    ap.add_argument("--set", action="append", default=[], dest="sets", metavar="NODE.PARAM=VALUE",
                    help="passed to the launcher (repeatable)")
    ap.add_argument("--attach", action="store_true",
                    help="start no launcher: run the mission against a stack already running on this "
                         "ROS environment (its domain and DDS profile kept as they are), e.g. the onboard "
                         "and offboard launchers of a two-host run (mobi_launch.two_hosts, docs/two_hosts.md)")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    if args.attach:
        return _attached(args)
    from mobi_common.testing import Probe, isolated_ros_env
    from mobi_launch import domains

    try:                                       # a domain nobody uses (a leftover stack would answer go_to)
        domain, how = domains.for_demo(args.domain)
    except domains.DomainError as e:
        print(f"[demo] {e}", file=sys.stderr, flush=True)
        return 2
    print(f"[demo] ROS_DOMAIN_ID={domain} ({how})", flush=True)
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
    from .launcher import Terminated, child_preexec, terminate_as_interrupt
    code, probe, interrupted = 1, None, False
    t0 = time.monotonic()
    # SIGTERM/SIGHUP as SIGINT: the launcher is stopped below whichever ends the demo, and it gets
    # SIGTERM should the demo die without that (it then stops its nodes)
    with terminate_as_interrupt():
        launcher = subprocess.Popen(cmd, env=env, start_new_session=True,
                                    preexec_fn=lambda p=os.getpid(): child_preexec(p))
        try:
            try:
                probe = Probe("demo")
                code = _mission(probe, args, launcher, record, t0)
            except TimeoutError as e:
                print(f"[demo] gave up: {e}")
            except KeyboardInterrupt as e:     # Ctrl-C, or SIGTERM / SIGHUP (Terminated)
                term = isinstance(e, Terminated)
                print(f"[demo] {e if term else 'SIGINT'}: stopping the stack", flush=True)
                code, interrupted = 128 + (signal.SIGTERM if term else signal.SIGINT), True
        finally:
            _stop_launcher(launcher, probe)
    bag = run_dir / "bag"
    if interrupted:
        print(f"[demo] logs: {run_dir}  (interrupted; wall {time.monotonic() - t0:.0f} s)")
        return code
    if record and bag.exists():
        print(f"[demo] bag: {bag}  (inspect with: scripts/mobi bag info {bag})")
        if not args.no_report:
            _report(bag, run_dir / "report", args)
    print(f"[demo] logs: {run_dir}  (wall {time.monotonic() - t0:.0f} s)")
    return code


def _stop_launcher(launcher, probe) -> None:
    """Close the probe and stop the launcher (SIGINT; SIGKILL to its group after 60 s)."""
    from .launcher import stop_launched
    if probe is not None:
        probe.close()
    stop_launched(launcher, 60.0)


class _NoLauncher:
    """Stands for the launcher when the demo attaches to a running stack (it never exits)."""
    returncode = None

    def poll(self):
        return None


def _attached(args) -> int:
    """The mission alone, against the launchers someone else started (``--attach``)."""
    from mobi_common.testing import Probe

    if args.run_dir:
        Path(args.run_dir).mkdir(parents=True, exist_ok=True)
    print(f"[demo] attached to the running stack (ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')})", flush=True)
    t0 = time.monotonic()
    probe = Probe("demo")
    try:
        return _mission(probe, args, _NoLauncher(), not args.no_record, t0)
    except TimeoutError as e:
        print(f"[demo] gave up: {e}")
        return 1
    finally:
        probe.close()
        print(f"[demo] wall {time.monotonic() - t0:.0f} s", flush=True)


def _report(bag: Path, out: Path, args) -> None:
    """`mobi report` of the run's own bag into the run directory (docs/report.md)."""
    from mobi_bag.report import make_report, summary_line

    print(f"[demo] writing the report of the bag (scripts/mobi report {bag} --out {out}) ...", flush=True)
    try:
        m = make_report(bag, out, goal=None if goal_pose(args.goal) else args.goal, world=args.world,
                        plan=_plan_path(args))
    except Exception as e:                     # the report must not hide the mission's outcome
        print(f"[demo] (no report: {type(e).__name__}: {e})")
        return
    print(f"[demo] report: {out / 'report.md'} ({summary_line(m, out).split(': ', 1)[1]})", flush=True)


def _mission(probe, args, launcher, record: bool, t0: float) -> int:
    from geometry_msgs.msg import TransformStamped
    from nav_msgs.msg import Odometry
    from rclpy.action import ActionClient
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from mobi_common import se2
    from mobi_common.node_util import LATCHED_QOS
    from geometry_msgs.msg import Pose2D
    from mobi_interfaces.action import GoTo
    from mobi_interfaces.msg import EStop, WorldModel

    deep = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
    streams: dict = {}                         # topic -> its subscription while watched

    def watch_streams():
        """Odometry and truth, taken at the start and at the end only: at 50 Hz of sim time they
        would cost this process an executor turn per message through the whole mission."""
        for t in ("odom", "sim/ground_truth"):
            def sub(t=t):
                probe.messages[t] = []
                return probe.subscribe(t, Odometry, qos=deep, keep=50)
            streams[t] = probe.in_spin(sub)

    def unwatch_streams():
        for s in streams.values():
            probe.in_spin(lambda s=s: probe.node.destroy_subscription(s))
        streams.clear()
    watch_streams()
    probe.subscribe("worldmodel/map", WorldModel, qos=LATCHED_QOS)
    probe.subscribe("base/estop", EStop, qos=LATCHED_QOS, keep=10)
    probe.subscribe("worldmodel/map_to_odom", TransformStamped, qos=LATCHED_QOS, keep=10)
    client = probe.in_spin(lambda: ActionClient(probe.node, GoTo, "planner/go_to"))
    print("[demo] waiting for the planner ...", flush=True)
    probe.wait_for(lambda: (client.server_is_ready() and probe.last("sim/ground_truth") is not None
                            and probe.last("odom") is not None) or launcher.poll() is not None, 180.0,
                   "planner/go_to, odometry and the simulator")
    if launcher.poll() is not None:
        print(f"[demo] the launcher exited early with code {launcher.returncode}")
        return 1
    if record:                                 # the bag should hold the run from the start
        from mobi_bag.matching import watch_recording
        from mobi_bag.replay_offboard import REPLAY_TOPICS
        from mobi_launch.cli import RECORDER_NODE

        # the truth, and every topic the replay of the bag reads (docs/replay.md), matched both ways
        missing = watch_recording(probe, RECORDER_NODE, ("/sim/ground_truth",) + tuple(REPLAY_TOPICS))
        try:
            probe.wait_for(lambda: not missing() or launcher.poll() is not None, 60.0, "the recorder")
        except TimeoutError:
            print(f"[demo] the recorder is not matched yet ({'; '.join(missing())}): the bag may miss the "
                  f"start of the run")
        finally:
            missing.close()
    truth0 = _pose_of(probe.last("sim/ground_truth"))      # the robot has not moved: no goal yet
    unwatch_streams()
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
    seen = {"t": -1.0, "gids": set()}

    def planners() -> set:
        """GIDs of the planner's route publishers: a restarted planner (kill -9) is a new one. The
        graph is asked at most every 0.5 s (the wait below evaluates this at every message)."""
        now = time.monotonic()
        if now - seen["t"] >= 0.5:
            seen["t"] = now
            seen["gids"] = {bytes(i.endpoint_gid) for i in probe.node.get_publishers_info_by_topic("/planner/route")}
        return seen["gids"]
    deadline = t0 + args.timeout

    def mission(text: str):
        """One go_to: its result, or None (refused, or the launcher stopped: said here)."""
        print(f"{GO_TO_LINE}{text}", flush=True)
        pose = goal_pose(text)
        if pose is None:
            goal = GoTo.Goal(place=text)
        else:
            goal = GoTo.Goal(use_pose=True, pose=Pose2D(x=pose[0], y=pose[1], theta=pose[2]))

        def send():
            known = planners()
            sent = probe.in_spin(lambda: client.send_goal_async(goal, feedback_callback=on_feedback))
            h = probe.wait_for_future(sent, 60.0, "go_to accepted")
            return h, (probe.in_spin(h.get_result_async) if h.accepted else None), known
        handle, fut, known = send()
        if not handle.accepted:
            print(f"[demo] the planner refused go_to {text!r}")
            return None
        for resend in range(3):
            # the mission's result, or a restarted planner (its goal died with it): the task again
            probe.wait_for(lambda: fut.done() or launcher.poll() is not None or bool(planners() - known),
                           max(10.0, deadline - time.monotonic()), f"the mission to {text}")
            if fut.done() or launcher.poll() is not None or resend == 2:
                break
            print(f"[demo] the planner restarted during the mission: go_to {text} again", flush=True)
            probe.wait_for(lambda: client.server_is_ready(), 120.0, "the restarted planner")
            handle, fut, known = send()
            if not handle.accepted:
                print(f"[demo] the restarted planner refused go_to {text!r}")
                return None
        if not fut.done():
            print(f"[demo] the launcher stopped during the mission (code {launcher.returncode})")
            return None
        return fut.result().result
    goals = [args.goal] + list(args.then)
    for k, text in enumerate(goals):
        res = mission(text)
        if res is None:
            return 1
        if k + 1 < len(goals):
            print(f"[demo] {'ARRIVED' if res.success else 'FAILED'} ({text}): {res.message}", flush=True)
            if not res.success:
                break
    args.goal = text                       # the report below is of the last mission
    pose = goal_pose(text)
    # the robot at rest after the mission (it may still settle from its last turn): the latest
    # odometry and truth, and the filtered pose map->odom + odometry, as `mobi report` takes them
    # from the bag's last messages
    from mobi_bag.report_metrics import at_rest

    def settled():
        return all(at_rest([_pose_of(m) for m in probe.messages[t][-50:]]) for t in ("odom", "sim/ground_truth"))
    watch_streams()
    try:
        probe.wait_for(settled, 30.0, "the robot at rest")
    except TimeoutError:
        print("[demo] (the robot has not come to rest within 30 s: the final numbers are taken now)")
    od, gt = probe.last("odom"), probe.last("sim/ground_truth")
    if od is None or gt is None:
        print(f"[demo] {'ARRIVED' if res.success else 'FAILED'}: {res.message}")
        print("[demo] no odometry or truth after the mission within 30 s (the simulator stopped?): no final numbers")
        return 1
    wm, m2o = probe.last("worldmodel/map"), probe.last("worldmodel/map_to_odom")
    print(f"[demo] {'ARRIVED' if res.success else 'FAILED'}: {res.message}")
    print(f"[demo] route taken (building level): {' -> '.join(res.route) or '-'}")
    from mobi_bag.report_metrics import format_error, goal_pose_error, map_counts, pose_error
    from mobi_bag.report_metrics import final_errors as _final
    est = np.array([res.final_pose.x, res.final_pose.y, res.final_pose.theta])
    if m2o is not None:                        # the planner's pose_map(), with the odometry at rest
        tr = m2o.transform
        est = se2.compose([tr.translation.x, tr.translation.y, 2.0 * math.atan2(tr.rotation.z, tr.rotation.w)],
                          _pose_of(od))
    fin = _final(truth0, _pose_of(gt), _pose_of(od), est if (wm is not None and wm.frames) else None)
    true_now = in_start_frame(truth0, _pose_of(gt))

    def line(p):
        return f"({p['x']:7.3f}, {p['y']:7.3f}, {p['theta_deg']:6.1f} deg)"
    print(f"[demo] truth          {line(fin['truth'])} in map")
    print(f"[demo] odometry alone {line(fin['odometry'])}  error to truth {format_error(fin['odometry']['error'])}")
    if fin["filtered"] is not None:
        print(f"[demo] filtered       {line(fin['filtered'])}  error to truth {format_error(fin['filtered']['error'])}")
        c = map_counts(wm)
        print(f"[demo] stops sensed and merged: {c['frames']} frames ({c['merges']} merges), "
              f"{c['points']} points, {c['merged_points']} seen from more than one stop; "
              f"{c['walls']} walls, {c['halls']} halls, {c['doors']} doors found")
    if res.success and pose is not None:       # the error of the truth to the goal pose itself
        e = pose_error(true_now, np.array(pose))
        print(f"[demo] final pose to the goal pose ({pose[0]:.3f}, {pose[1]:.3f}, {math.degrees(pose[2]):.1f} deg): "
              f"{e['pos_cm']:.1f} cm, {e['heading_deg']:.1f} deg (truth)")
    elif res.success:
        try:
            g = goal_pose_error(args.world, _plan_path(args), args.goal, truth0, true_now, hint=res.message)
            if g is not None:
                print(f"[demo] final pose to {args.goal}'s goal pose ({g['depth']:g} m in through {g['door']}): "
                      f"{g['pos_cm']:.1f} cm, {g['heading_deg']:.1f} deg (truth)")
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

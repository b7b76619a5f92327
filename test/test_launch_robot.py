"""The robot profile through the real launcher and real processes (sim + base over DDS).

A probe publishes cmd_vel (geometry_msgs/TwistStamped): in lockstep as a lockstep participant, on
the sim's ticks; free running on a sim-time timer. ``odom`` and ``sim/ground_truth`` must move as
commanded; silence must stop the robot; a base killed with
SIGKILL must be reported by the launcher with its exit code (and restarted, as the profile says);
shutdown must leave no process behind. All waits are bounded and event-driven (Probe.wait_for,
LaunchedRun.wait_for on launcher events).
"""
from __future__ import annotations

import math
import signal

import numpy as np
import pytest

from mobi_launch.harness import process_alive
from mobi_launch.profile import module_exists

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(not (module_exists("mobi_sim.sim_node") and module_exists("mobi_base.base_node")),
                       reason="needs mobi_sim.sim_node and mobi_base.base_node (not written yet)"),
]

RATE = 2.0        # real-time factor cap in lockstep (the probe's cmd_vel is a participant: any rate works)
FREE_RATE = 1.0   # free running: real time, so the probe's 20 Hz cmd_vel keeps up on a loaded machine
CMD_TIMEOUT = 0.1       # [s] the base's cmd_vel watchdog (base.yaml)
FREE_CMD_TIMEOUT = 0.5  # [s] ... widened for the free-running run
# [s] free running only: the base's control timer fires late on a loaded machine (nothing waits for
# it), and with the widened watchdog the base itself warns it may need 0.88 s to stop; the silence
# check allows this much more (a stress run saw 1.4 cm/s left at 0.9 s, still turning at 0.01 rad/s)
FREE_STOP_SLACK = 0.5
WAIT = 60.0       # [s] wall bound on any single wait (loaded 2-core machine)
CMD_PERIOD = 0.05  # [s] sim time between cmd_vel messages (watchdog: CMD_TIMEOUT)
PARTICIPANT = "cmd_vel_probe"   # the lockstep run's probe answers the sim's ticks under this name


def stamp_s(stamp) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


def pose_of(msg) -> np.ndarray:
    """(x, y, yaw) of a nav_msgs/Odometry pose (planar)."""
    q = msg.pose.pose.orientation
    yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
    return np.array([msg.pose.pose.position.x, msg.pose.pose.position.y, yaw])


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class CmdVel:
    """Publishes ``twist`` (vx, vy, wz) on cmd_vel every CMD_PERIOD of sim time; None = silence.

    With ``participant`` (the lockstep run, the sim started ``--lockstep-with`` that name) the probe
    is a lockstep participant: it publishes on the sim's ticks, before answering them, so the
    simulation never runs ahead of its commands however loaded the machine is. Without, on a
    sim-time timer (the free-running run: real time, as a teleop would)."""

    def __init__(self, probe, participant: str | None = None):
        from geometry_msgs.msg import TwistStamped
        from mobi_common.node_util import RELIABLE_QOS
        self.msg_type = TwistStamped
        self.probe = probe
        self.twist: tuple[float, float, float] | None = None
        self.pub = probe.node.create_publisher(TwistStamped, "cmd_vel", RELIABLE_QOS)
        self._last_ns = None
        if participant:
            from mobi_common.participant import LockstepParticipant
            self.participant = probe.in_spin(lambda: LockstepParticipant(probe.node, participant, on_tick=self._on_tick))
        else:
            self.timer = probe.node.create_timer(CMD_PERIOD, self._tick)

    def _on_tick(self, stamp) -> None:
        ns = stamp.sec * 1_000_000_000 + stamp.nanosec
        if self._last_ns is None or ns - self._last_ns >= int(CMD_PERIOD * 1e9) or ns < self._last_ns:
            self._last_ns = ns
            self._tick(stamp)

    def _tick(self, stamp=None) -> None:
        twist = self.twist
        if twist is None:
            return
        m = self.msg_type()
        m.header.stamp = stamp if stamp is not None else self.probe.node.get_clock().now().to_msg()
        m.header.frame_id = "base_link"
        m.twist.linear.x, m.twist.linear.y, m.twist.angular.z = map(float, twist)
        self.pub.publish(m)


def sim_now(probe) -> float:
    return probe.node.get_clock().now().nanoseconds * 1e-9


def at_or_after(msgs, t: float):
    for m in msgs:
        if stamp_s(m.header.stamp) >= t:
            return m
    return None


def wait_sim_time(probe, topic: str, t: float, what: str):
    probe.wait_for(lambda: at_or_after(probe.messages.get(topic, []), t) is not None, WAIT, what)
    return at_or_after(probe.messages[topic], t)


def body_velocity(m0, m1) -> np.ndarray:
    """Mean (vx, vy, wz) between two Odometry messages, in the body frame at m0."""
    p0, p1 = pose_of(m0), pose_of(m1)
    dt = stamp_s(m1.header.stamp) - stamp_s(m0.header.stamp)
    c, s = math.cos(p0[2]), math.sin(p0[2])
    d = p1[:2] - p0[:2]
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], wrap(p1[2] - p0[2])]) / dt


def twists_between(msgs, ta: float, tb: float) -> np.ndarray:
    """(n, 3) body twists (vx, vy, wz) of the Odometry messages stamped in [ta, tb]."""
    return np.array([[m.twist.twist.linear.x, m.twist.twist.linear.y, m.twist.twist.angular.z]
                     for m in msgs if ta <= stamp_s(m.header.stamp) <= tb])


def check_motion(probe, ta: float, tb: float, command) -> None:
    """Odometry and truth move as commanded over [ta, tb] (sim time, after the ramp).

    Odometry comes from the encoders, which see the commanded wheel motion. The median of its
    body twists is the command to 0.01 (the median shrugs off a cmd_vel message that a loaded
    machine delivers late, letting the 0.15 s watchdog dip the speed). Its mean motion between
    the window's poses has the commanded direction, and at most the commanded speed.
    The truth makes the same mean motion as odometry up to the simulator's slip. Per the sim's
    model that is about 0.005 m/s and 0.006 rad/s (1 sigma) over a 3 s drive, so the bounds
    below are about 4 sigma.
    """
    command = np.asarray(command, dtype=float)
    gt_a, od_a = wait_sim_time(probe, "sim/ground_truth", ta, "gt"), wait_sim_time(probe, "odom", ta, "odom")
    gt_b, od_b = wait_sim_time(probe, "sim/ground_truth", tb, "gt"), wait_sim_time(probe, "odom", tb, "odom")
    tw = twists_between(probe.messages["odom"], ta, tb)
    assert len(tw) >= 10, len(tw)
    np.testing.assert_allclose(np.median(tw, axis=0), command, atol=0.01, err_msg="odom twist")
    v_od, v_gt = body_velocity(od_a, od_b), body_velocity(gt_a, gt_b)
    want = np.hypot(command[0], command[1])
    if want > 0:
        assert 0.7 * want <= np.hypot(v_od[0], v_od[1]) <= 1.05 * want, v_od
        assert abs(wrap(math.atan2(v_od[1], v_od[0]) - math.atan2(command[1], command[0]))) < 0.03, v_od
    else:
        assert np.hypot(v_od[0], v_od[1]) < 0.01, v_od
    if command[2] != 0:
        assert 0.7 * command[2] <= v_od[2] <= 1.05 * command[2], v_od
    else:
        assert abs(v_od[2]) < 0.01, v_od
    np.testing.assert_allclose(v_gt[:2], v_od[:2], atol=0.02, err_msg=f"truth {v_gt} vs odom {v_od}")
    np.testing.assert_allclose(v_gt[2], v_od[2], atol=0.025, err_msg=f"truth {v_gt} vs odom {v_od}")


@pytest.fixture(params=["lockstep", "free running"])
def robot(launched, request):
    """The robot profile in lockstep (the default, at RATE) and free running (``--no-lockstep``, at
    FREE_RATE: the real-time behaviour, kept and tested on its own). In lockstep the probe's
    cmd_vel is a lockstep participant too (``--lockstep-with``): the sim waits for it from t = 0,
    and its sim time is the tick it answers (``stack.now``)."""
    from mobi_common.node_util import SENSOR_QOS
    from nav_msgs.msg import Odometry
    lockstep = request.param == "lockstep"
    if lockstep:
        stack = launched("robot", rate=RATE, extra_args=["--lockstep-with", PARTICIPANT], use_sim_time=False)
    else:
        # the watchdog widened to FREE_CMD_TIMEOUT: a starved probe's late cmd_vel must not read as
        # silence (the default 0.1 s watchdog is tested in lockstep, where nothing is late)
        stack = launched("robot", rate=FREE_RATE, extra_args=["--no-lockstep"],
                         sets=[f"base.limits.cmd_timeout={FREE_CMD_TIMEOUT}"])
    stack.cmd_timeout = CMD_TIMEOUT if lockstep else FREE_CMD_TIMEOUT
    stack.stop_slack = 0.0 if lockstep else FREE_STOP_SLACK
    stack.probe.subscribe("odom", Odometry, SENSOR_QOS)
    stack.probe.subscribe("sim/ground_truth", Odometry, SENSOR_QOS)
    stack.cmd = CmdVel(stack.probe, PARTICIPANT if lockstep else None)
    if lockstep:
        part = stack.cmd.participant
        stack.now = lambda: stamp_s(part.last_tick) if part.last_tick is not None else 0.0
    else:
        stack.now = lambda: sim_now(stack.probe)
    stack.probe.wait_for_messages("odom", 1, WAIT)
    first = stack.probe.wait_for_messages("sim/ground_truth", 1, WAIT)[0]
    # the probe's own view of sim time must be running too: stack.now() below
    stack.probe.wait_for(lambda: stack.now() >= stamp_s(first.header.stamp), WAIT, "sim time at the probe")
    return stack


def test_cmd_vel_moves_odom_and_ground_truth_and_silence_stops(robot):
    probe = robot.probe
    cmd = robot.cmd
    probe.wait_for(lambda: cmd.pub.get_subscription_count() > 0, WAIT, "base subscribed to cmd_vel")
    gt, od = "sim/ground_truth", "odom"

    # translation (vx, vy) within the base's limits; measure once the acceleration ramp is over
    cmd.twist = (0.30, 0.10, 0.0)
    t0 = robot.now()
    check_motion(probe, t0 + 1.0, t0 + 4.0, [0.30, 0.10, 0.0])

    # rotation in place
    cmd.twist = (0.0, 0.0, 0.5)
    t1 = robot.now()
    check_motion(probe, t1 + 1.5, t1 + 2.5, [0.0, 0.0, 0.5])

    # silence: the watchdog stops the robot within its timeout + 0.4 s (sim time): 0.5 s in lockstep;
    # free running, FREE_STOP_SLACK more for a late control timer
    cmd.twist = None
    ts = robot.now()
    stop = robot.cmd_timeout + 0.4 + robot.stop_slack
    s0_gt, s0_od = wait_sim_time(probe, gt, ts + stop, "gt"), wait_sim_time(probe, od, ts + stop, "odom")
    s1_gt, s1_od = wait_sim_time(probe, gt, ts + stop + 1.0, "gt"), wait_sim_time(probe, od, ts + stop + 1.0, "odom")
    tw = s0_gt.twist.twist        # that long after the last command: (nearly) stopped already
    assert math.hypot(tw.linear.x, tw.linear.y) < 0.01 and abs(tw.angular.z) < 0.05, tw
    for s0, s1 in ((s0_gt, s1_gt), (s0_od, s1_od)):     # and then it stays put
        d = pose_of(s1) - pose_of(s0)
        assert math.hypot(d[0], d[1]) < 0.003 and abs(wrap(d[2])) < 0.005, d   # moving: 0.5 rad/s
    tw = s1_gt.twist.twist
    assert math.hypot(tw.linear.x, tw.linear.y) < 0.005 and abs(tw.angular.z) < 0.005, tw
    assert robot.stop() == 0


def test_killed_base_is_reported_and_restarted(robot):
    old = robot.node_pid("base")
    robot.kill_node("base", signal.SIGKILL)
    robot.wait_for(lambda: robot.node("base").get("exits"), WAIT, "the launcher to report the base's exit")
    ex = robot.node("base")["exits"][0]
    assert ex["pid"] == old and ex["exit_code"] == -9 and ex["signal"] == "SIGKILL"
    assert ex["during"] == "run" and ex["failed"]
    # run.yaml is written before the line is printed: wait for the line (the console is read by a thread)
    robot.wait_line(f"base (pid {old}) FAILED: killed by signal 9 (SIGKILL), exit code -9", WAIT)
    # restart: on-failure in the robot profile -> a new base process that publishes odom again
    robot.wait_for(lambda: robot.node("base").get("starts") == 2, WAIT, "the base restarted")
    new = robot.node_pid("base")
    assert new != old and not process_alive(old)
    probe = robot.probe
    probe.wait_for(lambda: len(probe.node.get_publishers_info_by_topic("odom")) > 0, WAIT, "odom publisher")
    n = len(probe.messages["odom"])
    n_gt = len(probe.messages["sim/ground_truth"])
    try:
        probe.wait_for_messages("odom", n + 5, WAIT)
    except TimeoutError as e:
        # once in about a thousand loaded runs (free running) the new base's odom never came: say
        # whether the sim was still running and whether the new base's wheels/state reader and
        # odom writer were in the graph, so the next failure tells which side was silent
        subs = probe.node.get_subscriptions_info_by_topic("wheels/state")
        pubs = probe.node.get_publishers_info_by_topic("odom")
        raise AssertionError(
            f"{e}; after the restart the probe got {len(probe.messages['sim/ground_truth']) - n_gt} "
            f"ground-truth messages; wheels/state readers in the graph: {[x.node_name for x in subs]}; "
            f"odom writers: {[x.node_name for x in pubs]}; run directory {robot.run_dir}") from e
    assert robot.stop() == 1                 # a node failed during the run
    final = robot.run_yaml()
    assert final["failed"] == ["base"]
    assert final["nodes"]["sim"]["exits"][-1]["stopped_by"] == "SIGINT"


@pytest.mark.parametrize("profile", ["robot", "sim"])
def test_shutdown_stops_every_node_cleanly_and_leaves_nothing(launched, profile):
    from mobi_launch.profile import find_profile, load_profile
    stack = launched(profile, rate=RATE)
    summary = stack.run_yaml()
    pids = {n: rec["pid"] for n, rec in summary["nodes"].items()}
    assert list(pids) == load_profile(find_profile(profile)).names()
    assert all(process_alive(p) for p in pids.values())
    assert stack.stop() == 0
    final = stack.run_yaml()
    assert final["state"] == "stopped" and final["failed"] == []
    for name, rec in final["nodes"].items():
        assert rec["exits"][-1]["stopped_by"] == "SIGINT", (name, rec["exits"])
        assert rec["exits"][-1]["exit_code"] == 0, (name, rec["exits"])
        assert not process_alive(pids[name])
    assert stack.leftovers() == []
    log = (stack.run_dir / "launcher.log").read_text().splitlines()
    started = [ln.split()[2] for ln in log if " started " in ln and "(pid" in ln and "all " not in ln]
    stopped = [ln.split()[1] for ln in log if ") stopped" in ln]
    # the lockstep simulator first (it waits for the others), then the rest in reverse start order
    assert started == list(pids) and stopped == ["sim"] + [n for n in reversed(pids) if n != "sim"]


def test_world_and_set_reach_the_simulator(launched, tmp_path):
    """--world FILE becomes the sim's `world` (its robot_start is where the truth starts) and
    --set sim.start_pose=... overrides it again (later wins)."""
    import yaml
    from mobi_common.node_util import SENSOR_QOS
    from mobi_sim.world import default_world_path
    from nav_msgs.msg import Odometry
    world = yaml.safe_load(open(default_world_path()))
    world["robot_start"] = [2.5, 0.25, 0.3]
    path = tmp_path / "moved_start.yaml"
    path.write_text(yaml.safe_dump(world, sort_keys=False))
    for sets, expect in (((), [2.5, 0.25, 0.3]), (("sim.start_pose=[3, 0.5, -0.2]",), [3.0, 0.5, -0.2])):
        stack = launched("robot", world=path, rate=RATE, sets=sets)
        assert f"world:={path.resolve()}" in stack.node("sim")["command"]
        stack.probe.subscribe("sim/ground_truth", Odometry, SENSOR_QOS)
        first = stack.probe.wait_for_messages("sim/ground_truth", 1, WAIT)[0]
        np.testing.assert_allclose(pose_of(first), expect, atol=1e-6)
        assert stack.stop() == 0

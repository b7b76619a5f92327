"""Helpers for the link-cut test of two-host runs (docs/two_hosts.md), one process per side.

``python -m mobi_launch.two_hosts_drive drive``: the offboard side in miniature, in the offboard
namespace. A lockstep participant ``offboard`` that publishes ``base/heartbeat`` every 0.1 s of sim
time stamped with the tick (as the planner does); on a line ``go DIST SPEED`` on stdin it sends a
``base/follow_path`` goal straight ahead DIST m from the current odometry pose. Prints one JSON
object per line: ``ready``, ``accepted``, ``driving`` (odometry moved 0.8 m on the goal),
``result`` (outcome, message), ``tick`` (sim time, once per sim second).

``python -m mobi_launch.two_hosts_drive watch``: in the robot namespace, the test's eyes on the
truth (``sim/ground_truth``, read by the test only) and on ``base/estop``. Prints ``ready``,
``moving`` / ``rest`` transitions of the true pose (sim time, pose), ``estop`` changes (reason,
text). The two talk to the test through their pipes, never over DDS to each other.
"""
from __future__ import annotations

import json
import math
import sys
import threading


def _say(**kw) -> None:
    print(json.dumps(kw), flush=True)


def _s(stamp) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


def drive(key_file: str = "") -> int:
    import rclpy
    from geometry_msgs.msg import Pose2D
    from nav_msgs.msg import Odometry
    from rclpy.action import ActionClient
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Header

    from mobi_common.node_util import RELIABLE_QOS, SENSOR_QOS
    from mobi_common.participant import LockstepParticipant
    from mobi_common import authority
    from mobi_interfaces.action import FollowPath

    signer = authority.Signer(authority.load_key(key_file), "cut_driver") if key_file else None
    rclpy.init()
    node = rclpy.create_node("cut_driver", parameter_overrides=[
        rclpy.parameter.Parameter("use_sim_time", rclpy.parameter.Parameter.Type.BOOL, True)])
    hb = node.create_publisher(Header, "base/heartbeat", RELIABLE_QOS)
    state = {"odom": None, "goal_start": None, "driving": False, "last_tick_s": -1}

    def on_tick(stamp):
        ms = stamp.sec * 1000 + stamp.nanosec // 1_000_000
        if ms % 100 == 0:
            hb.publish(Header(stamp=stamp))
        if stamp.sec != state["last_tick_s"]:
            state["last_tick_s"] = stamp.sec
            _say(ev="tick", t=_s(stamp))

    LockstepParticipant(node, "offboard", on_tick=on_tick)

    def on_odom(m):
        p = m.pose.pose.position
        state["odom"] = (p.x, p.y, 2.0 * math.atan2(m.pose.pose.orientation.z, m.pose.pose.orientation.w))
        g = state["goal_start"]
        if g is not None and not state["driving"] and math.hypot(p.x - g[0], p.y - g[1]) >= 0.8:
            state["driving"] = True
            _say(ev="driving", t=_s(m.header.stamp), odom=state["odom"])
    node.create_subscription(Odometry, "odom", on_odom, SENSOR_QOS)
    client = ActionClient(node, FollowPath, "base/follow_path")
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    lines: list = []
    lock = threading.Lock()
    gc = node.create_guard_condition(lambda: None)

    def read_stdin():
        for ln in sys.stdin:
            with lock:
                lines.append(ln.strip())
            gc.trigger()
        with lock:
            lines.append("quit")
        gc.trigger()
    threading.Thread(target=read_stdin, daemon=True).start()
    ready = False

    def on_result(fut):
        r = fut.result().result
        _say(ev="result", outcome=int(r.outcome), message=r.message)

    def on_response(fut):
        gh = fut.result()
        _say(ev="accepted" if gh.accepted else "refused")
        if gh.accepted:
            gh.get_result_async().add_done_callback(on_result)

    while rclpy.ok():
        ex.spin_once(timeout_sec=0.05)
        if not ready and client.server_is_ready() and state["odom"] is not None:
            ready = True
            _say(ev="ready")
        with lock:
            todo, lines[:] = list(lines), []
        for cmd in todo:
            parts = cmd.split()
            if not parts:
                continue
            if parts[0] == "quit":
                node.destroy_node()
                rclpy.try_shutdown()
                return 0
            if parts[0] == "go" and state["odom"] is not None:
                dist, speed = float(parts[1]), float(parts[2])
                x, y, th = state["odom"]
                g = FollowPath.Goal(frame_id="odom", mode=FollowPath.Goal.MODE_SMOOTH_DRIVER, heading_mode=0,
                                    max_speed=speed, max_accel=0.5, max_lat_accel=0.5, max_lat_jerk=1.0,
                                    max_yaw_rate=0.8)
                g.points = [Pose2D(x=x, y=y, theta=th),
                            Pose2D(x=x + dist * math.cos(th), y=y + dist * math.sin(th), theta=th)]
                state["goal_start"], state["driving"] = (x, y), False
                g.start_time = node.get_clock().now().to_msg()     # its send time (fresh after a cut)
                if signer is not None:          # the base obeys the run's commanders only
                    authority.sign_goal(signer, g)
                client.send_goal_async(g).add_done_callback(on_response)
    return 0


def watch() -> int:
    import rclpy
    from nav_msgs.msg import Odometry

    from mobi_common.node_util import LATCHED_QOS, SENSOR_QOS
    from mobi_interfaces.msg import EStop

    rclpy.init()
    node = rclpy.create_node("cut_watch")
    st = {"moving": None, "ready": False, "estop": None}

    def on_truth(m):
        tw = m.twist.twist
        t = _s(m.header.stamp)
        moving = math.hypot(tw.linear.x, tw.linear.y) >= 0.002 or abs(tw.angular.z) >= 0.005
        if not st["ready"]:
            st["ready"] = True
            _say(ev="ready", t=t)
        if moving:
            st["still_since"] = None
        elif st.get("still_since") is None:
            st["still_since"] = t
        # at rest = still for 0.25 s of sim time (a stop, not a zero crossing); rest's t is when it stopped
        state = True if moving else (False if t - st["still_since"] >= 0.25 else st["moving"])
        if state is not None and state != st["moving"]:
            st["moving"] = state
            p = m.pose.pose.position
            _say(ev="moving" if state else "rest", t=t if state else st["still_since"], x=p.x, y=p.y)

    def on_estop(m):
        key = (bool(m.active), int(m.reason))
        if key != st["estop"]:
            st["estop"] = key
            _say(ev="estop", active=bool(m.active), reason=int(m.reason),
                 watchdog=int(m.reason) == int(EStop.REASON_WATCHDOG), text=m.reason_text, t=_s(m.header.stamp))
    node.create_subscription(Odometry, "sim/ground_truth", on_truth, SENSOR_QOS)
    node.create_subscription(EStop, "base/estop", on_estop, LATCHED_QOS)
    threading.Thread(target=lambda: (sys.stdin.read(), rclpy.try_shutdown()), daemon=True).start()
    try:
        while rclpy.ok():
            rclpy.spin_once(node, timeout_sec=0.1)
    except Exception:                              # shut down under the spin: normal at the end
        pass
    return 0


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["drive"]:
        return drive(argv[2] if argv[1:2] == ["--key-file"] and len(argv) > 2 else "")
    if argv[:1] == ["watch"]:
        return watch()
    print("usage: python -m mobi_launch.two_hosts_drive drive [--key-file FILE] | watch", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())

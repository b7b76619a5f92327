"""Bumper-to-zero-command latency of the e-stop between the real processes, against a raw rclpy ping.

Starts the ``robot`` profile (sim + base) through the real launcher at real time (``--rate 1``,
free running: ``--no-lockstep``, so the figures are the wall-clock ones of a real-time robot),
on a private ROS domain, with the robot 7 cm in front of the west end wall of the default hallway.
An observer node in this process drives the robot into the wall on cmd_vel (0.15 m/s), waits for
the e-stop, resets it, backs off, and repeats. For every crash it takes the wall-clock arrival
(``time.perf_counter`` in the observer's callbacks) of the first ``bumpers`` message with a press
(published by the sim process) and of the first zero ``wheels/command`` after the last non-zero one
(published by the base process from its bumper callback): latency = difference. Both messages reach
the observer over the same kind of DDS hop, so their own delivery delays largely cancel.

Floor, measured the same way in the same run: two plain rclpy processes, a *source* publishing
``std_msgs/Header`` pings and a *relay* republishing each one from its subscription callback; the
observer times ping -> pong arrivals. The ratio e-stop / ping is what the base's callback (message
conversion, the latch, the zero command, ending the goal) adds over one bare rclpy hop.

Usage: ``python bench/estop_latency.py [--crashes 20] [--pings 200] [--profile robot]``.
"""
from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RELAY = r'''
import sys
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from std_msgs.msg import Header
from mobi_common.node_util import RELIABLE_QOS
rclpy.init()
role = sys.argv[1]
n = Node("bench_" + role)
if role == "relay":
    pub = n.create_publisher(Header, "bench/pong", RELIABLE_QOS)
    n.create_subscription(Header, "bench/ping", pub.publish, RELIABLE_QOS)
else:
    pub = n.create_publisher(Header, "bench/ping", RELIABLE_QOS)
    count = [0]
    def tick():
        count[0] += 1
        pub.publish(Header(frame_id=str(count[0])))
    n.create_timer(float(sys.argv[2]), tick)
try:
    rclpy.spin(n)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
except Exception:  # a publish racing the SIGTERM shutdown fails with "context is invalid"
    if rclpy.ok():
        raise
finally:
    n.destroy_node()
    rclpy.try_shutdown()
'''


def stats(x):
    x = np.asarray(x, float)
    return float(np.median(x)), float(np.percentile(x, 99))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--crashes", type=int, default=20)
    ap.add_argument("--pings", type=int, default=200)
    ap.add_argument("--profile", default="robot")
    ap.add_argument("--domain", type=int, default=None)
    args = ap.parse_args(argv)

    from mobi_common.testing import isolated_ros_env, pick_domain_id
    domain = args.domain if args.domain is not None else 1 + (pick_domain_id() + 37) % 100
    os.environ.update(isolated_ros_env(domain))
    from geometry_msgs.msg import TwistStamped
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Header
    from std_srvs.srv import Trigger

    from mobi_common.node_util import LATCHED_QOS, RELIABLE_QOS
    from mobi_common.testing import Probe
    from mobi_interfaces.msg import BumperState, EStop
    from mobi_launch.harness import LaunchedRun

    tmp = Path(tempfile.mkdtemp(prefix="estop_latency_"))
    run = LaunchedRun(args.profile, tmp / "run", ["--domain", str(domain), "--rate", "1.0", "--no-lockstep",
                                                  "--set", "sim.devices=[bumpers]",
                                                  "--set", f"sim.start_pose=[0.40, 0.0, {math.pi}]"]).start()
    relays = []
    probe = None
    try:
        run.wait_started(60.0)
        probe = Probe("bench_observer", use_sim_time=True, domain_id=domain)
        n = probe.node
        ev = {"bump": [], "cmd": [], "ping": {}, "pong": {}}

        def on_bump(m):
            ev["bump"].append((time.perf_counter(), any(m.pressed)))

        def on_cmd(m):
            ev["cmd"].append((time.perf_counter(), any(v != 0.0 for v in m.velocity)))

        n.create_subscription(BumperState, "bumpers", on_bump, RELIABLE_QOS)
        n.create_subscription(JointState, "wheels/command", on_cmd, RELIABLE_QOS)
        n.create_subscription(Header, "bench/ping", lambda m: ev["ping"].setdefault(m.frame_id, time.perf_counter()),
                              RELIABLE_QOS)
        n.create_subscription(Header, "bench/pong", lambda m: ev["pong"].setdefault(m.frame_id, time.perf_counter()),
                              RELIABLE_QOS)
        probe.subscribe("base/estop", EStop, LATCHED_QOS)
        cmd_pub = n.create_publisher(TwistStamped, "cmd_vel", RELIABLE_QOS)
        hb_pub = n.create_publisher(Header, "base/heartbeat", RELIABLE_QOS)
        reset = n.create_client(Trigger, "base/reset_estop")
        state = {"vx": None}

        def tick():
            hb_pub.publish(Header(stamp=n.get_clock().now().to_msg()))
            if state["vx"] is not None:
                m = TwistStamped()
                m.header.stamp = n.get_clock().now().to_msg()
                m.twist.linear.x = float(state["vx"])
                cmd_pub.publish(m)
        n.create_timer(0.04, tick)
        probe.wait_for(lambda: reset.service_is_ready() and probe.messages["base/estop"]
                       and ev["cmd"] and ev["bump"], 60.0, "sim and base up")

        def sim_now():
            return n.get_clock().now().nanoseconds * 1e-9

        def wait_sim(dt):
            t0 = sim_now()
            probe.wait_for(lambda: sim_now() >= t0 + dt, 30.0, f"{dt} s of sim time")

        lat = []
        for i in range(args.crashes):
            nb, nc, ne = len(ev["bump"]), len(ev["cmd"]), len(probe.messages["base/estop"])
            state["vx"] = 0.15
            probe.wait_for(lambda: any(m.active for m in probe.messages["base/estop"][ne:]), 30.0, f"e-stop {i}")
            state["vx"] = None
            k = len(ev["cmd"])
            probe.wait_for(lambda: len(ev["cmd"]) > k + 5, 10.0, "commands after the stop")
            t_b = next(t for t, p in ev["bump"][nb:] if p)
            cmds = ev["cmd"][nc:]
            moving = [j for j, (t, mv) in enumerate(cmds) if mv]
            if not moving:
                e = probe.last("base/estop")
                raise RuntimeError(f"crash {i}: the base never drove (e-stop {e.active} {e.reason_text!r})")
            last_moving = max(moving)
            t_z = cmds[last_moving + 1][0]
            lat.append(t_z - t_b)
            r = probe.wait_for_future(reset.call_async(Trigger.Request()), 10.0, "reset")
            assert r.success, r.message
            probe.wait_for(lambda: not probe.last("base/estop").active, 10.0, "e-stop cleared")
            state["vx"] = -0.15
            wait_sim(0.8)
            state["vx"] = None
            wait_sim(0.4)

        # the floor: source -> relay -> observer, in two plain rclpy processes
        env = dict(os.environ)
        relays.append(subprocess.Popen([sys.executable, "-c", RELAY, "relay"], env=env))
        probe.wait_for(lambda: n.count_subscribers("bench/ping") >= 2 or n.count_publishers("bench/pong") >= 1,
                       30.0, "relay up")
        relays.append(subprocess.Popen([sys.executable, "-c", RELAY, "source", "0.02"], env=env))
        probe.wait_for(lambda: len(ev["pong"]) >= args.pings + 10, 60.0, "pings")
        ping = [ev["pong"][k] - ev["ping"][k] for k in list(ev["pong"])[10:args.pings + 10] if k in ev["ping"]]

        (em, ep), (pm, pp) = stats(lat), stats(ping)
        print(f"e-stop, bumper (sim) -> zero wheels/command (base): median {em * 1e3:.2f} ms, "
              f"p99 {ep * 1e3:.2f} ms  (n = {len(lat)}, wall clock, observed)")
        print(f"rclpy ping floor, source -> relay callback -> observer: median {pm * 1e3:.2f} ms, "
              f"p99 {pp * 1e3:.2f} ms  (n = {len(ping)})")
        print(f"ratio e-stop / ping: median {em / pm:.2f}, p99 {ep / pp:.2f}")
        print(f"one control period at 100 Hz = 10 ms of sim time = 10 ms wall at rate 1: "
              f"median latency {em / 0.01:.2f} periods")
        return 0
    finally:
        for p in relays:
            p.terminate()
            try:
                p.wait(5.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5.0)
        if probe is not None:
            probe.close()
        run.stop(40.0)
        run.close()


if __name__ == "__main__":
    sys.exit(main())

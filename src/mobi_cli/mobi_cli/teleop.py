"""``mobi teleop``: drive the omni base from the keyboard (keys and rules: mobi_cli.teleop_keys).

The ROS side: geometry_msgs/TwistStamped on ``cmd_vel`` (frame ``base_link``), the path the
planner's commands take to the base, at ``--rate`` Hz of ROS time (sim time on a simulator: the
base's cmd_vel watchdog counts sim time); link heartbeats on ``base/heartbeat`` (the base's link
watchdog would otherwise e-stop the robot 1 s after the last key); ``base/estop`` (latched) shown
on screen; ``base/reset_estop`` (std_srvs/Trigger) called on ``R`` + ``y``.

The terminal side is thin: a thread reads single bytes from stdin (cbreak mode on a tty, restored
on exit whatever happens) and wakes the executor through a guard condition. ``--no-tty`` reads
keys from a pipe (tests; each byte a key) and prints the status line on every change instead of
redrawing it. If the tool dies, nothing is sent any more and the base's cmd_vel timeout stops the
robot (docs/base.md); on a clean exit it sends zero commands first.
"""
from __future__ import annotations

import argparse
import os
import queue
import sys
import threading
import time

from . import ros
from .teleop_keys import HELP, Teleop, TeleopSettings, with_start_speeds

PROG = "mobi teleop"
REASONS = {0: "none", 1: "bumper", 2: "link watchdog", 3: "manual", 4: "hard contact"}


def _parser() -> argparse.ArgumentParser:
    d = TeleopSettings()
    p = argparse.ArgumentParser(prog=PROG, description="Drive the omni base from the keyboard.",
                                epilog=HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--topic", default="cmd_vel", help="command topic (geometry_msgs/TwistStamped; default cmd_vel)")
    p.add_argument("--key-file", default=os.environ.get("MOBI_COMMAND_KEY_FILE", ""), metavar="FILE",
                   help="the run's command key (<run-dir>/command.key; default $MOBI_COMMAND_KEY_FILE): sign "
                        "the commands and send them on <topic>/authorized, as a base with command authority "
                        "requires (docs/authority.md)")
    p.add_argument("--frame-id", default="base_link", help="frame of the commands (default base_link)")
    p.add_argument("--rate", type=ros.positive_float, default=20.0, metavar="HZ",
                   help="command rate in ROS time (default 20; the base's cmd_timeout is 0.1 s)")
    p.add_argument("--speed", type=ros.positive_float, metavar="M/S", help="starting linear speed (nearest step)")
    p.add_argument("--turn", type=ros.positive_float, metavar="RAD/S", help="starting yaw rate (nearest step)")
    p.add_argument("--key-timeout", type=float, default=d.key_timeout, metavar="S",
                   help=f"a motion ends this long after its key's last repeat (default {d.key_timeout} s)")
    p.add_argument("--estop-topic", default="base/estop")
    p.add_argument("--reset-service", default="base/reset_estop")
    p.add_argument("--heartbeat", metavar="TOPIC", default=ros.HEARTBEAT_TOPIC,
                   help=f"link heartbeat topic (default {ros.HEARTBEAT_TOPIC}; '' for none)")
    p.add_argument("--no-tty", action="store_true",
                   help="read keys from stdin as a pipe and print each status change on its own line")
    ros.add_common(p)
    return p


class Keyboard:
    """stdin as single keys: cbreak mode on a tty (restored by ``restore()``), a reader thread."""

    def __init__(self, on_key, tty: bool):
        self.fd = sys.stdin.fileno()
        self.tty = tty
        self._saved = None
        self.on_key = on_key
        if tty:
            import termios
            import tty as tty_mod
            self._saved = termios.tcgetattr(self.fd)
            tty_mod.setcbreak(self.fd)          # keys at once, no echo; Ctrl-C still SIGINT
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        while True:
            try:
                data = os.read(self.fd, 64)
            except OSError:
                data = b""
            if not data:
                self.on_key(None)              # end of input
                return
            for ch in data.decode("utf-8", "replace"):
                self.on_key(ch)

    def restore(self) -> None:
        if self._saved is not None:
            import termios
            termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)
            self._saved = None


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        settings = with_start_speeds(TeleopSettings(key_timeout=args.key_timeout), args.speed, args.turn)
    except ValueError as e:
        return ros.fail(PROG, str(e), 2)
    tty = sys.stdin.isatty() and not args.no_tty
    cli = ros.Cli(args, "teleop")
    try:
        return _drive(cli, args, settings, tty)
    except KeyboardInterrupt:
        return 0
    finally:
        cli.close()


def _drive(cli: ros.Cli, args, settings: TeleopSettings, tty: bool) -> int:
    from geometry_msgs.msg import TwistStamped
    from rclpy.clock import Clock, ClockType
    from std_srvs.srv import Trigger

    from mobi_common.node_util import LATCHED_QOS, RELIABLE_QOS
    from mobi_interfaces.msg import EStop

    node = cli.node
    cli.discover(until=lambda: node.get_subscriptions_info_by_topic(ros.fq(args.topic)))
    cli.setup_clock()
    logic = Teleop(settings)
    out = sys.stdout
    keys: queue.SimpleQueue = queue.SimpleQueue()
    state = {"quit": False, "shown": None}
    wall = time.monotonic

    def show(force: bool = False) -> None:
        text = logic.status() + f" | {cli.time_base()}"
        if text == state["shown"] and not force:
            return
        state["shown"] = text
        if tty:
            out.write("\r\x1b[K" + text)
        else:
            out.write(text + "\n")
        out.flush()

    signer = None
    if args.key_file:
        from mobi_common import authority
        from mobi_interfaces.msg import AuthorizedTwist
        try:
            signer = authority.Signer(authority.load_key(args.key_file), "teleop")
        except authority.CommandKeyError as e:
            sys.stderr.write(f"mobi teleop: --key-file: {e}\n")
            return 2
        pub = node.create_publisher(AuthorizedTwist, ros.fq(args.topic) + "/authorized", RELIABLE_QOS)
    else:
        pub = node.create_publisher(TwistStamped, ros.fq(args.topic), RELIABLE_QOS)
    reset = node.create_client(Trigger, ros.fq(args.reset_service))

    def on_estop(msg: EStop) -> None:
        reason = msg.reason_text or REASONS.get(msg.reason, str(msg.reason))
        logic.set_estop(msg.active, reason, latched=msg.reason != EStop.REASON_WATCHDOG)
        show()

    node.create_subscription(EStop, ros.fq(args.estop_topic), on_estop, LATCHED_QOS)
    ros.start_heartbeat(cli, args.heartbeat or None)

    def publish(cmd) -> None:
        m = TwistStamped()
        m.header.stamp = node.get_clock().now().to_msg()
        m.header.frame_id = args.frame_id
        m.twist.linear.x, m.twist.linear.y, m.twist.angular.z = cmd
        pub.publish(m if signer is None else authority.authorized_twist(signer, m))

    def tick() -> None:
        cmd = logic.command(wall())
        if cmd is not None:
            publish(cmd)
        show()

    def on_reset_done(future) -> None:
        try:
            r = future.result()
            logic.reset_answer(r.success, r.message)
        except Exception as e:  # noqa: BLE001 - shown to the operator
            logic.reset_answer(False, str(e))
        show()

    def handle_keys() -> None:
        while True:
            try:
                ch = keys.get_nowait()
            except queue.Empty:
                break
            if ch is None:                      # stdin closed
                state["quit"] = True
                continue
            for action in logic.key(ch, wall()):
                if action == "quit":
                    state["quit"] = True
                elif action == "reset_estop":
                    if reset.service_is_ready():
                        reset.call_async(Trigger.Request()).add_done_callback(on_reset_done)
                    else:
                        logic.reset_answer(False, f"{ros.fq(args.reset_service)} not available")
            cmd = logic.command(wall())     # a new motion goes out at once, not at the next tick
            if cmd is not None and ch is not None:
                publish(cmd)
        show()

    gc = node.create_guard_condition(handle_keys)

    def on_key(ch) -> None:
        keys.put(ch)
        gc.trigger()

    node.create_timer(1.0 / args.rate, tick)
    # the status also changes on wall time (key timeout) when ROS time stands still
    node.create_timer(0.1, show, clock=Clock(clock_type=ClockType.STEADY_TIME))
    out.write(HELP + "\n")
    if not node.get_subscriptions_info_by_topic(ros.fq(args.topic)):
        out.write(f"(no subscriber on {ros.fq(args.topic)} yet: is the base running?)\n")
    show(force=True)
    keyboard = Keyboard(on_key, tty)
    try:
        cli.spin_until(lambda: state["quit"], None)
    finally:
        keyboard.restore()
        if tty:
            out.write("\n")
        # a clean exit stops the robot at once rather than by the base's timeout
        cli.interrupted = False            # a Ctrl-C ended the loop: the stop below still runs
        if cli.ok():
            for _ in range(3):
                publish((0.0, 0.0, 0.0))
            end = wall() + 0.1
            cli.spin_until(lambda: wall() >= end, 0.2)
    return 0


if __name__ == "__main__":
    sys.exit(main())

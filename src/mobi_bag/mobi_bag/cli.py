"""``bag record | play | info | repair`` — the command line (``mobi bag ...`` calls :func:`main`).

Exit codes: 0 done; 1 the bag could not be read or written (message names file and problem) or is
damaged (info); 2 bad arguments/parameters. No tracebacks for bad bags or bad input.
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time

from .storage import BagError, open_bag

_ROS_ARGS: list[str] = []
DESCRIPTION = "Record, play and inspect rosbag2 MCAP bags (no ros2cli needed)."


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mobi bag", description=DESCRIPTION)
    sub = p.add_subparsers(dest="cmd", required=True)

    r = sub.add_parser("record", help="record topics into a bag directory")
    r.add_argument("topics", nargs="*", help="topics to record (all when none and no --regex)")
    r.add_argument("-o", "--output", default="", help="bag directory to create")
    r.add_argument("-a", "--all", action="store_true", help="record all topics")
    r.add_argument("-e", "--regex", default="", help="also record topics matching this regex")
    r.add_argument("-x", "--exclude", default="", help="do not record topics matching this regex")
    r.add_argument("--include-hidden-topics", action="store_true", help="include hidden topics")
    r.add_argument("--compression", choices=["none", "zstd"], default="none",
                   help="MCAP chunk compression")
    r.add_argument("-b", "--max-bag-size", type=int, default=0, help="split at this file size [bytes]")
    r.add_argument("-d", "--max-bag-duration", type=float, default=0.0, help="split at this file span [s]")
    r.add_argument("--use-sim-time", action="store_true",
                   help="stamp messages with /clock time (default: receive time)")
    r.add_argument("--chunk-size", type=int, default=1 << 20, help="chunk size [bytes]")
    r.add_argument("--chunk-interval", type=float, default=0.5,
                   help="write the pending chunk at least this often [s]")
    r.add_argument("--discovery-period", type=float, default=0.2, help="graph polling period [s]")
    r.add_argument("--queue-depth", type=int, default=0, help="subscription depth; 0 = keep all")
    r.add_argument("--node-name", default="bag_recorder")

    pl = sub.add_parser("play", help="republish a bag")
    pl.add_argument("bag")
    pl.add_argument("-r", "--rate", type=float, default=1.0, help="speed factor")
    pl.add_argument("-l", "--loop", action="store_true")
    pl.add_argument("--start-offset", type=float, default=0.0, help="skip this much of the start [s]")
    pl.add_argument("--duration", type=float, default=0.0, help="play this much bag time [s]")
    pl.add_argument("--topics", nargs="+", default=[], help="play only these topics")
    pl.add_argument("--remap", "-m", nargs="+", default=[], metavar="FROM:=TO", help="rename topics")
    pl.add_argument("--clock", type=float, nargs="?", const=100.0, default=0.0, metavar="HZ",
                    help="publish /clock from bag time (default 100 Hz when given)")
    pl.add_argument("-p", "--start-paused", action="store_true",
                    help="start paused (step: bag/step service or 's'; resume: bag/resume or space)")
    pl.add_argument("--queue-depth", type=int, default=1000)
    pl.add_argument("--wait-for-matched", type=float, default=2.0,
                    help="wait up to this long for subscribers to match before playing [s]")
    pl.add_argument("--delay", type=float, default=0.0,
                    help="wait this long before playing (discovery of subscribers) [s]")
    pl.add_argument("--no-keyboard", action="store_true", help="ignore the terminal's keys")
    pl.add_argument("--node-name", default="bag_player")
    pl.add_argument("--replay-offboard", action="store_true",
                    help="instead: replay the run's robot side into fresh stereo and worldmodel nodes in "
                         "lockstep and compare the rebuilt map with the recorded one (docs/replay.md)")
    pl.add_argument("--out", default="", help="--replay-offboard: directory of the fresh nodes' logs and replay.json")

    rp = sub.add_parser("repair", help="copy the readable part of a damaged bag into a complete one")
    rp.add_argument("bag")
    rp.add_argument("-o", "--output", default="", help="new bag directory (default: BAG_repaired)")
    rp.add_argument("--compression", choices=["none", "zstd"], default="none")

    i = sub.add_parser("info", help="describe a bag")
    i.add_argument("bag")
    i.add_argument("--json", action="store_true", help="machine-readable output")
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args: list[str] = []
    if "--ros-args" in argv:  # passed to rclpy untouched (e.g. --ros-args -r __ns:=/robot)
        k = argv.index("--ros-args")
        argv, ros_args = argv[:k], argv[k:]
    global _ROS_ARGS
    _ROS_ARGS = ros_args
    args = _parser().parse_args(argv)
    try:
        if args.cmd == "info":
            return _info(args)
        if args.cmd == "record":
            return _record(args)
        if args.cmd == "repair":
            return _repair(args)
        if args.cmd == "play" and args.replay_offboard:
            from . import replay_offboard
            return replay_offboard.main([args.bag] + (["--out", args.out] if args.out else []))
        return _play(args)
    except BagError as e:                 # nothing readable: the path and the problem (exit 2, as
        print(f"bag {args.cmd}: error: {e}", file=sys.stderr)      # the world, plan and report commands)
        return EXIT_UNREADABLE
    except BrokenPipeError:  # output piped into e.g. head
        sys.stderr.close()
        return 0


#: a bag (or path) with nothing readable; a damaged bag whose readable part was shown exits 1
EXIT_UNREADABLE = 2


def _info(args) -> int:
    from .info import bag_summary, format_info
    bag = open_bag(args.bag)
    print(json.dumps(bag_summary(bag), indent=1) if args.json else format_info(bag))
    return 1 if bag.damaged else 0


def _repair(args) -> int:
    from .storage import repair_bag
    src = args.bag.rstrip("/")
    dst = args.output or f"{src}_repaired"
    n = repair_bag(src, dst, compression=args.compression)
    print(f"wrote {n} messages to {dst}")
    return 0


def _build_node(cls, verb: str, name: str, values: dict):
    """Construct a recorder/player node; on a bag problem (exit 1) or bad settings (exit 2) print
    the reason and return (None, code)."""
    try:
        return cls(name, parameter_overrides=ros_parameters(values)), 0
    except BagError as e:
        print(f"bag {verb}: error: {e}", file=sys.stderr)
        return None, 1
    except ValueError as e:
        print(f"bag {verb}: error: {e}", file=sys.stderr)
        return None, 2


def _changed(values: dict, cls) -> dict:
    """Only the values that differ from the settings' defaults, so a ``--ros-args --params-file``
    (e.g. config/bag_recorder.yaml) still sets the others."""
    import dataclasses
    defaults = {f.name: f.default for f in dataclasses.fields(cls)}
    out = {}
    for k, v in values.items():
        d = defaults.get(k, None)
        same = (tuple(v) == tuple(d)) if isinstance(v, (list, tuple)) and isinstance(d, (list, tuple)) else v == d
        if k not in defaults or not same:
            out[k] = v
    return out


def ros_parameters(values: dict) -> list:
    """ROS parameters from a dict (lists as string arrays; empty lists left out)."""
    from rclpy.parameter import Parameter
    out = []
    for k, v in values.items():
        if isinstance(v, (list, tuple)):
            if not v:
                continue
            out.append(Parameter(k, Parameter.Type.STRING_ARRAY, [str(x) for x in v]))
        else:
            out.append(Parameter(k, value=v))
    return out


class _Stop:
    """SIGINT/SIGTERM set a flag instead of raising, so the main loop can finish the bag."""

    def __init__(self):
        self.event = threading.Event()
        self._old = {}
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handler)

    def _handler(self, signum, frame):
        self.event.set()

    def restore(self):
        for sig, h in self._old.items():
            signal.signal(sig, h)


def _init_ros():
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    rclpy.init(args=["bag", *_ROS_ARGS], signal_handler_options=SignalHandlerOptions.NO)
    return rclpy


def _record(args) -> int:
    values = {"output": args.output, "topics": list(args.topics), "all_topics": args.all,
              "regex": args.regex, "exclude": args.exclude,
              "include_hidden": args.include_hidden_topics, "compression": args.compression,
              "max_bag_size": args.max_bag_size, "max_bag_duration": float(args.max_bag_duration),
              "chunk_size": args.chunk_size, "chunk_interval": float(args.chunk_interval),
              "stamp": "sim" if args.use_sim_time else "receive",
              "discovery_period": float(args.discovery_period), "queue_depth": args.queue_depth,
              "use_sim_time": bool(args.use_sim_time)}
    from .recorder import RecorderSettings
    values = _changed(values, RecorderSettings)
    if not args.use_sim_time:
        values.pop("use_sim_time")
    stop = _Stop()
    rclpy = _init_ros()
    from rclpy.executors import SingleThreadedExecutor
    from .recorder_node import RecorderNode
    node = None
    try:
        node, code = _build_node(RecorderNode, "record", args.node_name, values)
        if node is None:
            return code
        ex = SingleThreadedExecutor()
        ex.add_node(node)
        try:
            while not stop.event.is_set() and rclpy.ok():
                ex.spin_once(timeout_sec=0.1)
            # drain what the middleware already holds (until quiet, at most drain_limit: live
            # publishers never fall quiet), then finish the bag
            node.stop_discovery()
            drain = node.settings.drain_time
            quiet_since = time.monotonic()
            give_up = quiet_since + node.settings.drain_limit
            seen = node.last_message_time
            while time.monotonic() - quiet_since < drain and time.monotonic() < give_up and rclpy.ok():
                ex.spin_once(timeout_sec=0.02)
                if node.last_message_time != seen:
                    seen = node.last_message_time
                    quiet_since = time.monotonic()
            summary = node.close()
        except OSError as e:  # disk full, directory removed, ...
            print(f"bag record: error: {node.bag_path}: cannot write: {e}; the chunks written so far "
                  "are readable (bag info)", file=sys.stderr)
            node.closed = True
            return 1
        print(summary, flush=True)
        return 0
    finally:
        if node is not None:
            if not node.closed:
                try:
                    node.close()
                except OSError as e:
                    print(f"bag record: error: {node.bag_path}: cannot finish: {e}", file=sys.stderr)
            node.destroy_node()
        rclpy.try_shutdown()
        stop.restore()


def _keyboard(node, done: threading.Event) -> None:
    """Space: pause/resume, s: step, q: quit (stdin in cbreak mode, restored at the end)."""
    import select
    import termios
    import tty
    fd = sys.stdin.fileno()
    old = termios.tcgetattr(fd)
    try:
        tty.setcbreak(fd)
        while not done.is_set():
            r, _, _ = select.select([fd], [], [], 0.1)
            if not r:
                continue
            ch = sys.stdin.read(1)
            if ch == " ":
                node.toggle_pause()
            elif ch in ("s", "."):
                node.step()
            elif ch == "q":
                node.stop()
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, old)


def _play(args) -> int:
    values = {"bag": args.bag, "rate": float(args.rate), "loop": args.loop,
              "start_offset": float(args.start_offset), "duration": float(args.duration),
              "topics": list(args.topics), "remap": list(args.remap), "clock": float(args.clock),
              "start_paused": args.start_paused, "queue_depth": args.queue_depth,
              "wait_for_matched": float(args.wait_for_matched), "delay": float(args.delay),
              "keyboard": not args.no_keyboard}
    from .player import PlayerSettings
    values = _changed(values, PlayerSettings)
    stop = _Stop()
    rclpy = _init_ros()
    from rclpy.executors import SingleThreadedExecutor
    from .player_node import PlayerNode
    node = None
    done = threading.Event()
    spin = None
    try:
        node, code = _build_node(PlayerNode, "play", args.node_name, values)
        if node is None:
            return code
        for p in node.bag.problems:
            print(f"bag play: warning: {p}; playing the readable part", file=sys.stderr)
        ex = SingleThreadedExecutor()
        ex.add_node(node)
        spin = threading.Thread(target=lambda: _spin(ex, done), daemon=True)
        spin.start()
        watcher = threading.Thread(target=lambda: (stop.event.wait(), node.stop()), daemon=True)
        watcher.start()
        if node.settings.keyboard and sys.stdin.isatty():
            threading.Thread(target=_keyboard, args=(node, done), daemon=True).start()
        n = node.play()
        print(f"played {n} messages from {args.bag}", flush=True)
        return 0
    finally:
        done.set()
        stop.event.set()
        if spin is not None:
            spin.join()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        stop.restore()


def _spin(ex, done: threading.Event) -> None:
    while not done.is_set():
        try:
            ex.spin_once(timeout_sec=0.05)
        except Exception:  # noqa: BLE001 - context shut down while spinning
            if done.is_set():
                return
            raise


if __name__ == "__main__":
    sys.exit(main())

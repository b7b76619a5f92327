"""The rclpy side every verb shares: one short-lived node on a private context, discovery, sim time,
QoS arguments and their printing, hidden names.

ros2cli runs a daemon that keeps the graph; without it (``--no-daemon``) each command starts a
node and spins for ``--spin-time`` to discover the graph. That is what these tools do: a node
(``enable_rosout=False``, no parameter services, so it adds nothing to the graph but itself) spins
until discovery settles, bounded by ``--spin-time``.

Sim time: when the graph has ``/clock`` (rosgraph_msgs/msg/Clock) the node's ``use_sim_time`` is set
(``--clock auto``, the default); ``--clock wall`` keeps the system clock, ``--clock sim`` insists.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Any, Callable, Iterable

from mobi_launch.cli import domain_arg   # the launcher's --domain parser

#: ros2cli's default discovery time for a node started by the command itself
DEFAULT_SPIN_TIME = 3.0
#: discovery is settled once the graph has not changed for this long [s, wall] ...
SETTLE_TIME = 0.3
#: ... and at least this long has passed: a participant that missed our announcements answers on
#: its next periodic one, every 1 s in the project's Fast DDS profile (fastdds_fast_discovery.xml;
#: measured: a busy simulator's node appeared 0.5-1.2 s after the tool started)
MIN_DISCOVERY = 1.3
CLOCK_TOPIC = "/clock"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"


def positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not v > 0 or v == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return v


def add_common(p: argparse.ArgumentParser) -> None:
    """``--domain``, ``--spin-time``, ``--clock`` (every verb)."""
    p.add_argument("--domain", metavar="N", type=domain_arg,
                   help="ROS_DOMAIN_ID to look at, with the launcher's localhost-only discovery and "
                        "fast-discovery profile (as `mobi launch --domain N`); default: the environment's")
    p.add_argument("--spin-time", metavar="S", type=positive_float, default=DEFAULT_SPIN_TIME,
                   help=f"longest wait for discovery [s] (default {DEFAULT_SPIN_TIME}); it ends sooner "
                        f"once the graph has been still for {SETTLE_TIME} s")
    p.add_argument("--clock", choices=("auto", "sim", "wall"), default="auto",
                   help="time base: auto = sim time when the graph has /clock (default), sim, wall")


def add_qos(p: argparse.ArgumentParser, default_depth: int = 10) -> None:
    """ros2cli's QoS flags (``--qos-profile`` ... ``--qos-durability``)."""
    p.add_argument("--qos-profile", choices=("system_default", "sensor_data", "services_default",
                                             "parameters", "parameter_events", "action_status_default"),
                   help="a QoS preset; the flags below override its fields")
    p.add_argument("--qos-depth", metavar="N", type=int, help=f"queue depth (default {default_depth})")
    p.add_argument("--qos-history", choices=("system_default", "keep_last", "keep_all", "unknown"))
    p.add_argument("--qos-reliability", choices=("system_default", "reliable", "best_effort", "unknown"),
                   help="default: reliable if every publisher is, else best effort (as ros2cli)")
    p.add_argument("--qos-durability", choices=("system_default", "transient_local", "volatile", "unknown"),
                   help="default: transient local if every publisher is (a latched topic), else volatile")


def fq(name: str) -> str:
    """Fully qualified name in the root namespace: ``odom`` -> ``/odom`` (the tools' node is at /)."""
    return name if name.startswith("/") else "/" + name


def is_hidden(name: str) -> bool:
    """ros2cli's hidden names: a path component starting with ``_`` (``/x/_action/feedback``)."""
    return any(part.startswith("_") for part in name.split("/") if part)


class Cli:
    """A node on a private context for one command; see the module docstring.

    ``cli.node``, ``cli.executor``; ``spin_until(predicate, timeout)``; ``close()`` (also as a
    context manager). ``use_sim`` tells whether the node runs on /clock."""

    def __init__(self, args: argparse.Namespace, name: str = "mobi_cli"):
        if getattr(args, "domain", None) is not None:
            from mobi_common.testing import isolated_ros_env
            os.environ.update(isolated_ros_env(args.domain))
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        self._rclpy = rclpy
        self.context = Context()
        from rclpy.signals import SignalHandlerOptions
        # no rclpy signal handler: Ctrl-C is a KeyboardInterrupt with the context still up, so a
        # verb can clean up over ROS (cancel its goal, send a last zero command)
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        # a leading underscore hides the tool's own node, as ros2cli's daemon is hidden
        unique = f"_mobi_{name}_{os.getpid()}"
        self.node = Node(unique, context=self.context, enable_rosout=False,
                         start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.spin_time = float(getattr(args, "spin_time", DEFAULT_SPIN_TIME))
        self.clock_mode = getattr(args, "clock", "auto")
        self.use_sim = False
        self.started = time.monotonic()
        # Ctrl-C / SIGTERM: noted by a Python handler and raised as KeyboardInterrupt from
        # spin_until, between executor turns. Raised by Python's default handler it can land inside
        # rclpy's C++ take call, which turns it into a RuntimeError with a traceback.
        self.interrupted = False
        self._wake = self.node.create_guard_condition(lambda: None)
        import signal
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._on_signal)

    # --- spinning ---------------------------------------------------------------------------
    def _on_signal(self, signum, frame) -> None:
        self.interrupted = True
        try:
            self._wake.trigger()
        except Exception:  # noqa: BLE001 - the node is already gone
            pass

    def ok(self) -> bool:
        return self.context.ok()

    def spin_once(self, timeout: float) -> None:
        self.executor.spin_once(timeout_sec=max(0.0, timeout))

    def spin_until(self, predicate: Callable[[], Any], timeout: float | None) -> Any:
        """Spin until ``predicate()`` is truthy (checked after every executor turn) or ``timeout``
        [s, wall; None = forever]; returns the last value."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.ok():
            if self.interrupted:
                raise KeyboardInterrupt
            value = predicate()
            if value:
                return value
            left = 0.1 if deadline is None else deadline - time.monotonic()
            if left <= 0:
                return value
            self.spin_once(min(left, 0.1))
        return predicate()

    # --- discovery --------------------------------------------------------------------------
    def _graph_signature(self) -> tuple:
        n = self.node
        return (tuple(sorted(n.get_node_names_and_namespaces())),
                tuple(sorted((t, tuple(ts)) for t, ts in n.get_topic_names_and_types())),
                tuple(sorted((s, tuple(ts)) for s, ts in n.get_service_names_and_types())))

    def _endpoints_known(self, nodes) -> bool:
        """Every other node has at least one publisher known (every rclpy/rclcpp node publishes
        /parameter_events): its endpoints have been discovered, not only its participant."""
        own = (self.node.get_name(), self.node.get_namespace())
        for name, ns in nodes:
            if (name, ns) == own:
                continue
            try:
                if not self.node.get_publisher_names_and_types_by_node(name, ns):
                    return False
            except Exception:  # noqa: BLE001 - the node left meanwhile (NodeNameNonExistentError)
                return False
        return True

    def discover(self, until: Callable[[], Any] | None = None) -> None:
        """Spin until the graph holds another node, every node's endpoints are known, the graph
        has been still for SETTLE_TIME and MIN_DISCOVERY has passed (or ``until()`` is truthy),
        at most ``spin_time``."""
        start = time.monotonic()
        deadline = start + self.spin_time
        sig, since = self._graph_signature(), start
        own = (self.node.get_name(), self.node.get_namespace())
        while self.ok():
            if self.interrupted:
                raise KeyboardInterrupt
            now = time.monotonic()
            if until is not None and until():
                return
            others = [x for x in sig[0] if tuple(x) != own]
            if (until is None and others and now - since >= SETTLE_TIME and now - start >= MIN_DISCOVERY
                    and self._endpoints_known(others)):
                return
            if now >= deadline:
                return
            self.spin_once(min(0.05, deadline - now))
            new = self._graph_signature()
            if new != sig:
                sig, since = new, time.monotonic()

    def topic_types(self) -> dict[str, list[str]]:
        return {t: list(ts) for t, ts in self.node.get_topic_names_and_types()}

    def setup_clock(self) -> bool:
        """Use sim time when asked, or (auto) when the graph has /clock; wait (bounded by
        spin_time) for the first /clock. Returns ``use_sim``."""
        from rclpy.parameter import Parameter
        if self.clock_mode == "wall":
            return False
        def clock_known():
            return CLOCK_TYPE in self.topic_types().get(CLOCK_TOPIC, [])
        has_clock = clock_known()
        if not has_clock and self.clock_mode == "auto":      # discovery may have ended early
            left = MIN_DISCOVERY - (time.monotonic() - self.started)
            has_clock = bool(self.spin_until(clock_known, left)) if left > 0 else False
        if self.clock_mode == "auto" and not has_clock:
            return False
        self.node.set_parameters([Parameter("use_sim_time", Parameter.Type.BOOL, True)])
        self.use_sim = True
        self.spin_until(lambda: self.node.get_clock().now().nanoseconds > 0, max(self.spin_time, 2.0))
        return True

    def now_s(self) -> float:
        return self.node.get_clock().now().nanoseconds * 1e-9

    def time_base(self) -> str:
        return "sim time (/clock)" if self.use_sim else "wall time"

    # --- teardown ---------------------------------------------------------------------------
    def close(self) -> None:
        try:
            self.executor.remove_node(self.node)
            self.node.destroy_node()
        except Exception:  # noqa: BLE001 - the context may already be down (SIGINT)
            pass
        self._rclpy.try_shutdown(context=self.context)

    def __enter__(self) -> "Cli":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ------------------------------------------------------------------------------------------- QoS

def qos_from_args(args: argparse.Namespace, publishers: Iterable[Any] = (), default_depth: int = 10):
    """The QoS to subscribe with: ros2cli's choice adapted to the publishers' (reliable only if
    every publisher is reliable; transient local only if every one is), then the preset and the
    flags. ``publishers``: rclpy TopicEndpointInfo of the topic's publishers."""
    from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSPresetProfiles, QoSProfile,
                           ReliabilityPolicy)
    pubs = list(publishers)
    qos = QoSProfile(depth=default_depth)
    if args.qos_profile:
        qos = QoSPresetProfiles.get_from_short_key(args.qos_profile)
    else:
        if pubs and all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in pubs):
            qos.reliability = ReliabilityPolicy.RELIABLE
        elif pubs:
            qos.reliability = ReliabilityPolicy.BEST_EFFORT
        if pubs and all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in pubs):
            qos.durability = DurabilityPolicy.TRANSIENT_LOCAL
        else:
            qos.durability = DurabilityPolicy.VOLATILE
    if args.qos_depth is not None:
        qos.depth = int(args.qos_depth)
    if args.qos_history:
        qos.history = HistoryPolicy.get_from_short_key(args.qos_history)
    if args.qos_reliability:
        qos.reliability = ReliabilityPolicy.get_from_short_key(args.qos_reliability)
    if args.qos_durability:
        qos.durability = DurabilityPolicy.get_from_short_key(args.qos_durability)
    return qos


def _policy_name(value: Any) -> str:
    name = getattr(value, "name", str(value))
    return name


def _duration_text(d: Any) -> str:
    """A QoS duration as ros2cli prints it: unset (0) and DDS's infinity are ``Infinite``."""
    ns = getattr(d, "nanoseconds", None)
    if ns is None:
        return str(d)
    if ns == 0 or ns >= 2147483647 * 10 ** 9:
        return "Infinite"
    return f"{ns} nanoseconds"


def format_qos(qos: Any, indent: str = "  ") -> str:
    """ros2cli's ``QoS profile:`` block of ``topic info -v``."""
    from rclpy.qos import HistoryPolicy
    hist = _policy_name(qos.history)
    if qos.history == HistoryPolicy.KEEP_LAST:
        hist += f" ({qos.depth})"
    lines = [f"Reliability: {_policy_name(qos.reliability)}",
             f"History (Depth): {hist}",
             f"Durability: {_policy_name(qos.durability)}",
             f"Lifespan: {_duration_text(qos.lifespan)}",
             f"Deadline: {_duration_text(qos.deadline)}",
             f"Liveliness: {_policy_name(qos.liveliness)}",
             f"Liveliness lease duration: {_duration_text(qos.liveliness_lease_duration)}"]
    return "\n".join(indent + ln for ln in lines)


def gid_text(gid: Iterable[int]) -> str:
    b = list(gid)
    return ".".join(f"{x:02x}" for x in b)


def fail(prog: str, text: str, code: int = 1) -> int:
    print(f"{prog}: error: {text}", file=sys.stderr)
    return code


#: the base's link watchdog input (mobi_base.topics.HEARTBEAT; docs/base_autonomy.md)
HEARTBEAT_TOPIC = "/base/heartbeat"
HEARTBEAT_PERIOD = 0.1  # [s] ROS time (sim time on a simulator): 10 Hz, as the integration tests send


def heartbeat_wanted(cli: Cli, choice: str | None) -> str | None:
    """The topic to send link heartbeats on: ``choice`` ('' = none), else HEARTBEAT_TOPIC when some
    node subscribes to it (the base's link watchdog stops a goal or cmd_vel after 1 s without)."""
    if choice is not None:
        return fq(choice) if choice else None
    subs = cli.node.get_subscriptions_info_by_topic(HEARTBEAT_TOPIC)
    return HEARTBEAT_TOPIC if subs else None


def start_heartbeat(cli: Cli, topic: str | None, period: float = HEARTBEAT_PERIOD):
    """Publish std_msgs/Header (stamp = now, ROS time) on ``topic`` every ``period``; returns the timer."""
    if not topic:
        return None
    from std_msgs.msg import Header

    from mobi_common.node_util import SENSOR_QOS
    pub = cli.node.create_publisher(Header, topic, SENSOR_QOS)

    def beat() -> None:
        h = Header()
        h.stamp = cli.node.get_clock().now().to_msg()
        h.frame_id = cli.node.get_name()
        pub.publish(h)

    beat()
    return cli.node.create_timer(period, beat)

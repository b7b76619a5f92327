"""``mobi topic list|info|type|find|echo|hz|bw|pub``: ros2cli's ``ros2 topic`` on rclpy.

Verbs, flags and output formats follow ros2cli (Jazzy); see docs/cli.md. Differences: there is no
daemon (each command discovers the graph for at most ``--spin-time``); rates, bandwidths and pub
timers run on sim time where the graph has ``/clock`` (``--clock wall`` for wall time), and hz and bw
say which. In sim time ``hz`` measures a message's ``header.stamp`` when its type has one: arrival
times in sim time are those of the last /clock the tool has taken, which at ``--rate 0`` (the sim
runs ~10x faster than real time and publishes the sonar in bursts) put the rate off by 6 %
(measured, docs/cli.md); ``--use-receipt-time`` keeps ros2cli's arrival times.
"""
from __future__ import annotations

import argparse
import sys
import time
from typing import Any

from . import ros
from .yaml_msg import (FieldError, get_message, message_repr, message_to_dict, set_message_fields,
                       to_yaml)

PROG = "mobi topic"
DEFAULT_TRUNCATE = 128


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="Inspect and publish topics (as `ros2 topic`).")
    sub = p.add_subparsers(dest="verb", metavar="VERB", required=True)

    v = sub.add_parser("list", help="the graph's topics")
    v.add_argument("-t", "--show-types", action="store_true", help="with their types")
    v.add_argument("-c", "--count-topics", action="store_true", help="only the number of topics")
    v.add_argument("-v", "--verbose", action="store_true", help="publishers and subscribers per topic")
    v.add_argument("-a", "--include-hidden-topics", action="store_true")
    ros.add_common(v)

    v = sub.add_parser("info", help="type, publishers, subscribers (-v: each endpoint's QoS)")
    v.add_argument("topic_name")
    v.add_argument("-v", "--verbose", action="store_true")
    ros.add_common(v)

    v = sub.add_parser("type", help="the type of a topic")
    v.add_argument("topic_name")
    ros.add_common(v)

    v = sub.add_parser("find", help="topics of a type")
    v.add_argument("topic_type")
    v.add_argument("-c", "--count-topics", action="store_true")
    v.add_argument("-a", "--include-hidden-topics", action="store_true")
    ros.add_common(v)

    v = sub.add_parser("echo", help="print messages as YAML, '---' between them")
    v.add_argument("topic_name")
    v.add_argument("message_type", nargs="?", help="e.g. nav_msgs/msg/Odometry (default: from the graph)")
    v.add_argument("--once", action="store_true", help="print the first message and exit")
    v.add_argument("--field", metavar="F", help="print only this field (dotted: pose.pose.position)")
    v.add_argument("--no-arr", action="store_true", help="print arrays as their type and length")
    v.add_argument("--no-str", action="store_true", help="print strings as their length")
    v.add_argument("-l", "--truncate-length", type=int, default=DEFAULT_TRUNCATE, metavar="N",
                   help=f"cut strings and arrays longer than N (default {DEFAULT_TRUNCATE})")
    v.add_argument("-f", "--full-length", action="store_true", help="never cut (--truncate-length off)")
    v.add_argument("--flow-style", action="store_true", help="one line per message")
    v.add_argument("--filter", metavar="EXPR", help="Python expression in m; print only when true")
    v.add_argument("--raw", action="store_true", help="print the serialized bytes")
    ros.add_qos(v, default_depth=1000)
    ros.add_common(v)

    v = sub.add_parser("hz", help="the rate of a topic (min/max/std of the intervals)")
    v.add_argument("topic_name")
    v.add_argument("-w", "--window", type=int, default=10000, metavar="N",
                   help="messages in the window (default 10000)")
    v.add_argument("--filter", metavar="EXPR", help="Python expression in m; count only when true")
    v.add_argument("--wall-time", action="store_true", help="wall time even when the graph has /clock")
    v.add_argument("--use-header-stamp", action="store_true",
                   help="the messages' header.stamp instead of their arrival time (the default in "
                        "sim time for a type with a std_msgs/Header)")
    v.add_argument("--use-receipt-time", action="store_true",
                   help="arrival times even in sim time (quantized by /clock's delivery: at --rate 0 "
                        "off by several %%, docs/cli.md)")
    ros.add_qos(v, default_depth=1000)
    ros.add_common(v)

    v = sub.add_parser("bw", help="the bandwidth of a topic")
    v.add_argument("topic_name")
    v.add_argument("-w", "--window", type=int, default=100, metavar="N", help="messages (default 100)")
    ros.add_qos(v, default_depth=1000)
    ros.add_common(v)

    v = sub.add_parser("pub", help="publish a message given as YAML, at a rate")
    v.add_argument("topic_name")
    v.add_argument("message_type", help="e.g. geometry_msgs/msg/TwistStamped")
    v.add_argument("values", nargs="?", default="{}",
                   help="YAML of the fields (default {}); 'auto' for a Header, 'now' for a Time")
    v.add_argument("-r", "--rate", type=ros.positive_float, default=1.0, metavar="R",
                   help="Hz (default 1), on sim time where the graph has /clock")
    v.add_argument("-p", "--print", dest="print_nth", type=int, default=1, metavar="N",
                   help="print every N-th message (0: never)")
    g = v.add_mutually_exclusive_group()
    g.add_argument("-1", "--once", action="store_true", help="publish one message and exit")
    g.add_argument("-t", "--times", type=int, metavar="N", help="publish N messages and exit")
    v.add_argument("-w", "--wait-matching-subscriptions", type=int, metavar="N",
                   help="wait for N subscriptions first (default 1 with --once/--times, else 0)")
    v.add_argument("--keep-alive", type=float, default=0.1, metavar="S",
                   help="stay this long after the last message (default 0.1 s)")
    ros.add_qos(v, default_depth=10)
    ros.add_common(v)
    return p


# ----------------------------------------------------------------------------------------- helpers

def _types_of(cli: ros.Cli, topic: str) -> list[str]:
    return cli.topic_types().get(topic, [])


def _resolve_type(cli: ros.Cli, topic: str, given: str | None) -> tuple[str, type]:
    if given:
        return given, get_message(given)
    types = cli.spin_until(lambda: _types_of(cli, topic), cli.spin_time) or _types_of(cli, topic)
    if not types:
        raise LookupError(f"could not determine the type of {topic} (no publisher or subscriber in "
                          f"{cli.spin_time:g} s); give it: {PROG} echo {topic} pkg/msg/Type")
    if len(types) > 1:
        raise LookupError(f"{topic} has several types {types}; give one")
    return types[0], get_message(types[0])


def _fields_of(msg_type: type) -> dict:
    from .yaml_msg import fields_of
    return fields_of(msg_type)


def _compile_filter(expr: str | None):
    if not expr:
        return None
    code = compile(expr, "<filter>", "eval")
    return lambda m: bool(eval(code, {"__builtins__": __builtins__}, {"m": m}))  # noqa: S307 - user's own


def _field(data: Any, path: str) -> Any:
    for part in path.split("."):
        if not part:
            continue
        if isinstance(data, dict) and part in data:
            data = data[part]
        elif isinstance(data, list) and part.lstrip("-").isdigit():
            data = data[int(part)]
        else:
            raise KeyError(f"--field {path}: no {part!r}")
    return data


def format_value(value: Any, flow_style: bool = False) -> str:
    """YAML of an echoed value; a scalar is printed bare (no YAML document end)."""
    text = to_yaml(value, flow_style)
    if text.endswith("\n...\n"):
        text = text[: -len("...\n")]
    return text


def _subscribe(cli: ros.Cli, msg_type: type, topic: str, qos, callback, raw: bool = False):
    """A draining subscription (a burst handled in one executor turn; mobi_common.node_util)."""
    from mobi_common.node_util import create_draining_subscription
    if raw:
        return cli.node.create_subscription(msg_type, topic, callback, qos, raw=True)
    return create_draining_subscription(cli.node, msg_type, topic, callback, qos, limit=1000)


def _draining_with_info(cli: ros.Cli, msg_type: type, topic: str, qos, callback, raw: bool = False):
    """A draining subscription whose callback gets (message, message info): the info holds the
    publisher's sequence number, so a rate can count messages that never arrived."""
    holder = {}

    def on_message(msg, info):
        callback(msg, info)
        sub = holder["sub"]
        try:
            take = sub.handle.take_message
        except AttributeError:
            return
        for _ in range(1000):
            with sub.handle:
                taken = take(sub.msg_type, sub.raw)
            if taken is None:
                return
            callback(taken[0], taken[1])

    holder["sub"] = cli.node.create_subscription(msg_type, topic, on_message, qos, raw=raw)
    return holder["sub"]


def _raw_draining(cli: ros.Cli, msg_type: type, topic: str, qos, callback):
    from mobi_common.node_util import take_queued
    holder = {}

    def on_message(data):
        callback(data)
        try:
            for more in take_queued(holder["sub"], 1000):
                callback(more)
        except NotImplementedError:
            pass

    holder["sub"] = cli.node.create_subscription(msg_type, topic, on_message, qos, raw=True)
    return holder["sub"]


# ------------------------------------------------------------------------------------------- verbs

def cmd_list(cli: ros.Cli, args) -> int:
    cli.discover()
    topics = sorted(cli.node.get_topic_names_and_types())
    if not args.include_hidden_topics:
        topics = [(t, ts) for t, ts in topics if not ros.is_hidden(t)]
    if args.count_topics:
        print(len(topics))
        return 0
    if args.verbose:
        for title, fn in (("Published topics:", cli.node.get_publishers_info_by_topic),
                          ("Subscribed topics:", cli.node.get_subscriptions_info_by_topic)):
            print(title)
            for t, ts in topics:
                n = len(fn(t))
                if n:
                    kind = "publisher" if "Pub" in title else "subscriber"
                    print(f" * {t} [{', '.join(ts)}] {n} {kind}{'s' if n != 1 else ''}")
            print()
        return 0
    for t, ts in topics:
        print(f"{t} [{', '.join(ts)}]" if args.show_types else t)
    return 0


def cmd_info(cli: ros.Cli, args) -> int:
    topic = ros.fq(args.topic_name)
    cli.discover(until=None)
    types = _types_of(cli, topic)
    if not types:
        return ros.fail(PROG, f"unknown topic '{topic}'")
    pubs = cli.node.get_publishers_info_by_topic(topic)
    subs = cli.node.get_subscriptions_info_by_topic(topic)
    print(f"Type: {', '.join(types)}")
    if not args.verbose:
        print(f"Publisher count: {len(pubs)}")
        print(f"Subscription count: {len(subs)}")
        return 0
    for title, eps in (("Publisher count", pubs), ("Subscription count", subs)):
        print(f"\n{title}: {len(eps)}\n")
        for e in eps:
            print(f"Node name: {e.node_name}")
            print(f"Node namespace: {e.node_namespace}")
            print(f"Topic type: {e.topic_type}")
            h = getattr(e, "topic_type_hash", None)
            if h is not None:
                print(f"Topic type hash: {h}")
            print(f"Endpoint type: {e.endpoint_type.name}")
            print(f"GID: {ros.gid_text(e.endpoint_gid)}")
            print("QoS profile:")
            print(ros.format_qos(e.qos_profile))
            print()
    return 0


def cmd_type(cli: ros.Cli, args) -> int:
    topic = ros.fq(args.topic_name)
    cli.discover(until=lambda: _types_of(cli, topic))
    types = _types_of(cli, topic)
    if not types:
        return ros.fail(PROG, f"unknown topic '{topic}'")
    for t in types:
        print(t)
    return 0


def cmd_find(cli: ros.Cli, args) -> int:
    cli.discover()
    want = args.topic_type
    found = sorted(t for t, ts in cli.node.get_topic_names_and_types()
                   if (want in ts or any(x.replace("/msg/", "/") == want for x in ts))
                   and (args.include_hidden_topics or not ros.is_hidden(t)))
    if args.count_topics:
        print(len(found))
    else:
        for t in found:
            print(t)
    return 0


def cmd_echo(cli: ros.Cli, args) -> int:
    topic = ros.fq(args.topic_name)
    cli.discover(until=lambda: _types_of(cli, topic) and cli.node.get_publishers_info_by_topic(topic))
    try:
        type_name, msg_type = _resolve_type(cli, topic, args.message_type)
    except (LookupError, ValueError) as e:
        return ros.fail(PROG, str(e))
    cli.setup_clock()
    qos = ros.qos_from_args(args, cli.node.get_publishers_info_by_topic(topic), default_depth=1000)
    truncate = None if args.full_length or args.truncate_length <= 0 else args.truncate_length
    keep = _compile_filter(args.filter)
    state = {"count": 0, "done": False}

    def show(msg) -> None:
        if state["done"]:
            return
        if args.raw:
            print(msg if isinstance(msg, bytes) else bytes(msg), end="\n---\n", flush=args.once)
        else:
            if keep is not None and not keep(msg):
                return
            data = message_to_dict(msg, truncate, args.no_arr, args.no_str)
            if args.field:
                try:
                    data = _field(data, args.field)
                except (KeyError, IndexError) as e:
                    print(f"{PROG} echo: {e.args[0] if e.args else e}", file=sys.stderr)
                    state["done"], state["error"] = True, True
                    return
            sys.stdout.write(format_value(data, args.flow_style) + "---\n")
        state["count"] += 1
        if args.once:
            state["done"] = True
            sys.stdout.flush()

    _subscribe(cli, msg_type, topic, qos, show, raw=args.raw)
    cli.spin_until(lambda: state["done"], None)
    sys.stdout.flush()
    return 1 if state.get("error") else 0


def cmd_hz(cli: ros.Cli, args) -> int:
    from rclpy.clock import Clock, ClockType

    from .stats import RateWindow
    topic = ros.fq(args.topic_name)
    cli.discover(until=lambda: _types_of(cli, topic) and cli.node.get_publishers_info_by_topic(topic))
    try:
        _, msg_type = _resolve_type(cli, topic, None)
    except (LookupError, ValueError) as e:
        return ros.fail(PROG, str(e))
    if args.wall_time:
        cli.clock_mode = "wall"
    cli.setup_clock()
    if args.window < 2:
        return ros.fail(PROG, "--window must be >= 2", 2)
    window = RateWindow(args.window)
    keep = _compile_filter(args.filter)
    has_header = _fields_of(msg_type).get("header") == "std_msgs/Header"
    stamps = args.use_header_stamp or (cli.use_sim and has_header and not args.use_receipt_time)
    if stamps and not has_header:
        return ros.fail(PROG, f"--use-header-stamp: {topic} has no std_msgs/Header", 2)
    need_msg = keep is not None or stamps
    if stamps:
        base = "sim time (header stamps)" if cli.use_sim else "header stamps"
    else:
        base = ("sim time (/clock, arrival times)" if cli.use_sim else "wall time (arrival times)")
    print(f"measuring {topic} in {base}", flush=True)
    qos = ros.qos_from_args(args, cli.node.get_publishers_info_by_topic(topic), default_depth=1000)
    clock = cli.node.get_clock()
    seen = {"last": 0}

    def on_msg(msg, info=None) -> None:
        seq = info.get("publication_sequence_number") if isinstance(info, dict) else None
        if keep is not None and not keep(msg):
            return
        if stamps:
            st = msg.header.stamp
            window.add(st.sec + 1e-9 * st.nanosec, seq if keep is None else None)
        else:
            window.add(clock.now().nanoseconds * 1e-9, seq if keep is None else None)

    _draining_with_info(cli, msg_type, topic, qos, on_msg, raw=not need_msg)

    def report() -> None:
        if window.count == seen["last"]:
            print("no new messages", flush=True)
            return
        seen["last"] = window.count
        s = window.stats()
        if s is not None:
            print(s.format(), flush=True)
            lost = window.lost()
            if lost:
                print(f"\tlost: {lost} of {s.window + lost} in the window (the rate counts them: the "
                      f"publisher's sequence numbers)", flush=True)

    cli.node.create_timer(1.0, report, clock=Clock(clock_type=ClockType.STEADY_TIME))
    cli.spin_until(lambda: False, None)
    return 0


def cmd_bw(cli: ros.Cli, args) -> int:
    from rclpy.clock import Clock, ClockType

    from .stats import BandwidthWindow
    topic = ros.fq(args.topic_name)
    cli.discover(until=lambda: _types_of(cli, topic) and cli.node.get_publishers_info_by_topic(topic))
    try:
        _, msg_type = _resolve_type(cli, topic, None)
    except (LookupError, ValueError) as e:
        return ros.fail(PROG, str(e))
    cli.setup_clock()
    if args.window < 2:
        return ros.fail(PROG, "--window must be >= 2", 2)
    window = BandwidthWindow(args.window)
    print(f"Subscribed to [{topic}] (rates in {cli.time_base()})", flush=True)
    qos = ros.qos_from_args(args, cli.node.get_publishers_info_by_topic(topic), default_depth=1000)
    clock = cli.node.get_clock()
    _raw_draining(cli, msg_type, topic, qos, lambda data: window.add(clock.now().nanoseconds * 1e-9, len(data)))

    def report() -> None:
        s = window.stats()
        if s is not None:
            print(s.format(), flush=True)

    cli.node.create_timer(1.0, report, clock=Clock(clock_type=ClockType.STEADY_TIME))
    cli.spin_until(lambda: False, None)
    return 0


def cmd_pub(cli: ros.Cli, args) -> int:
    import yaml
    topic = ros.fq(args.topic_name)
    try:
        msg_type = get_message(args.message_type)
        values = yaml.safe_load(args.values) if args.values.strip() else {}
        values = {} if values is None else values
        set_message_fields(msg_type(), values, now=lambda: _zero_time())   # check before publishing
    except (ValueError, yaml.YAMLError) as e:
        return ros.fail(PROG, f"bad message: {e}", 2)
    cli.discover()
    cli.setup_clock()
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    if args.qos_profile or args.qos_depth or args.qos_history or args.qos_reliability or args.qos_durability:
        qos = ros.qos_from_args(args, [], default_depth=10)
    else:
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    pub = cli.node.create_publisher(msg_type, topic, qos)
    limit = 1 if args.once else args.times
    wait_n = args.wait_matching_subscriptions
    if wait_n is None:
        wait_n = 1 if limit else 0
    if wait_n > 0:
        print(f"Waiting for at least {wait_n} matching subscription(s)...", flush=True)
        cli.spin_until(lambda: pub.get_subscription_count() >= wait_n, None)
    clock = cli.node.get_clock()
    state = {"count": 0}
    print("publisher: beginning loop", flush=True)

    def publish() -> None:
        if limit is not None and state["count"] >= limit:
            return
        msg = set_message_fields(msg_type(), values, now=lambda: clock.now().to_msg())
        pub.publish(msg)
        state["count"] += 1
        if args.print_nth and state["count"] % args.print_nth == 0:
            print(f"publishing #{state['count']}: {message_repr(msg)}\n", flush=True)

    publish()
    if limit is None or state["count"] < limit:
        cli.node.create_timer(1.0 / args.rate, publish)
    cli.spin_until(lambda: limit is not None and state["count"] >= limit, None)
    end = time.monotonic() + max(0.0, args.keep_alive)
    cli.spin_until(lambda: time.monotonic() >= end, args.keep_alive + 1.0)
    return 0


def _zero_time():
    from builtin_interfaces.msg import Time
    return Time()


VERBS = {"list": cmd_list, "info": cmd_info, "type": cmd_type, "find": cmd_find, "echo": cmd_echo,
         "hz": cmd_hz, "bw": cmd_bw, "pub": cmd_pub}


def run(verbs: dict, parser: argparse.ArgumentParser, argv: list[str] | None, name: str) -> int:
    args = parser.parse_args(argv)
    cli = ros.Cli(args, name)
    try:
        return int(verbs[args.verb](cli, args) or 0)
    except KeyboardInterrupt:
        return 0
    except FieldError as e:
        return ros.fail(parser.prog, str(e), 2)
    except BrokenPipeError:       # `mobi topic echo odom | head`
        return 0
    finally:
        cli.close()


def main(argv: list[str] | None = None) -> int:
    return run(VERBS, _parser(), argv, "topic")


if __name__ == "__main__":
    sys.exit(main())

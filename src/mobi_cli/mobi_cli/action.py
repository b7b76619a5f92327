"""``mobi action list|info|type|send_goal``: ros2cli's ``ros2 action`` on rclpy (output as ros2cli's).

``send_goal`` prints the goal, its id, feedback (``-f``) and the result as YAML; Ctrl-C cancels
the goal before exiting, as ros2cli does.
"""
from __future__ import annotations

import argparse
import sys

import yaml

from . import ros
from .node import fq_node
from .topic import run
from .yaml_msg import get_interface, message_to_yaml, set_message_fields

PROG = "mobi action"
#: action_msgs/GoalStatus codes -> names
STATUS = {0: "UNKNOWN", 1: "ACCEPTED", 2: "EXECUTING", 3: "CANCELING", 4: "SUCCEEDED", 5: "CANCELED",
          6: "ABORTED"}


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="Inspect actions and send goals (as `ros2 action`).")
    sub = p.add_subparsers(dest="verb", metavar="VERB", required=True)
    v = sub.add_parser("list", help="the graph's actions")
    v.add_argument("-t", "--show-types", action="store_true")
    v.add_argument("-c", "--count-actions", action="store_true")
    ros.add_common(v)
    v = sub.add_parser("info", help="an action's servers and clients")
    v.add_argument("action_name")
    v.add_argument("-t", "--show-types", action="store_true")
    v.add_argument("-c", "--count", action="store_true")
    ros.add_common(v)
    v = sub.add_parser("type", help="the type of an action")
    v.add_argument("action_name")
    ros.add_common(v)
    v = sub.add_parser("send_goal", help="send a goal given as YAML and wait for its result")
    v.add_argument("action_name")
    v.add_argument("action_type", help="e.g. mobi_interfaces/action/FollowPath")
    v.add_argument("goal", nargs="?", default="{}", help="YAML of the goal (default {})")
    v.add_argument("-f", "--feedback", action="store_true", help="print the feedback")
    v.add_argument("--timeout", type=ros.positive_float, default=30.0, metavar="S",
                   help="longest wait for the server and for the goal's acceptance [s] (default 30)")
    v.add_argument("--heartbeat", metavar="TOPIC",
                   help=f"send link heartbeats (std_msgs/Header, 10 Hz) on TOPIC while the goal runs; "
                        f"default {ros.HEARTBEAT_TOPIC} when a node listens to it (the base's link "
                        f"watchdog ends a goal after 1 s without); '' for none")
    ros.add_common(v)
    return p


def _actions(cli: ros.Cli) -> list[tuple[str, list[str]]]:
    from rclpy.action import graph
    return sorted((a, list(ts)) for a, ts in graph.get_action_names_and_types(cli.node))


def cmd_list(cli: ros.Cli, args) -> int:
    cli.discover()
    acts = _actions(cli)
    if args.count_actions:
        print(len(acts))
        return 0
    for a, ts in acts:
        print(f"{a} [{', '.join(ts)}]" if args.show_types else a)
    return 0


def cmd_type(cli: ros.Cli, args) -> int:
    name = ros.fq(args.action_name)
    cli.discover(until=lambda: dict(_actions(cli)).get(name))
    types = dict(_actions(cli)).get(name)
    if not types:
        return ros.fail(PROG, f"unknown action '{name}'")
    print("\n".join(types))
    return 0


def cmd_info(cli: ros.Cli, args) -> int:
    from rclpy.action import graph
    name = ros.fq(args.action_name)
    cli.discover()
    servers, clients = [], []
    for n, ns in cli.node.get_node_names_and_namespaces():
        for a, ts in graph.get_action_server_names_and_types_by_node(cli.node, n, ns):
            if a == name:
                servers.append((fq_node(n, ns), ts))
        for a, ts in graph.get_action_client_names_and_types_by_node(cli.node, n, ns):
            if a == name:
                clients.append((fq_node(n, ns), ts))
    print(f"Action: {name}")
    for title, items in (("Action clients", clients), ("Action servers", servers)):
        print(f"{title}: {len(items)}")
        if not args.count:
            for node, ts in sorted(items):
                print(f"    {node}" + (f" [{', '.join(ts)}]" if args.show_types else ""))
    return 0


def cmd_send_goal(cli: ros.Cli, args) -> int:
    from rclpy.action import ActionClient
    name = ros.fq(args.action_name)
    try:
        action = get_interface(args.action_type, "action")
        data = yaml.safe_load(args.goal) if args.goal.strip() else {}
    except (ValueError, yaml.YAMLError) as e:
        return ros.fail(PROG, f"bad goal: {e}", 2)
    cli.discover(until=lambda: dict(_actions(cli)).get(name))
    cli.setup_clock()
    try:
        goal = set_message_fields(action.Goal(), data or {}, now=lambda: cli.node.get_clock().now().to_msg())
    except ValueError as e:
        return ros.fail(PROG, f"bad goal: {e}", 2)
    client = ActionClient(cli.node, action, name)
    ros.start_heartbeat(cli, ros.heartbeat_wanted(cli, args.heartbeat))
    print("Waiting for an action server to become available...", flush=True)
    if not cli.spin_until(client.server_is_ready, args.timeout):
        return ros.fail(PROG, f"no action server for '{name}' after {args.timeout:g} s")
    print(f"Sending goal:\n     {message_to_yaml(goal)}", flush=True)

    def on_feedback(fb) -> None:
        print(f"Feedback:\n    {message_to_yaml(fb.feedback)}", flush=True)

    send = client.send_goal_async(goal, feedback_callback=on_feedback if args.feedback else None)
    cli.spin_until(send.done, args.timeout)
    if not send.done():
        return ros.fail(PROG, f"the goal was not answered in {args.timeout:g} s")
    handle = send.result()
    if not handle.accepted:
        print("Goal was rejected.")
        return 1
    gid = "".join(f"{x:02x}" for x in handle.goal_id.uuid)
    print(f"Goal accepted with ID: {gid}\n", flush=True)
    result = handle.get_result_async()
    try:
        cli.spin_until(result.done, None)
    except KeyboardInterrupt:
        print("Canceling goal...", flush=True)
        cli.interrupted = False             # wait for the cancel's answer (a second Ctrl-C ends it)
        cancel = handle.cancel_goal_async()
        cli.spin_until(cancel.done, 5.0)
        if cancel.done() and cancel.result().goals_canceling:
            print("Goal canceled.")
        else:
            print("Failed to cancel goal")
        end = result.done() or cli.spin_until(result.done, 5.0)
        if end:
            print(f"Goal finished with status: {STATUS.get(result.result().status, '?')}")
        return 130
    res = result.result()
    print(f"Result:\n    {message_to_yaml(res.result)}")
    status = STATUS.get(res.status, str(res.status))
    print(f"Goal finished with status: {status}", flush=True)
    return 0 if res.status == 4 else 1


VERBS = {"list": cmd_list, "info": cmd_info, "type": cmd_type, "send_goal": cmd_send_goal}


def main(argv: list[str] | None = None) -> int:
    return run(VERBS, _parser(), argv, "action")


if __name__ == "__main__":
    sys.exit(main())

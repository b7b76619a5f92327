"""``mobi node list|info``: ros2cli's ``ros2 node`` on rclpy's graph API (output as ros2cli's)."""
from __future__ import annotations

import argparse
import sys

from . import ros
from .topic import run

PROG = "mobi node"


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="Inspect nodes (as `ros2 node`).")
    sub = p.add_subparsers(dest="verb", metavar="VERB", required=True)
    v = sub.add_parser("list", help="the graph's nodes")
    v.add_argument("-a", "--all", action="store_true", help="hidden nodes too (the tools' own)")
    v.add_argument("-c", "--count-nodes", action="store_true")
    ros.add_common(v)
    v = sub.add_parser("info", help="a node's publishers, subscribers, services and actions")
    v.add_argument("node_name")
    v.add_argument("--include-hidden", action="store_true")
    ros.add_common(v)
    return p


def fq_node(name: str, ns: str) -> str:
    return (ns.rstrip("/") + "/" + name) if ns != "/" else "/" + name


def node_names(cli: ros.Cli, hidden: bool = False) -> list[str]:
    names = sorted(fq_node(n, ns) for n, ns in cli.node.get_node_names_and_namespaces())
    return [n for n in names if hidden or not ros.is_hidden(n)]


def split_node(full: str) -> tuple[str, str]:
    full = ros.fq(full)
    ns, _, name = full.rpartition("/")
    return name, ns or "/"


def cmd_list(cli: ros.Cli, args) -> int:
    cli.discover()
    names = node_names(cli, args.all)
    if args.count_nodes:
        print(len(names))
    else:
        for n in names:
            print(n)
    return 0


def cmd_info(cli: ros.Cli, args) -> int:
    from rclpy.action import graph as action_graph
    full = ros.fq(args.node_name)
    name, ns = split_node(full)
    cli.discover()
    if full not in node_names(cli, True):
        return ros.fail(PROG, f"unable to find node '{full}'")
    n = cli.node
    keep = (lambda x: True) if args.include_hidden else (lambda x: not ros.is_hidden(x[0]))

    def block(title: str, items) -> None:
        print(f"  {title}:")
        for topic, types in sorted(filter(keep, items)):
            print(f"    {topic}: {', '.join(types)}")

    print(full)
    block("Subscribers", n.get_subscriber_names_and_types_by_node(name, ns))
    block("Publishers", n.get_publisher_names_and_types_by_node(name, ns))
    block("Service Servers", n.get_service_names_and_types_by_node(name, ns))
    block("Service Clients", n.get_client_names_and_types_by_node(name, ns))
    block("Action Servers", action_graph.get_action_server_names_and_types_by_node(n, name, ns))
    block("Action Clients", action_graph.get_action_client_names_and_types_by_node(n, name, ns))
    return 0


VERBS = {"list": cmd_list, "info": cmd_info}


def main(argv: list[str] | None = None) -> int:
    return run(VERBS, _parser(), argv, "node")


if __name__ == "__main__":
    sys.exit(main())

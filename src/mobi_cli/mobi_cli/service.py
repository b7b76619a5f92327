"""``mobi service list|type|find|call``: ros2cli's ``ros2 service`` on rclpy (output as ros2cli's)."""
from __future__ import annotations

import argparse
import sys

import yaml

from . import ros
from .topic import run
from .yaml_msg import FieldError, get_interface, message_repr, set_message_fields

PROG = "mobi service"


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="Inspect and call services (as `ros2 service`).")
    sub = p.add_subparsers(dest="verb", metavar="VERB", required=True)
    v = sub.add_parser("list", help="the graph's services")
    v.add_argument("-t", "--show-types", action="store_true")
    v.add_argument("-c", "--count-services", action="store_true")
    v.add_argument("-a", "--include-hidden-services", action="store_true")
    ros.add_common(v)
    v = sub.add_parser("type", help="the type of a service")
    v.add_argument("service_name")
    ros.add_common(v)
    v = sub.add_parser("find", help="services of a type")
    v.add_argument("service_type")
    ros.add_common(v)
    v = sub.add_parser("call", help="call a service with a request given as YAML")
    v.add_argument("service_name")
    v.add_argument("service_type", nargs="?", help="e.g. std_srvs/srv/Trigger (default: from the graph)")
    v.add_argument("values", nargs="?", default="{}", help="YAML of the request (default {})")
    v.add_argument("-r", "--rate", type=ros.positive_float, metavar="R", help="call repeatedly at R Hz")
    v.add_argument("--timeout", type=ros.positive_float, default=10.0, metavar="S",
                   help="longest wait for the server and for each response [s] (default 10)")
    ros.add_common(v)
    return p


def _services(cli: ros.Cli, hidden: bool = False) -> list[tuple[str, list[str]]]:
    return sorted((s, list(ts)) for s, ts in cli.node.get_service_names_and_types()
                  if hidden or not ros.is_hidden(s))


def cmd_list(cli: ros.Cli, args) -> int:
    cli.discover()
    svcs = _services(cli, args.include_hidden_services)
    if args.count_services:
        print(len(svcs))
        return 0
    for s, ts in svcs:
        print(f"{s} [{', '.join(ts)}]" if args.show_types else s)
    return 0


def cmd_type(cli: ros.Cli, args) -> int:
    name = ros.fq(args.service_name)
    cli.discover(until=lambda: dict(_services(cli, True)).get(name))
    types = dict(_services(cli, True)).get(name)
    if not types:
        return ros.fail(PROG, f"unknown service '{name}'")
    print("\n".join(types))
    return 0


def cmd_find(cli: ros.Cli, args) -> int:
    cli.discover()
    for s, ts in _services(cli):
        if args.service_type in ts:
            print(s)
    return 0


def cmd_call(cli: ros.Cli, args) -> int:
    name = ros.fq(args.service_name)
    type_name = args.service_type
    values = args.values
    if type_name and "/" not in type_name:          # `call NAME '{...}'`: the YAML came second
        type_name, values = None, type_name
    if not type_name:
        cli.discover(until=lambda: dict(_services(cli, True)).get(name))
        types = dict(_services(cli, True)).get(name)
        if not types:
            return ros.fail(PROG, f"could not determine the type of service '{name}'; give it")
        type_name = types[0]
    try:
        srv = get_interface(type_name, "srv")
        data = yaml.safe_load(values) if values.strip() else {}
        cli.setup_clock()
        request = set_message_fields(srv.Request(), data or {}, now=lambda: cli.node.get_clock().now().to_msg())
    except (ValueError, yaml.YAMLError) as e:
        return ros.fail(PROG, f"bad request: {e}", 2)
    client = cli.node.create_client(srv, name)
    if not cli.spin_until(client.service_is_ready, 0.5):
        print("waiting for service to become available...", flush=True)
        if not cli.spin_until(client.service_is_ready, args.timeout):
            return ros.fail(PROG, f"service '{name}' not available after {args.timeout:g} s")
    while True:
        print(f"requester: making request: {message_repr(request)}\n", flush=True)
        future = client.call_async(request)
        cli.spin_until(future.done, args.timeout)
        if not future.done():
            return ros.fail(PROG, f"no response from '{name}' in {args.timeout:g} s")
        print(f"response:\n{message_repr(future.result())}\n", flush=True)
        if not args.rate:
            return 0
        import time
        end = time.monotonic() + 1.0 / args.rate
        cli.spin_until(lambda: time.monotonic() >= end, None)


VERBS = {"list": cmd_list, "type": cmd_type, "find": cmd_find, "call": cmd_call}


def main(argv: list[str] | None = None) -> int:
    return run(VERBS, _parser(), argv, "service")


if __name__ == "__main__":
    sys.exit(main())

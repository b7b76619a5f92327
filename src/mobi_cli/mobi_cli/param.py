"""``mobi param list|get|set|describe|dump``: ros2cli's ``ros2 param`` over the nodes' parameter
services (rclpy's AsyncParameterClient); output as ros2cli's."""
from __future__ import annotations

import argparse
import sys
from typing import Any

from . import ros
from .node import node_names
from .topic import run
from .yaml_msg import to_yaml

PROG = "mobi param"
CALL_TIMEOUT = 10.0  # [s] wall, per parameter service call

_LABELS = {1: ("Boolean value is:", "bool_value"), 2: ("Integer value is:", "integer_value"),
           3: ("Double value is:", "double_value"), 4: ("String value is:", "string_value"),
           5: ("Byte values are:", "byte_array_value"), 6: ("Boolean values are:", "bool_array_value"),
           7: ("Integer values are:", "integer_array_value"), 8: ("Double values are:", "double_array_value"),
           9: ("String values are:", "string_array_value")}
_TYPE_NAMES = {0: "not set", 1: "boolean", 2: "integer", 3: "double", 4: "string", 5: "byte array",
               6: "boolean array", 7: "integer array", 8: "double array", 9: "string array"}


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="Inspect and set parameters (as `ros2 param`).")
    sub = p.add_subparsers(dest="verb", metavar="VERB", required=True)
    v = sub.add_parser("list", help="parameter names of a node (or of every node)")
    v.add_argument("node_name", nargs="?")
    v.add_argument("--param-prefixes", nargs="*", default=[], metavar="PREFIX")
    v.add_argument("--param-type", action="store_true", help="with each parameter's type")
    ros.add_common(v)
    v = sub.add_parser("get", help="a parameter's value")
    v.add_argument("node_name")
    v.add_argument("parameter_name")
    v.add_argument("--hide-type", action="store_true", help="the value only")
    ros.add_common(v)
    v = sub.add_parser("set", help="set a parameter (VALUE as YAML: 0.3, 3, true, [1, 2], text)")
    v.add_argument("node_name")
    v.add_argument("parameter_name")
    v.add_argument("value")
    ros.add_common(v)
    v = sub.add_parser("describe", help="a parameter's type, description and constraints")
    v.add_argument("node_name")
    v.add_argument("parameter_names", nargs="+")
    ros.add_common(v)
    v = sub.add_parser("dump", help="every parameter of a node as a parameter file (YAML)")
    v.add_argument("node_name")
    ros.add_common(v)
    return p


def value_of(pv: Any) -> Any:
    """Python value of an rcl_interfaces/ParameterValue (arrays as lists)."""
    if pv.type == 0:
        return None
    v = getattr(pv, _LABELS[pv.type][1])
    if pv.type >= 5:
        v = [bytes(x)[0] if isinstance(x, bytes) else x for x in v]
        v = [x.item() if hasattr(x, "item") else x for x in v]
        return list(v)
    return v


def format_get(pv: Any, hide_type: bool = False) -> str:
    if pv.type == 0:
        return "Parameter not set."
    label, attr = _LABELS[pv.type]
    value = getattr(pv, attr)
    if pv.type >= 5:
        value = value_of(pv)
    return f"{value}" if hide_type else f"{label} {value}"


def _client(cli: ros.Cli, node: str):
    from rclpy.parameter_client import AsyncParameterClient
    client = AsyncParameterClient(cli.node, node)
    ready = cli.spin_until(client.services_are_ready, cli.spin_time)
    if not ready:
        raise LookupError(f"node '{node}' has no parameter services (not running, or not in the graph yet)")
    return client


def _call(cli: ros.Cli, future, what: str):
    cli.spin_until(future.done, CALL_TIMEOUT)
    if not future.done():
        raise TimeoutError(f"{what}: no answer in {CALL_TIMEOUT:g} s")
    return future.result()


def _list_names(cli: ros.Cli, node: str, prefixes: list[str]) -> list[str]:
    client = _client(cli, node)
    res = _call(cli, client.list_parameters(prefixes=prefixes), f"{node}/list_parameters")
    return sorted(res.result.names)


def cmd_list(cli: ros.Cli, args) -> int:
    cli.discover()
    nodes = [ros.fq(args.node_name)] if args.node_name else node_names(cli)
    code = 0
    for node in nodes:
        try:
            names = _list_names(cli, node, args.param_prefixes)
        except (LookupError, TimeoutError) as e:
            if args.node_name:
                return ros.fail(PROG, str(e))
            code = 1
            continue
        types = {}
        if args.param_type and names:
            client = _client(cli, node)
            res = _call(cli, client.describe_parameters(names), f"{node}/describe_parameters")
            types = {d.name: _TYPE_NAMES.get(d.type, str(d.type)) for d in res.descriptors}
        if not args.node_name:
            print(f"{node}:")
        for n in names:
            print(f"  {n}" + (f" (type: {types[n]})" if n in types else ""))
    return code


def cmd_get(cli: ros.Cli, args) -> int:
    node = ros.fq(args.node_name)
    try:
        client = _client(cli, node)
        res = _call(cli, client.get_parameters([args.parameter_name]), f"{node}/get_parameters")
    except (LookupError, TimeoutError) as e:
        return ros.fail(PROG, str(e))
    if not res.values:
        return ros.fail(PROG, f"parameter '{args.parameter_name}' not found on {node}")
    print(format_get(res.values[0], args.hide_type))
    return 0 if res.values[0].type != 0 else 1


def cmd_set(cli: ros.Cli, args) -> int:
    from rclpy.parameter import Parameter, get_parameter_value
    node = ros.fq(args.node_name)
    value = get_parameter_value(string_value=args.value)
    param = Parameter.from_parameter_msg(_param_msg(args.parameter_name, value))
    try:
        client = _client(cli, node)
        res = _call(cli, client.set_parameters([param]), f"{node}/set_parameters")
    except (LookupError, TimeoutError) as e:
        return ros.fail(PROG, str(e))
    r = res.results[0]
    if r.successful:
        print("Set parameter successful" + (f": {r.reason}" if r.reason else ""))
        return 0
    print("Setting parameter failed" + (f": {r.reason}" if r.reason else ""))
    return 1


def _param_msg(name: str, value: Any):
    from rcl_interfaces.msg import Parameter as ParameterMsg
    return ParameterMsg(name=name, value=value)


def cmd_describe(cli: ros.Cli, args) -> int:
    node = ros.fq(args.node_name)
    try:
        client = _client(cli, node)
        res = _call(cli, client.describe_parameters(args.parameter_names), f"{node}/describe_parameters")
    except (LookupError, TimeoutError) as e:
        return ros.fail(PROG, str(e))
    for d in res.descriptors:
        print(f"Parameter name: {d.name}")
        print(f"  Type: {_TYPE_NAMES.get(d.type, d.type)}")
        if d.description:
            print(f"  Description: {d.description}")
        print("  Constraints:")
        if d.read_only:
            print("    Read only: true")
        if d.dynamic_typing:
            print("    Dynamic typing: true")
        if d.additional_constraints:
            print(f"    Additional constraints: {d.additional_constraints}")
        for r in d.floating_point_range:
            print(f"    Min value: {r.from_value}\n    Max value: {r.to_value}\n    Step: {r.step}")
        for r in d.integer_range:
            print(f"    Min value: {r.from_value}\n    Max value: {r.to_value}\n    Step: {r.step}")
    return 0


def nest(flat: dict[str, Any]) -> dict[str, Any]:
    """``{'limits.max_speed': 0.4}`` -> ``{'limits': {'max_speed': 0.4}}`` (a parameter file's form)."""
    out: dict[str, Any] = {}
    for key in sorted(flat):
        parts = key.split(".")
        d = out
        for p in parts[:-1]:
            nxt = d.setdefault(p, {})
            if not isinstance(nxt, dict):       # 'a' and 'a.b' both set: keep the flat key
                d = None
                break
            d = nxt
        if d is None:
            out[key] = flat[key]
        else:
            d[parts[-1]] = flat[key]
    return out


def cmd_dump(cli: ros.Cli, args) -> int:
    node = ros.fq(args.node_name)
    try:
        names = _list_names(cli, node, [])
        client = _client(cli, node)
        res = _call(cli, client.get_parameters(names), f"{node}/get_parameters")
    except (LookupError, TimeoutError) as e:
        return ros.fail(PROG, str(e))
    flat = {n: value_of(v) for n, v in zip(names, res.values)}
    sys.stdout.write(to_yaml({node: {"ros__parameters": nest(flat)}}))
    return 0


VERBS = {"list": cmd_list, "get": cmd_get, "set": cmd_set, "describe": cmd_describe, "dump": cmd_dump}


def main(argv: list[str] | None = None) -> int:
    return run(VERBS, _parser(), argv, "param")


if __name__ == "__main__":
    sys.exit(main())

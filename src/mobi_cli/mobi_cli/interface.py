"""``mobi interface list|packages|package|show``: ros2cli's ``ros2 interface`` from the ament index.

``show`` prints the interface's own file (``share/<pkg>/<msg|srv|action>/<Name>.*``) and, below each
field of a message type, that type's fields indented by a tab, recursively, without their
comments (as ros2cli does unless ``--all-comments``). No rclpy.
"""
from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

PROG = "mobi interface"
KINDS = {"msg": "Messages", "srv": "Services", "action": "Actions"}
PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
              "uint32", "int64", "uint64", "string", "wstring"}


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="Show interface definitions (as `ros2 interface`).")
    sub = p.add_subparsers(dest="verb", metavar="VERB", required=True)
    v = sub.add_parser("list", help="every installed interface")
    g = v.add_mutually_exclusive_group()
    g.add_argument("-m", "--only-msgs", action="store_true")
    g.add_argument("-s", "--only-srvs", action="store_true")
    g.add_argument("-a", "--only-actions", action="store_true")
    sub.add_parser("packages", help="packages with interfaces")
    v = sub.add_parser("package", help="the interfaces of one package")
    v.add_argument("package_name")
    v = sub.add_parser("show", help="an interface's definition, nested types expanded")
    v.add_argument("type", help="e.g. nav_msgs/msg/Odometry")
    c = v.add_mutually_exclusive_group()
    c.add_argument("--all-comments", action="store_true", help="keep the nested types' comments")
    c.add_argument("--no-comments", action="store_true", help="drop every comment")
    return p


def interfaces() -> dict[str, list[str]]:
    """package -> ['msg/Odometry', 'srv/Trigger', ...] from the ament index."""
    from ament_index_python.packages import get_resources, get_resource
    out = {}
    for pkg in sorted(get_resources("rosidl_interfaces")):
        content, _ = get_resource("rosidl_interfaces", pkg)
        names = set()
        for line in content.splitlines():
            line = line.strip()
            m = re.fullmatch(r"(msg|srv|action)/(\w+)\.(msg|srv|action)", line)
            if m:
                names.add(f"{m.group(1)}/{m.group(2)}")
        out[pkg] = sorted(names)
    return out


def definition_file(type_name: str) -> Path:
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    parts = [p for p in type_name.split("/") if p]
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or parts[1] not in KINDS:
        raise ValueError(f"{type_name!r} is not a type name like pkg/msg/Name")
    pkg, kind, name = parts
    try:
        share = Path(get_package_share_directory(pkg))
    except PackageNotFoundError:
        raise ValueError(f"unknown package '{pkg}'") from None
    path = share / kind / f"{name}.{kind}"
    if not path.is_file():
        raise ValueError(f"unknown interface '{pkg}/{kind}/{name}' (no {path})")
    return path


def _field_type(line: str, pkg: str) -> str | None:
    """The message type (``pkg/Name``) of a field line, None for primitives, constants, comments."""
    code = line.split("#", 1)[0].strip()
    if not code:
        return None
    parts = code.split()
    if len(parts) < 2 or "=" in parts[1] or (len(parts) > 2 and parts[2].startswith("=")):
        return None                                    # a constant (or not a field)
    base = re.sub(r"\[.*\]$", "", parts[0])
    base = re.sub(r"<=\d+$", "", base)
    if base in PRIMITIVES:
        return None
    if "/" in base:
        p, n = base.split("/")[0], base.split("/")[-1]
        return f"{p}/{n}"
    if base == "Header":
        return "std_msgs/Header"
    return f"{pkg}/{base}"


def _strip(line: str, keep_comments: bool) -> str | None:
    if keep_comments:
        return line.rstrip()
    code = line.split("#", 1)[0].rstrip()
    return code if code.strip() else None


def expand(lines: list[str], pkg: str, depth: int, comments: str) -> list[str]:
    """``lines`` of one definition (a section of a .srv/.action) with nested types below their fields.

    ``comments``: 'top' (the top level's own comments only), 'all', 'none'."""
    out = []
    keep = comments == "all" or (comments == "top" and depth == 0)
    for line in lines:
        shown = _strip(line, keep)
        if shown is None:
            if keep and not line.strip():
                out.append("")
            continue
        out.append("\t" * depth + shown)
        nested = _field_type(line, pkg)
        if nested is not None:
            npkg, nname = nested.split("/")
            sub = definition_file(f"{npkg}/msg/{nname}").read_text().splitlines()
            out.extend(expand(sub, npkg, depth + 1, comments))
    return out


def show(type_name: str, comments: str = "top") -> str:
    path = definition_file(type_name)
    pkg = type_name.split("/")[0]
    sections, cur = [], []
    for line in path.read_text().splitlines():
        if line.strip() == "---":
            sections.append(cur)
            cur = []
        else:
            cur.append(line)
    sections.append(cur)
    return "\n---\n".join("\n".join(expand(s, pkg, 0, comments)) for s in sections).rstrip("\n") + "\n"


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.verb == "show":
            comments = "all" if args.all_comments else "none" if args.no_comments else "top"
            sys.stdout.write(show(args.type, comments))
            return 0
        table = interfaces()
        if args.verb == "packages":
            print("\n".join(p for p, names in table.items() if names))
        elif args.verb == "package":
            if args.package_name not in table:
                print(f"{PROG}: error: unknown package '{args.package_name}'", file=sys.stderr)
                return 1
            print("\n".join(f"{args.package_name}/{n}" for n in table[args.package_name]))
        else:
            kinds = ["msg"] if args.only_msgs else ["srv"] if args.only_srvs else \
                ["action"] if args.only_actions else list(KINDS)
            for kind in kinds:
                print(f"{KINDS[kind]}:")
                for pkg, names in table.items():
                    for n in names:
                        if n.startswith(kind + "/"):
                            print(f"    {pkg}/{n}")
        return 0
    except ValueError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 1
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())

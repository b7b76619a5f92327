"""Mobi's command line: ``mobi launch PROFILE``, ``mobi demo``, ``mobi bag record|play|info``.

``launch`` is implemented here (profiles: :mod:`mobi_launch.profile`, supervision:
:mod:`mobi_launch.launcher`); ``demo`` dispatches to ``mobi_launch.demo:main(argv)`` and ``bag``
to ``mobi_bag.cli:main(argv)``. Exit codes: 0 success, 1 a node failed, 2 a usage or profile error.
"""
from __future__ import annotations

import argparse
import dataclasses
import datetime as _dt
import importlib
import os
import sys
from pathlib import Path
from typing import Callable

from .launcher import EXIT_USAGE, Launcher
from .profile import (NodeSpec, Profile, ProfileError, ResolvedNode, find_profile, load_profile,
                      module_exists, node_command, parse_set, resolve_profile)

RECORDER_MODULE = "mobi_bag.record"

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("mobi_launch.demo", "run the main job: the paper's mission to a named office (demo --help)"),
    "loop": ("mobi_launch.odometry_loop", "drive a rectangular loop on odometry alone, in lockstep (loop --help)"),
    "bag": ("mobi_bag.cli", "record, play and inspect MCAP bags (bag record|play|info --help)"),
    "report": ("mobi_bag.report", "a recorded run's report: figures, metrics and rates from its bag (report --help)"),
    "experiment": ("mobi_launch.experiment", "many-seed measurements writing metrics and figures (experiment --help)"),
    "topic": ("mobi_cli.topic", "topics: list|info|type|find|echo|hz|bw|pub, as ros2 topic (topic --help)"),
    "node": ("mobi_cli.node", "nodes: list|info, as ros2 node"),
    "param": ("mobi_cli.param", "parameters: list|get|set|describe|dump, as ros2 param"),
    "service": ("mobi_cli.service", "services: list|type|find|call, as ros2 service"),
    "action": ("mobi_cli.action", "actions: list|info|type|send_goal, as ros2 action"),
    "interface": ("mobi_cli.interface", "interface definitions: list|packages|package|show, as ros2 interface"),
    "teleop": ("mobi_cli.teleop", "drive the omni base from the keyboard (teleop --help)"),
    "sonar": ("mobi_sonar.cli", "rotational scans and their Fig 7 figure, from a bag or live (sonar --help)"),
    "plan": ("mobi_planner.cli", "a-priori plans: draft from a world file, check, show routes (plan --help)"),
    "netns": ("mobi_launch.netns", "two hosts on one machine: network namespaces and a veth radio link, "
                                   "its faults (netns up|down|loss|cut|restore|run --help)"),
}


class UsageError(Exception):
    """A bad command line; the message says which option and why."""


def domain_arg(text: str) -> int:
    """argparse type of ``--domain``: a ROS domain id usable on one host."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if not (0 <= n <= 101 or 215 <= n <= 232):
        raise argparse.ArgumentTypeError(f"{n}: a ROS domain id on one host is 0..101 or 215..232")
    return n


def _nonneg_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not v >= 0.0 or v == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return v


def _pos_float(text: str) -> float:
    v = _nonneg_float(text)
    if v <= 0.0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return v


def launch_parser(prog: str = "mobi launch") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog,
        description="Start the nodes of a profile, each its own process; supervise them; "
                    "stop them all on SIGINT/SIGTERM (SIGINT, then SIGTERM, then SIGKILL).",
        epilog="Exit code: 0 when no node failed, 1 when one did (the summary names it), "
               "2 for a bad command line or profile. The run directory holds <node>.log, "
               "launcher.log and run.yaml (nodes, pids, exit codes, restarts).")
    p.add_argument("profile", help="profile name (robot, sim) or path to a profile YAML file")
    p.add_argument("--world", metavar="FILE", help="world file for the simulator (its parameter 'world')")
    p.add_argument("--plan", metavar="FILE",
                   help="a-priori plan (mobi_plan/1) for the planner and the world model (their parameter "
                        "'plan'); without it, a plan drafted from --world (blurred, --plan-seed) into "
                        "<run-dir>/plan.yaml, or the shipped plan of the default building")
    p.add_argument("--plan-seed", metavar="N", type=int, default=1,
                   help="seed of the blur of a drafted plan (default 1)")
    p.add_argument("--rate", metavar="R", type=_nonneg_float,
                   help="real-time factor of the simulator (its parameter 'rate'); 0 = as fast as possible")
    p.add_argument("--domain", metavar="N", type=domain_arg,
                   help="ROS_DOMAIN_ID for every node, with localhost-only discovery and the "
                        "fast-discovery Fast DDS profile")
    p.add_argument("--set", metavar="NODE.PARAM=VALUE", action="append", default=[], dest="sets",
                   help="set a parameter of one node (VALUE parsed as YAML: 0.5, 3, true, [1, 2], text); "
                        "repeatable; wins over the parameter files")
    p.add_argument("--run-dir", metavar="DIR", help="run directory (default runs/<UTC timestamp>/)")
    p.add_argument("--record", action="store_true",
                   help="record every topic into <run-dir>/bag with mobi_bag's recorder")
    p.add_argument("--record-exclude", metavar="REGEX", default="",
                   help="with --record: do not record the topics matching REGEX (e.g. the images an offboard "
                        "host would otherwise pull across the link twice)")
    p.add_argument("--duration", metavar="S", type=_pos_float,
                   help="stop everything after S wall-clock seconds")
    p.add_argument("--host", choices=("robot", "offboard"),
                   help="start only the nodes of this host side of the profile")
    p.add_argument("--no-lockstep", action="store_true",
                   help="run the simulator free (real time, for wall-clock measurements): it does not wait "
                        "for the profile's lockstep participants")
    p.add_argument("--lockstep-with", metavar="NAME", action="append", default=[],
                   help="one more lockstep participant outside the profile (a program answering on "
                        "lockstep/ack, e.g. the demo); repeatable")
    p.add_argument("--no-authority", action="store_true",
                   help="turn command authority off: the base takes plain cmd_vel and unsigned follow_path "
                        "goals from anyone on the domain (standard teleop tools; docs/authority.md)")
    p.add_argument("--authority-key", metavar="FILE",
                   help="the run's command key (hex) instead of a fresh one in <run-dir>/command.key: give "
                        "the same file to the launchers of both hosts")
    p.add_argument("--dry-run", action="store_true",
                   help="print each node's command line and exit without starting anything")
    return p


@dataclasses.dataclass
class LaunchPlan:
    profile: Profile
    nodes: list[ResolvedNode]
    env: dict[str, str]
    run_dir: Path
    duration: float | None
    stop_first: tuple = ()     # the lockstep simulator: stopped before the participants it waits for


def default_run_dir(base: Path | None = None) -> Path:
    base = Path("runs") if base is None else base
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    cand = base / stamp
    i = 1
    while cand.exists():
        cand = base / f"{stamp}-{i}"
        i += 1
    return cand


def plan_launch(args: argparse.Namespace, environ: dict[str, str] | None = None) -> LaunchPlan:
    """Everything ``launch`` does short of starting processes; raises ProfileError/UsageError."""
    environ = dict(os.environ if environ is None else environ)
    profile = load_profile(find_profile(args.profile))
    overrides: dict[str, dict] = {}
    if args.world is not None or args.rate is not None:
        if profile.sim_node is None:
            raise UsageError(f"--world/--rate: profile {profile.path} has no simulator node "
                             f"(set sim_node, or name a node 'sim')")
        sim = overrides.setdefault(profile.sim_node, {})
        if args.world is not None:
            world = Path(args.world).expanduser()
            if not world.is_file():
                raise UsageError(f"--world {args.world}: no such file")
            sim["world"] = str(world.resolve())
        if args.rate is not None:
            sim["rate"] = float(args.rate)
    if profile.lockstep is not None and not getattr(args, "no_lockstep", False):
        ls = profile.lockstep
        parts = list(ls.participants) + [p for p in (getattr(args, "lockstep_with", None) or [])
                                         if p not in ls.participants]
        sim = overrides.setdefault(profile.sim_node, {})
        sim.update({"lockstep.participants": parts, "lockstep.timeout": float(ls.timeout),
                    "lockstep.on_timeout": ls.on_timeout})
        for n in profile.nodes:
            if n.name in parts and n.name != profile.sim_node:
                overrides.setdefault(n.name, {})["lockstep"] = True
    elif getattr(args, "lockstep_with", None):
        raise UsageError("--lockstep-with: " + ("--no-lockstep was given" if profile.lockstep is not None
                                                else f"profile {profile.path} has no lockstep"))
    run_dir = Path(args.run_dir).expanduser() if args.run_dir else default_run_dir()
    run_dir = run_dir.resolve()
    _plan_overrides(args, profile, overrides, run_dir)
    _authority_overrides(args, profile, overrides, run_dir)
    for expr in args.sets:
        node, param, value = parse_set(expr, profile)
        overrides.setdefault(node, {})[param] = value
    specs: list[NodeSpec] = []
    for n in profile.nodes:
        if args.host is not None and n.host != args.host:
            continue
        n = n.with_parameters(overrides[n.name]) if n.name in overrides else n
        if any(isinstance(v, str) and "{run_dir}" in v for _, v in n.parameters):   # e.g. a snapshot file
            n = dataclasses.replace(n, parameters=tuple(
                (k, v.replace("{run_dir}", str(run_dir)) if isinstance(v, str) else v) for k, v in n.parameters))
        specs.append(n)
    if not specs:
        raise UsageError(f"--host {args.host}: profile {profile.path} has no node on that side")
    if args.record:
        if not module_exists(RECORDER_MODULE):
            raise UsageError(f"--record: the bag recorder ({RECORDER_MODULE}) is not installed yet; "
                             f"launch without --record")
        specs.insert(0, recorder_spec(run_dir / "bag", sim_time=profile.sim_node is not None,
                                      exclude=getattr(args, "record_exclude", "")))
    profile = dataclasses.replace(profile, nodes=tuple(specs))
    nodes = resolve_profile(profile, check_modules=not args.dry_run)
    if args.domain is not None:
        from mobi_common.testing import isolated_ros_env
        env = isolated_ros_env(args.domain, base=environ)
    else:
        env = environ
    # one id per launch, inherited by every node and its restarts: a node's crash-recovery state
    # (the world model's snapshot) is restored only into the launch that wrote it
    import uuid
    env = dict(env, MOBI_RUN_ID=uuid.uuid4().hex)
    # in lockstep the simulator waits for its participants: stop it first, or it reports each of them
    # late (and drops it) while the launcher stops them one by one
    in_lockstep = profile.sim_node is not None and "lockstep.participants" in overrides.get(profile.sim_node, {})
    # (a name not launched on this host, e.g. --host offboard, is ignored by the launcher)
    return LaunchPlan(profile=profile, nodes=nodes, env=env, run_dir=run_dir, duration=args.duration,
                      stop_first=(profile.sim_node,) if in_lockstep else ())


def _authority_overrides(args, profile: Profile, overrides: dict, run_dir: Path) -> None:
    """Command authority on (the profile's ``authority``): the base checks, the commanders sign, all
    with one key file: --authority-key, else a fresh one written to <run-dir>/command.key (0600)."""
    spec = profile.authority
    if spec is None or getattr(args, "no_authority", False):
        if getattr(args, "authority_key", None) and spec is None:
            raise UsageError(f"--authority-key: profile {profile.path} has no command authority")
        return
    names = set(profile.names())
    split = not all(n in names for n in (spec.base, *spec.commanders))   # the other side runs elsewhere
    from mobi_common import authority
    if split and not getattr(args, "authority_key", None):
        raise UsageError(f"profile {profile.path} shares command authority with another host's launcher: give "
                         f"both the same --authority-key FILE (or --no-authority)")
    if getattr(args, "authority_key", None):
        key = Path(args.authority_key).expanduser().resolve()
        try:
            authority.load_key(key)
        except authority.CommandKeyError as e:
            raise UsageError(f"--authority-key: {e}") from None
    else:
        key = run_dir / "command.key"
        if not args.dry_run:
            authority.write_key(key)
    if spec.base in names:
        overrides.setdefault(spec.base, {}).update({"authority.enabled": True, "authority.key_file": str(key)})
    for c in spec.commanders:
        if c in names:
            overrides.setdefault(c, {})["authority.key_file"] = str(key)


#: nodes that read the a-priori plan (parameter ``plan``)
PLAN_MODULES = ("mobi_planner.planner_node", "mobi_worldmodel.worldmodel_node")


def _plan_overrides(args, profile: Profile, overrides: dict, run_dir: Path) -> None:
    """Give every node that reads the a-priori plan the same file: --plan; else one drafted from
    --world into the run directory (so any world file works); else the default building's."""
    readers = [n.name for n in profile.nodes if n.module in PLAN_MODULES]
    if not readers:
        return
    plan_arg = getattr(args, "plan", None)
    if plan_arg:
        path = Path(plan_arg).expanduser()
        if not path.is_file():
            raise UsageError(f"--plan {plan_arg}: no such file")
        path = path.resolve()
    elif args.world is not None:
        path = run_dir / "plan.yaml"
        if not args.dry_run:
            from mobi_planner.draft import Blur, draft_plan_with_notes
            from mobi_planner.plan import PlanError, save_plan
            from mobi_sim.world import WorldError
            seed = int(getattr(args, "plan_seed", 1))
            try:
                plan, notes = draft_plan_with_notes(str(Path(args.world).expanduser()), seed=seed, blur=Blur())
            except (WorldError, PlanError) as e:
                raise UsageError(f"--world {args.world}: cannot draft a plan from it: {e}") from None
            run_dir.mkdir(parents=True, exist_ok=True)
            save_plan(plan, path, "\n".join([f"mobi_plan/1 drafted by 'mobi launch' from {args.world}, blurred like a "
                                              f"sketch, seed {seed} (no --plan was given)."]
                                             + [f"note: {n}" for n in notes]))
    else:
        from mobi_planner.plan import default_plan_path
        path = default_plan_path()
    for name in readers:
        overrides.setdefault(name, {})["plan"] = str(path)


RECORDER_NODE = "bag_recorder"


def recorder_spec(bag_dir: Path, sim_time: bool, exclude: str = "") -> NodeSpec:
    """The recorder (``python -m mobi_bag.record -o BAG_DIR``, all topics) as one more supervised
    process: started first and so stopped last, stamping with /clock when a simulator runs."""
    args = ["-o", str(bag_dir), "--node-name", RECORDER_NODE]
    if sim_time:
        args.append("--use-sim-time")
    if exclude:
        args += ["--exclude", exclude]
    return NodeSpec(name="recorder", module=RECORDER_MODULE, host="robot", use_sim_time=sim_time,
                    args=tuple(args), ros_args=False, restart="never")


def cmd_launch(argv: list[str]) -> int:
    parser = launch_parser()
    args = parser.parse_args(argv)
    try:
        plan = plan_launch(args)
    except (ProfileError, UsageError) as e:
        print(f"mobi launch: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    if args.dry_run:
        for rn in plan.nodes:
            print(f"[{rn.spec.name}] " + " ".join(node_command(sys.executable, rn)))
        return 0
    meta = {"profile": plan.profile.name, "profile_file": str(plan.profile.path),
            "argv": ["mobi", "launch", *argv],
            "domain": int(plan.env["ROS_DOMAIN_ID"]) if plan.env.get("ROS_DOMAIN_ID", "").isdigit() else None,
            "started": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}
    launcher = Launcher(plan.nodes, plan.run_dir, plan.env, stop=plan.profile.stop,
                        duration=plan.duration, meta=meta, stop_first=plan.stop_first)
    return launcher.run()


def dispatch(command: str, argv: list[str],
             importer: Callable[[str], object] = importlib.import_module) -> int:
    """Hand ``argv`` to ``<module>:main(argv)`` of a subcommand; a clear error if it is missing."""
    module_name, _ = SUBCOMMANDS[command]
    if not module_exists(module_name):
        print(f"mobi {command}: not available: {module_name} is not installed yet", file=sys.stderr)
        return EXIT_USAGE
    module = importer(module_name)
    main = getattr(module, "main", None)
    if not callable(main):
        print(f"mobi {command}: {module_name} has no main(argv)", file=sys.stderr)
        return EXIT_USAGE
    code = main(argv)
    return int(code or 0)


def top_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mobi", description="The Mobi robot stack's command line.")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.add_parser("launch", help="start a profile of nodes and supervise them (launch --help)",
                   add_help=False)
    for name, (_, text) in SUBCOMMANDS.items():
        sub.add_parser(name, help=text, add_help=False)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = top_parser()
    if not argv or argv[0] in ("-h", "--help"):
        parser.print_help()
        return 0 if argv else EXIT_USAGE
    command, rest = argv[0], argv[1:]
    if command == "launch":
        return cmd_launch(rest)
    if command in SUBCOMMANDS:
        return dispatch(command, rest)
    parser.print_usage(sys.stderr)
    print(f"mobi: error: unknown command {command!r} (launch, {', '.join(SUBCOMMANDS)})", file=sys.stderr)
    return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())

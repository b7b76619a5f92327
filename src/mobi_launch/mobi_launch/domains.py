"""A ROS domain nobody is using, for a stack of one's own (``mobi demo``; docs/demo.md).

A leftover launch on the demo's domain once answered the demo's ``planner/go_to``. So before it
starts its stack the demo looks at each candidate domain: a short-lived hidden node
(``_mobi_domain_look_<pid>``) on that domain with the launcher's localhost-only discovery and
fast-discovery profile (mobi_common.testing.isolated_ros_env) waits until another node shows up
in the graph, at most :data:`LOOK_TIME`. Every ROS node publishes ``/parameter_events``; the look
node subscribes to it, so a remote node's match wakes the wait (a subscription-matched event)
rather than a timer. Only an empty domain costs the whole :data:`LOOK_TIME` (nothing announces an
absence). A dead process's participant is never seen: a new participant learns of others only
from their answers to its announcements.

* :func:`choose` (no domain given): the first candidate with no other node on it; the candidates
  start at the pid's (mobi_common.testing.pick_domain_id) and go up, wrapping within 1..100.
* :func:`check_given` (``--domain N``): refuses a domain that already has a Mobi node on it
  (``/planner``, ``/sim``, ...); other nodes there are only reported.

Two choosers looking at one domain at once see each other's look nodes: the lower pid keeps the
domain, the other moves on. The logic takes the look as a function (``look(domain, stop) ->
names``) so that it is tested without DDS (src/mobi_launch/test/test_domains.py); the real look is
:func:`look_domain`.
"""
from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Callable, Iterable

#: [s, wall] how long a candidate domain is watched for another node before it counts as free.
#: A node on the domain shows up 0.03-0.7 s after the look node exists at load average 18-20
#: (measured against a running sim profile and a lone node), so a free domain costs 1.5 s plus
#: the look node's start (0.05-0.3 s idle).
LOOK_TIME = 1.5
#: candidates tried before giving up
MAX_TRIES = 12
LOOK_PREFIX = "_mobi_domain_look_"

Look = Callable[[int, Callable[[set], bool]], set]


class DomainError(RuntimeError):
    """No usable domain: the message says why and what to do."""


def mobi_node_names() -> frozenset:
    """Names of the nodes a Mobi stack runs (every shipped profile's, the recorder's, the demo's
    own probe), fully qualified."""
    from mobi_launch.cli import RECORDER_NODE
    from mobi_launch.profile import ProfileError, load_profile, profile_dirs

    names = {RECORDER_NODE, "demo"}
    for d in profile_dirs():
        for p in sorted(Path(d).glob("*.yaml")):
            try:
                names.update(n.name for n in load_profile(p).nodes)
            except ProfileError:
                continue
    return frozenset("/" + n for n in names)


def candidates(first: int, tries: int = MAX_TRIES) -> list[int]:
    """``first`` and the domains after it, wrapping within 1..100 (the range pick_domain_id uses)."""
    start = first if 1 <= first <= 100 else 1
    return [1 + (start - 1 + k) % 100 for k in range(min(tries, 100))]


def _looker_pid(name: str) -> int | None:
    tail = name.rsplit("/", 1)[-1]
    if tail.startswith(LOOK_PREFIX) and tail[len(LOOK_PREFIX):].isdigit():
        return int(tail[len(LOOK_PREFIX):])
    return None


def occupants(names: Iterable[str], pid: int) -> set:
    """The nodes that make a domain taken for a chooser of ``pid``: every node but the look nodes
    of choosers with a higher pid (they move on; the lower pid keeps the domain)."""
    out = set()
    for n in names:
        other = _looker_pid(n)
        if other is not None and other >= pid:
            continue
        out.add(n)
    return out


def choose(look: Look, first: int, pid: int | None = None, tries: int = MAX_TRIES) -> tuple[int, list]:
    """The first free candidate domain from ``first`` on: (domain, [(skipped domain, its nodes)]).
    Raises DomainError when every candidate had a node on it."""
    pid = os.getpid() if pid is None else pid
    skipped = []
    for d in candidates(first, tries):
        names = occupants(look(d, lambda found: bool(occupants(found, pid))), pid)
        if not names:
            return d, skipped
        skipped.append((d, sorted(names)))
    shown = "; ".join(f"{d}: {', '.join(n[:4])}{' ...' if len(n) > 4 else ''}" for d, n in skipped)
    raise DomainError(f"no free ROS domain among {len(skipped)} tried ({shown}); give one with --domain N")


def check_given(look: Look, domain: int, mobi: frozenset | None = None) -> list:
    """``--domain N``: raise DomainError if N has a Mobi node on it; else the other nodes seen
    there (shown to the user, not refused: someone may watch the run on that domain)."""
    mobi = mobi_node_names() if mobi is None else mobi
    names = occupants(look(domain, lambda found: bool(set(found) & mobi)), os.getpid())
    ours = sorted(set(names) & mobi)
    if ours:
        raise DomainError(
            f"ROS_DOMAIN_ID {domain} already has a Mobi stack on it ({', '.join(ours)}): another demo or "
            f"launch is running there and would answer this one's goals. Stop it, or give another "
            f"--domain, or none to have the demo choose a free domain.")
    return sorted(names)


def look_domain(domain: int, stop: Callable[[set], bool] = lambda found: False,
                timeout: float = LOOK_TIME) -> set:
    """Fully qualified names of the other nodes on ``domain``, as a hidden node there sees them
    within ``timeout`` [s, wall], or as soon as ``stop(names)`` holds.

    The process's environment gets the launcher's localhost-only discovery and fast-discovery
    profile first (the DDS profile is read at the process's first participant)."""
    from mobi_common.testing import isolated_ros_env
    env = isolated_ros_env(domain)
    for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE", "RMW_IMPLEMENTATION",
              "AMENT_PREFIX_PATH"):
        os.environ[k] = env[k]
    os.environ.pop("ROS_STATIC_PEERS", None)
    import rclpy
    from rcl_interfaces.msg import ParameterEvent
    from rclpy.context import Context
    from rclpy.event_handler import SubscriptionEventCallbacks
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = executor = None
    try:
        node = Node(f"{LOOK_PREFIX}{os.getpid()}", context=ctx, enable_rosout=False,
                    start_parameter_services=False)
        own = node.get_fully_qualified_name()
        matched = {"n": 0}

        def on_matched(info) -> None:
            matched["n"] = info.current_count      # our own /parameter_events publisher is one

        node.create_subscription(ParameterEvent, "/parameter_events", lambda _m: None, 10,
                                 event_callbacks=SubscriptionEventCallbacks(matched=on_matched))
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        deadline = time.monotonic() + timeout
        while True:
            names = {n for n in node.get_fully_qualified_node_names() if n != own}
            left = deadline - time.monotonic()
            if stop(names) or left <= 0:
                return names
            # a remote publisher matched but its node's name is not in the graph yet (the name
            # comes in a message of its own): look again shortly; else until the next event
            behind = matched["n"] > 1 + len(names)
            executor.spin_once(timeout_sec=min(left, 0.05) if behind else left)
    finally:                   # the participant leaves the domain now, not when collected
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        ctx.destroy()


def for_demo(given: int | None, first: int | None = None, pid: int | None = None,
             look: Look = look_domain) -> tuple[int, str]:
    """The demo's domain (``given``, checked; else the first free one from ``first``, default the
    pid's) and a line saying how it was chosen; DomainError if none is usable."""
    from mobi_common.testing import pick_domain_id
    t0 = time.monotonic()
    if given is not None:
        others = check_given(look, given)
        note = f"given; no Mobi node on it{', other nodes there: ' + ', '.join(others) if others else ''}"
    else:
        domain, skipped = choose(look, pick_domain_id() if first is None else first, pid)
        given = domain
        note = "free: no node answered"
        if skipped:
            note += "; skipped " + "; ".join(f"{d} ({', '.join(n[:3])}{' ...' if len(n) > 3 else ''})"
                                             for d, n in skipped)
    return given, f"{note}; looked {time.monotonic() - t0:.1f} s"

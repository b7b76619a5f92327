"""``mobi sonar``: the sonar interpretation from the command line.

* ``mobi sonar figure --bag BAG [--index N] [--out PNG]``: the Fig 7 replica of the N-th
  ``sonar/scan`` recorded in a bag (re-interpreted with the shipped settings, so a bag recorded
  before a change shows today's features);
* ``mobi sonar figure --live [--domain D] [--out PNG]``: the same for the latest scan of a running
  stack (the latched ``sonar/scan``);
* ``mobi sonar scan [--steps N] [--step-deg D] [--reads R] [--out PNG] [--domain D]``: ask the
  running stack's sonar node for a rotational scan, print its summary, draw it.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

__all__ = ["main"]


def _interpret(scan_msg):
    from mobi_common.description import load_robot

    from .convert import scan_arrays
    from .features import InterpretSettings, Rejected, Ring, interpret, prepare

    ring = Ring.from_robot(load_robot())
    s = InterpretSettings()
    try:
        data = prepare(*scan_arrays(scan_msg), ring, s)
    except Rejected as e:
        raise SystemExit(f"mobi sonar: the scan cannot be interpreted: {e}")
    return data, interpret(data, ring, s)


def _draw(scan_msg, out: Path, title: str) -> None:
    from .figure import plot_scan

    data, feats = _interpret(scan_msg)
    out.parent.mkdir(parents=True, exist_ok=True)
    plot_scan(data, feats, out, title=title)
    print(f"{title}: {len(data)} readings, {len(feats.lines)} lines "
          f"({sum(1 for l in feats.lines if not l.may_be_corner)} walls), {len(feats.corners)} corners "
          f"({sum(1 for c in feats.corners if not c.ambiguous)} certain), {len(feats.specular)} specular, "
          f"{len(feats.patches)} patches -> {out}")


def _from_bag(bag_path: str, index: int):
    from rclpy.serialization import deserialize_message

    from mobi_bag.storage import BagError, open_bag
    from mobi_interfaces.msg import SonarScan

    try:
        bag = open_bag(bag_path)
    except BagError as e:
        raise SystemExit(f"mobi sonar figure: {e}")
    topic = next((t for t in bag.topics if t.lstrip("/") == "sonar/scan"), None)
    if topic is None:
        raise SystemExit(f"mobi sonar figure: {bag_path}: no sonar/scan topic in the bag "
                         f"(topics: {', '.join(sorted(bag.topics)) or 'none'})")
    scans = [deserialize_message(data, SonarScan) for _, _, data in bag.messages([topic])]
    if not scans:
        raise SystemExit(f"mobi sonar figure: {bag_path}: sonar/scan has no messages")
    try:
        return scans[index], len(scans)
    except IndexError:
        raise SystemExit(f"mobi sonar figure: {bag_path}: --index {index} but the bag has {len(scans)} scans")


def _probe(domain):
    from mobi_common.testing import Probe

    if domain is not None:
        os.environ["ROS_DOMAIN_ID"] = str(domain)
    return Probe(f"mobi_sonar_cli_{os.getpid()}", use_sim_time=False)


def _live(domain, timeout: float):
    from mobi_common.node_util import LATCHED_QOS
    from mobi_interfaces.msg import SonarScan

    with _probe(domain) as probe:
        probe.subscribe("sonar/scan", SonarScan, LATCHED_QOS)
        try:
            return probe.wait_for(lambda: probe.last("sonar/scan"), timeout, "a latched sonar/scan")
        except TimeoutError:
            raise SystemExit(f"mobi sonar figure --live: no sonar/scan within {timeout:g} s "
                             f"(is a stack with the sonar node running on this domain? has it scanned?)")


def _scan(args) -> int:
    from rclpy.action import ActionClient

    from mobi_interfaces.action import RotationalScan

    with _probe(args.domain) as probe:
        client = probe.in_spin(lambda: ActionClient(probe.node, RotationalScan, "sonar/rotational_scan"))
        try:
            probe.wait_for(client.server_is_ready, args.timeout, "sonar/rotational_scan")
        except TimeoutError:
            print(f"mobi sonar scan: no sonar/rotational_scan server within {args.timeout:g} s", file=sys.stderr)
            return 1
        goal = RotationalScan.Goal(step_angle=math.radians(args.step_deg), steps=args.steps,
                                   readings_per_step=args.reads, frame_id=args.frame)
        t0 = time.monotonic()
        handle = probe.wait_for_future(probe.in_spin(lambda: client.send_goal_async(
            goal, feedback_callback=lambda fb: print(f"\r[sonar] step {fb.feedback.step}/{fb.feedback.steps}, "
                                                     f"{fb.feedback.readings} readings", end="", flush=True))),
            args.timeout, "the goal accepted")
        if not handle.accepted:
            print("mobi sonar scan: the goal was refused (a scan is running?)", file=sys.stderr)
            return 1
        res = probe.wait_for_future(probe.in_spin(handle.get_result_async), args.timeout, "the scan").result
        print()
        if not res.success:
            print(f"mobi sonar scan: failed: {res.message}", file=sys.stderr)
            return 1
        print(f"[sonar] {res.message} in {time.monotonic() - t0:.1f} s wall")
        _draw(res.scan, Path(args.out), f"Rotational scan {res.scan.header.frame_id}")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mobi sonar", description="Sonar scans and their interpretation (paper Fig 7).")
    sub = p.add_subparsers(dest="verb", required=True)
    f = sub.add_parser("figure", help="draw a scan from a bag or from the running stack")
    src = f.add_mutually_exclusive_group(required=True)
    src.add_argument("--bag", help="a bag directory or .mcap file with sonar/scan")
    src.add_argument("--live", action="store_true", help="the running stack's latest sonar/scan")
    f.add_argument("--index", type=int, default=-1, help="which scan of the bag (default: the last)")
    f.add_argument("--out", default="sonar_scan.png", help="PNG to write")
    f.add_argument("--domain", type=int, default=None, help="ROS_DOMAIN_ID (default: the environment's)")
    f.add_argument("--timeout", type=float, default=30.0, help="wait for a live scan this long [s]")
    s = sub.add_parser("scan", help="have the running stack make a rotational scan, then draw it")
    s.add_argument("--steps", type=int, default=72)
    s.add_argument("--step-deg", type=float, default=5.0)
    s.add_argument("--reads", type=int, default=5, help="readings per sensor per step")
    s.add_argument("--frame", default="", help="name of the scan frame")
    s.add_argument("--out", default="sonar_scan.png")
    s.add_argument("--domain", type=int, default=None)
    s.add_argument("--timeout", type=float, default=600.0)
    args = p.parse_args(argv)
    if args.verb == "scan":
        return _scan(args)
    if args.bag:
        msg, n = _from_bag(args.bag, args.index)
        _draw(msg, Path(args.out), f"Scan {msg.header.frame_id} ({args.index % n + 1} of {n} in the bag)")
    else:
        msg = _live(args.domain, args.timeout)
        _draw(msg, Path(args.out), f"Scan {msg.header.frame_id} (live)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

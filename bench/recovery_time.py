#!/usr/bin/env python3
"""Recovery time after kill -9, per offboard node, against its cold start in the same launch (issue 15).

One launch of the ``sim`` profile (``mobi launch sim --rate 0``, its own ROS domain, localhost-only
discovery, the viewer on free ports). A probe in this process (its own rclpy context, started
before the launch) watches the DDS graph and the viewer's ports; a node is *ready* when it serves
what its clients use, seen from the probe:

  stereo      the ``stereo/capture`` service available (std_srvs/Trigger client ready)
  sonar       the ``sonar/rotational_scan`` action server available
  bumpers     a ``bumpers/contacts`` publisher of the node matched with the probe's subscription
  worldmodel  the ``worldmodel/sense`` action server available
  planner     the ``planner/go_to`` action server available
  viewer      its Foxglove TCP port accepting and its status page answering HTTP 200

and the endpoints behind it (the service's reply writer, the action's goal-reply and status
writers, the contacts writer) have a DDS GID the probe has not seen before: the endpoints of a
SIGKILLed process linger in the graph until their lease runs out, so "available" alone could be
the dead process. The viewer's old sockets close with its process, which the bench waits for.

1. Baseline, per node: the cold start, from the launcher's ``started <node> (pid N)`` (launcher.log)
   to ready; every node starts at once, as in a demo.
2. Then per node in turn: SIGKILL its pid (run.yaml); (a) kill -> the launcher's restart (the new
   pid's ``started`` line), (b) kill -> ready again. The launcher restarts after its
   ``restart_delay`` (0.5 s in the profile), which (a) and (b) include.

Prints per node the cold start, the restart, the ready-again time and ready-again / cold start;
writes the figures to bench/out/recovery_time.json. ``--repeat N`` does N launches (each node is
killed once per launch: the profile allows 3 restarts) and reports min/median/max.

    .venv/bin/python bench/recovery_time.py [--nodes stereo,sonar,...] [--repeat N] [--out FILE]
"""
from __future__ import annotations

import argparse
import json
import os
import re
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from datetime import datetime
from pathlib import Path

TOP = Path(__file__).resolve().parents[1]
NODES = ["stereo", "sonar", "bumpers", "worldmodel", "planner", "viewer"]
_STARTED = re.compile(r"^(\S+) started (\S+) \(pid (\d+)\)", re.M)
_URL = re.compile(r"\b(ws|http)://[^\s:/]+:(\d+)")
POLL = 0.02          # graph / port polling interval [s]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def read(path: Path) -> str:
    try:
        return path.read_text(errors="replace")
    except OSError:
        return ""


def run_pids(run_dir: Path) -> dict:
    import yaml
    try:
        nodes = (yaml.safe_load(read(run_dir / "run.yaml")) or {}).get("nodes") or {}
    except yaml.YAMLError:       # never half-written (atomic rename), but be safe
        return {}
    return {n: int(r["pid"]) for n, r in nodes.items() if r.get("pid") and r.get("state") == "running"}


def started_at(run_dir: Path, node: str, not_pid: int | None = None, after: float = 0.0) -> tuple[int, float] | None:
    """(pid, wall time) of the launcher's first ``started <node> (pid N)`` line (launcher.log) with
    N != ``not_pid`` stamped at or after ``after``."""
    for m in _STARTED.finditer(read(run_dir / "launcher.log")):
        p, t = int(m.group(3)), datetime.fromisoformat(m.group(1)).timestamp()
        if m.group(2) == node and p != not_pid and t >= after:
            return p, t
    return None


def wait(pred, timeout: float, what: str):
    from benchutil import poll_until
    return poll_until(pred, timeout, what, POLL)


class Readiness:
    """The probe's view of each node: ``ready(node)`` -> True once it serves with endpoints new to the probe."""

    def __init__(self, domain: int, ws_port: int, http_port: int, run_dir: Path):
        from mobi_common.testing import Probe
        from rclpy.action import ActionClient
        from rclpy.event_handler import SubscriptionEventCallbacks
        from std_srvs.srv import Trigger
        from mobi_interfaces.action import GoTo, RotationalScan, Sense
        from mobi_interfaces.msg import ContactArray
        from mobi_bumpers import topics as bt

        self.probe = Probe("recovery_probe", domain_id=domain)
        self.node = self.probe.node
        self.run_dir = run_dir
        self.ports = {"ws": ws_port, "http": http_port}
        self.bumper_matches = 0
        self._lock = threading.Lock()

        def matched(info):
            with self._lock:
                self.bumper_matches = info.total_count

        def make():
            n = self.node
            self.clients = {
                "stereo": n.create_client(Trigger, "stereo/capture"),
                "sonar": ActionClient(n, RotationalScan, "sonar/rotational_scan"),
                "worldmodel": ActionClient(n, Sense, "worldmodel/sense"),
                "planner": ActionClient(n, GoTo, "planner/go_to"),
            }
            self.sub = n.create_subscription(ContactArray, bt.CONTACTS, lambda m: None, bt.CONTACTS_QOS,
                                             event_callbacks=SubscriptionEventCallbacks(matched=matched))
        self.probe.in_spin(make, what="the probe's clients")
        # (mangled topic, no_mangle) whose writers must be new: the endpoints a client talks to
        self.writers = {
            "stereo": [("rr/stereo/captureReply", True)],
            "sonar": [("rr/sonar/rotational_scan/_action/send_goalReply", True),
                      ("/sonar/rotational_scan/_action/status", False)],
            "worldmodel": [("rr/worldmodel/sense/_action/send_goalReply", True),
                           ("/worldmodel/sense/_action/status", False)],
            "planner": [("rr/planner/go_to/_action/send_goalReply", True),
                        ("/planner/go_to/_action/status", False)],
            "bumpers": [("/" + bt.CONTACTS, False)],
        }
        self.seen: dict[str, set] = {n: set() for n in NODES}   # every writer GID seen, per node
        self.matches_before = 0

    def close(self) -> None:
        self.probe.close()

    def gids(self, node: str) -> list[set]:
        out = []
        for topic, raw in self.writers[node]:
            infos = self.node.get_publishers_info_by_topic(topic, no_mangle=raw)
            out.append({tuple(i.endpoint_gid) for i in infos if i.node_name == node})
        return out

    def forget(self, node: str) -> None:
        """Before a kill: every writer GID seen so far belongs to the old process."""
        if node in self.writers:
            for g in self.gids(node):
                self.seen[node] |= g
        if node == "bumpers":
            with self._lock:
                self.matches_before = self.bumper_matches

    def stale_listed(self, node: str) -> bool:
        """Are writers of the killed process still in the graph (their lease not yet run out)?"""
        if node not in self.writers:
            return None          # the viewer: its sockets die with it
        return any(g & self.seen[node] for g in self.gids(node))

    def ready(self, node: str) -> bool:
        if node == "viewer":
            return self._viewer_ready()
        new = [g - self.seen[node] for g in self.gids(node)]
        if not all(new):
            return False
        if node == "bumpers":
            with self._lock:
                return self.bumper_matches > self.matches_before
        c = self.clients[node]
        return c.server_is_ready() if hasattr(c, "server_is_ready") else c.service_is_ready()

    def viewer_ports(self) -> dict:
        """The ports the viewer's latest start serves on: the configured ones, or those its log names
        (``port_fallback``: a port still taken is replaced by a free one)."""
        text = read(self.run_dir / "viewer.log")
        last = text.rfind("\n--- ")
        ports = dict(self.ports)
        for kind, port in _URL.findall(text[last:] if last >= 0 else text):
            ports[kind] = int(port)
        return ports

    def _viewer_ready(self) -> bool:
        p = self.viewer_ports()
        try:
            with socket.create_connection(("127.0.0.1", p["ws"]), timeout=1.0):
                pass
            with urllib.request.urlopen(f"http://127.0.0.1:{p['http']}/", timeout=2.0) as r:
                return r.status == 200
        except OSError:
            return False


def one_launch(i: int, repeat: int, nodes: list[str], timeout: float) -> dict:
    from mobi_common.testing import isolated_ros_env, pick_domain_id
    domain = pick_domain_id()
    ws, hp = free_port(), free_port()
    run_dir = Path(tempfile.mkdtemp(prefix="mobi-recovery-"))
    env = isolated_ros_env(domain)
    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE",
                                           "FASTRTPS_DEFAULT_PROFILES_FILE", "RMW_IMPLEMENTATION")})
    os.environ.pop("ROS_STATIC_PEERS", None)
    probe = Readiness(domain, ws, hp, run_dir)
    cmd = [sys.executable, "-m", "mobi_launch.cli", "launch", "sim", "--rate", "0", "--domain", str(domain),
           "--run-dir", str(run_dir), "--set", f"viewer.port={ws}", "--set", f"viewer.http_port={hp}"]
    print(f"[recovery] launch {i + 1}/{repeat}: {' '.join(cmd[3:])}", flush=True)
    proc = subprocess.Popen(cmd, cwd=TOP, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    lines: list[str] = []
    threading.Thread(target=lambda: [lines.append(ln) for ln in proc.stdout], daemon=True).start()
    rec = {"launch": i + 1, "domain": domain, "run_dir": str(run_dir), "load_before": os.getloadavg(),
           "cold_s": {}, "restart_s": {}, "ready_again_s": {}, "errors": []}
    try:
        # 1. cold start of every node at once
        pending = set(nodes)
        ready_at = {}
        deadline = time.monotonic() + timeout
        while pending:
            if proc.poll() is not None:
                raise RuntimeError(f"the launcher exited ({proc.returncode}) before every node was ready")
            for n in sorted(pending):
                if probe.ready(n):
                    ready_at[n] = time.time()
                    pending.discard(n)
            if pending and time.monotonic() > deadline:
                raise TimeoutError(f"not ready within {timeout:g} s of the launch: {', '.join(sorted(pending))}")
            time.sleep(POLL)
        for n in nodes:
            st = started_at(run_dir, n)
            rec["cold_s"][n] = ready_at[n] - st[1]
        print("[recovery]   cold start: " + ", ".join(f"{n} {rec['cold_s'][n]:.2f} s" for n in nodes), flush=True)
        # 2. kill -9 each node in turn
        for n in nodes:
            pid = wait(lambda: run_pids(run_dir).get(n), 30, f"a pid of {n} in run.yaml")
            probe.forget(n)
            t_kill = time.time()
            os.kill(pid, signal.SIGKILL)
            try:
                from mobi_launch.launcher import wait_pid_gone
                if not wait_pid_gone(pid, 10.0):
                    raise TimeoutError(f"pid {pid} still alive 10 s after SIGKILL")
                new = wait(lambda: started_at(run_dir, n, not_pid=pid, after=t_kill - 1.0), timeout, f"restart of {n}")
                rec["restart_s"][n] = new[1] - t_kill
                wait(lambda: probe.ready(n), timeout, f"{n} ready again")
                rec["ready_again_s"][n] = time.time() - t_kill
                stale = probe.stale_listed(n)
                rec.setdefault("dead_endpoints_still_listed", {})[n] = stale
                print(f"[recovery]   {n:10s}: SIGKILL pid {pid}; restarted {rec['restart_s'][n]:.2f} s (pid {new[0]}); "
                      f"ready again {rec['ready_again_s'][n]:.2f} s (cold start {rec['cold_s'][n]:.2f} s)"
                      + ("; the dead process's endpoints still listed" if stale else ""), flush=True)
            except TimeoutError as e:
                rec["errors"].append(f"{n}: {e}")
                print(f"[recovery]   {n:10s}: SIGKILL pid {pid}; {e}", flush=True)
    except (TimeoutError, RuntimeError) as e:
        rec["errors"].append(str(e))
        print(f"[recovery] launch {i + 1}: {e}\n[recovery] the launcher's last lines:\n" + "".join(lines[-25:]),
              file=sys.stderr, flush=True)
    finally:
        rec["load_after"] = os.getloadavg()
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(60)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(10)
        probe.close()
    return rec


def stats(xs: list[float]) -> dict | None:
    xs = [x for x in xs if x is not None]
    if not xs:
        return None
    return {"min": min(xs), "median": statistics.median(xs), "max": max(xs), "n": len(xs)}


def cell(s: dict | None, repeat: int) -> str:
    if s is None:
        return "-"
    if repeat == 1 or s["n"] == 1:
        return f"{s['median']:.2f}"
    return f"{s['min']:.2f}/{s['median']:.2f}/{s['max']:.2f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--nodes", default=",".join(NODES), help=f"comma list (default {','.join(NODES)})")
    ap.add_argument("--repeat", type=int, default=1, help="launches (each kills every node once); default 1")
    ap.add_argument("--timeout", type=float, default=180.0, help="bound of each wait [s, wall] (default 180)")
    ap.add_argument("--out", default=None, help="JSON file (default bench/out/recovery_time.json)")
    a = ap.parse_args(argv)
    nodes = [n.strip() for n in a.nodes.split(",") if n.strip()]
    bad = [n for n in nodes if n not in NODES]
    if bad or not nodes:
        ap.error(f"--nodes: not an offboard node of the sim profile: {', '.join(bad) or '(none given)'} "
                 f"(choose from {', '.join(NODES)})")
    if len(set(nodes)) != len(nodes):
        ap.error("--nodes: a node is named twice")
    if a.repeat < 1:
        ap.error(f"--repeat: must be at least 1, not {a.repeat}")
    os.environ.setdefault("AMENT_PREFIX_PATH", os.environ.get("VIRTUAL_ENV") or sys.prefix)
    print(f"[recovery] {a.repeat} launch(es) of the sim profile; kill -9 in turn: {', '.join(nodes)}; "
          f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}", flush=True)
    runs = [one_launch(i, a.repeat, nodes, a.timeout) for i in range(a.repeat)]
    summary = {}
    for n in nodes:
        cold = [r["cold_s"].get(n) for r in runs]
        again = [r["ready_again_s"].get(n) for r in runs]
        summary[n] = {"cold_s": stats(cold), "restart_s": stats([r["restart_s"].get(n) for r in runs]),
                      "ready_again_s": stats(again),
                      "ratio": stats([b / c if b is not None and c else None for b, c in zip(again, cold)])}
    how = "" if a.repeat == 1 else f" (min/median/max of {a.repeat} launches)"
    print(f"\nrecovery after kill -9, per node{how}; ratio = ready again / cold start of the same launch")
    print(f"{'node':10s} {'cold start s':>16s} {'restart s':>16s} {'ready again s':>16s} {'ratio':>16s}")
    for n in nodes:
        s = summary[n]
        print(f"{n:10s} {cell(s['cold_s'], a.repeat):>16s} {cell(s['restart_s'], a.repeat):>16s} "
              f"{cell(s['ready_again_s'], a.repeat):>16s} {cell(s['ratio'], a.repeat):>16s}")
    out = Path(a.out) if a.out else TOP / "bench" / "out" / "recovery_time.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"bench": "recovery_time", "nodes": nodes, "repeat": a.repeat,
                               "cores": os.cpu_count(), "summary": summary, "runs": runs}, indent=1))
    errors = [e for r in runs for e in r["errors"]]
    if errors:
        print(f"\n{len(errors)} measurement(s) missing: " + "; ".join(errors), file=sys.stderr)
    print(f"[recovery] figures in {out}")
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())

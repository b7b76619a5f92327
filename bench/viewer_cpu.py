#!/usr/bin/env python3
"""Viewer CPU per sim second at the demo's rates, as a fraction of the simulator's (issue 14).

Runs the demo's stack: ``mobi launch sim --rate 0`` (the sim profile in lockstep, every stream at
the demo's rates; the robot at rest) or, with ``--demo``, ``mobi demo`` itself (the mission to
office_105, no bag), and, in the same run, reads the CPU time (user + system, every thread: /proc/<pid>/stat) of the
``viewer`` and the ``sim`` processes and the run's clock (the viewer's /state.json ``clock_ns``)
over two windows of the mission:

  1. nobody watching (the viewer samples its inputs and feeds nothing);
  2. watched: a Foxglove client subscribed to every channel and the status page's event stream
     read, as a user with both open would.

Prints, per window, CPU seconds per sim second of each process and the viewer's as a fraction
of the simulator's (the baseline measured in the same run). The run is stopped after the
windows (SIGINT), or (``--demo --full``) the demo runs to its end.

    python bench/viewer_cpu.py [--window 30] [--demo [--full]]
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import yaml

TICK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` (all its threads)."""
    with open(f"/proc/{pid}/stat") as f:
        rest = f.read().rsplit(")", 1)[1].split()
    return (int(rest[11]) + int(rest[12])) / TICK


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait(pred, timeout: float, what: str, poll: float = 0.2):
    from benchutil import poll_until
    return poll_until(pred, timeout, what, poll)


def pids(run_dir: Path) -> dict:
    try:
        nodes = (yaml.safe_load((run_dir / "run.yaml").read_text()) or {}).get("nodes") or {}
    except (OSError, yaml.YAMLError):
        return {}
    return {n: int(r["pid"]) for n, r in nodes.items() if r.get("pid")}


def clock_ns(page: str) -> int:
    with urllib.request.urlopen(page + "state.json", timeout=5) as r:
        return int(json.loads(r.read())["clock_ns"])


def window(name: str, seconds: float, page: str, viewer: int, sim: int) -> dict:
    c0, v0, s0, t0 = clock_ns(page), cpu_s(viewer), cpu_s(sim), time.monotonic()
    time.sleep(seconds)
    c1, v1, s1, t1 = clock_ns(page), cpu_s(viewer), cpu_s(sim), time.monotonic()
    sim_s = (c1 - c0) * 1e-9
    r = {"window": name, "wall_s": t1 - t0, "sim_s": sim_s, "viewer_cpu_s": v1 - v0, "sim_cpu_s": s1 - s0}
    r["viewer_per_sim_s"] = r["viewer_cpu_s"] / sim_s if sim_s > 0 else float("nan")
    r["sim_per_sim_s"] = r["sim_cpu_s"] / sim_s if sim_s > 0 else float("nan")
    r["fraction"] = r["viewer_cpu_s"] / r["sim_cpu_s"] if r["sim_cpu_s"] > 0 else float("nan")
    print(f"[bench] {name:9s}: {sim_s:6.1f} sim s in {r['wall_s']:5.1f} wall s; CPU per sim s: viewer "
          f"{r['viewer_per_sim_s'] * 1000:6.1f} ms, sim {r['sim_per_sim_s'] * 1000:6.1f} ms; "
          f"viewer / sim = {r['fraction']:.3f}", flush=True)
    return r


class Watchers:
    """A Foxglove client subscribed to every channel and a reader of the page's event stream."""

    def __init__(self, ws: str, page: str):
        from mobi_viewer.fgclient import FoxgloveClient
        self.stop = threading.Event()
        self.messages = 0
        self.events = 0
        self.fg = FoxgloveClient(ws)
        t_end = time.monotonic() + 2.0
        while time.monotonic() < t_end:
            self.fg.recv(t_end - time.monotonic())
        self.fg.subscribe(sorted(self.fg.by_topic))
        self.threads = [threading.Thread(target=self._fox, daemon=True),
                        threading.Thread(target=self._sse, args=(page,), daemon=True)]
        for t in self.threads:
            t.start()

    def _fox(self) -> None:
        while not self.stop.is_set():
            fr = self.fg.recv(0.5)
            if fr and fr[0] == "message":
                self.messages += 1

    def _sse(self, page: str) -> None:
        with urllib.request.urlopen(page + "events", timeout=10) as r:
            while not self.stop.is_set():
                line = r.readline()
                if not line:
                    return
                if line.startswith(b"event:"):
                    self.events += 1

    def close(self) -> None:
        self.stop.set()
        for t in self.threads:
            t.join(5)
        self.fg.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--window", type=float, default=30.0, help="wall seconds of each window")
    ap.add_argument("--demo", action="store_true", help="measure during `mobi demo` (the mission) instead")
    ap.add_argument("--full", action="store_true", help="with --demo: let the demo run to its end after the windows")
    ap.add_argument("--out", default=None, help="JSON file for the figures (default bench/out/viewer_cpu.json)")
    a = ap.parse_args()
    top = Path(__file__).resolve().parents[1]
    wsp, hp = free_port(), free_port()
    run_dir = Path(tempfile.mkdtemp(prefix="mobi-viewer-cpu-"))
    if a.demo:
        cmd = [sys.executable, "-m", "mobi_launch.cli", "demo", "--no-record", "--no-report"]
    else:
        from mobi_common.testing import pick_domain_id
        cmd = [sys.executable, "-m", "mobi_launch.cli", "launch", "sim", "--rate", "0", "--domain", str(pick_domain_id())]
    cmd += ["--run-dir", str(run_dir), "--set", f"viewer.port={wsp}", "--set", f"viewer.http_port={hp}"]
    print(f"[bench] {' '.join(cmd[1:])}", flush=True)
    demo = subprocess.Popen(cmd, cwd=top, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    lines: list[str] = []
    threading.Thread(target=lambda: [lines.append(ln) for ln in demo.stdout], daemon=True).start()
    page, ws = f"http://127.0.0.1:{hp}/", f"ws://127.0.0.1:{wsp}"
    results = []
    try:
        p = wait(lambda: (lambda d: d if {"viewer", "sim"} <= set(d) else None)(pids(run_dir)), 120, "viewer and sim pids")
        wait(lambda: any(f"http://127.0.0.1:{hp}/" in ln for ln in lines), 120, "the viewer's URLs")
        wait(lambda: clock_ns(page) > 2_000_000_000, 120, "the mission under way (2 s of the run's clock)")
        results.append(window("unwatched", a.window, page, p["viewer"], p["sim"]))
        w = Watchers(ws, page)
        try:
            results.append(window("watched", a.window, page, p["viewer"], p["sim"]))
        finally:
            w.close()
        print(f"[bench] watched window: {w.messages} Foxglove messages, {w.events} page events "
              f"({w.messages / a.window:.0f} and {w.events / a.window:.1f} per wall s)", flush=True)
        if a.full and a.demo:
            demo.wait(1200)
    except Exception:
        print("[bench] the demo's last lines:\n" + "".join(lines[-25:]), file=sys.stderr)
        raise
    finally:
        if demo.poll() is None:
            os.killpg(demo.pid, signal.SIGINT)
            try:
                demo.wait(60)
            except subprocess.TimeoutExpired:
                os.killpg(demo.pid, signal.SIGKILL)
                demo.wait(10)
    out = Path(a.out) if a.out else top / "bench" / "out" / "viewer_cpu.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"results": results, "run_dir": str(run_dir)}, indent=1))
    print(f"[bench] figures in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

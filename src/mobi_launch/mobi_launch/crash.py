"""`mobi experiment crash`: the mission with one offboard node killed (SIGKILL) part-way.

For each node named (default: every offboard node of the ``sim`` profile) the main job runs as
``mobi demo`` does (same launcher, same defaults, its own run directory); once the planner has
logged ``--after`` stops sensed, and ``--delay`` wall seconds later, the node's process gets
SIGKILL. The launcher restarts it (``restart: on-failure``); the world model restores its snapshot;
the planner senses again when the world model died mid-sense; the demo sends the task again when the
planner died (docs/worldmodel.md, docs/planner.md, docs/demo.md).

Per run it records the outcome, the goal-pose error, the frames of the final map against the merges
the world model logged (every merge in the map = no frame lost), and the wall time from the kill to
the restarted process. Output: ``<out>/metrics.json``, ``<out>/crash.png``, one run directory per node.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from datetime import datetime
from pathlib import Path
from typing import List, Optional

import yaml

from .missions import parse_demo

NODES = ["stereo", "sonar", "bumpers", "worldmodel", "planner", "viewer"]
_SENSED = re.compile(r"\]: sensed \(")
_MERGED = re.compile(r"^\[INFO\] .*\]: sense (F_\d+): \d+ views", re.M)
_STAMP = re.compile(r"^(\S+) started (\S+) \(pid (\d+)\)", re.M)


def _read(path: Path) -> str:
    try:
        return path.read_text(errors="replace")
    except OSError:
        return ""


def _pid(run_dir: Path, node: str) -> Optional[int]:
    try:
        return int(yaml.safe_load((run_dir / "run.yaml").read_text())["nodes"][node]["pid"])
    except (OSError, KeyError, TypeError, ValueError, yaml.YAMLError):
        return None


def run_one(node: str, seed: int, out: Path, after: int, delay: float, timeout: float) -> dict:
    run_dir = out / f"{node}-seed{seed}"
    cmd = [sys.executable, "-m", "mobi_launch.cli", "demo", "--seed", str(seed), "--run-dir", str(run_dir),
           "--no-report", "--timeout", str(timeout)]
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1)
    lines: List[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stdout.readline, "")), daemon=True)
    reader.start()
    killed = {"pid": None, "t": None}
    stop = threading.Event()

    def killer():
        while not stop.is_set() and proc.poll() is None:
            if len(_SENSED.findall(_read(run_dir / "planner.log"))) >= after:
                if stop.wait(delay):
                    return
                pid = _pid(run_dir, node)
                if pid:
                    try:
                        os.kill(pid, signal.SIGKILL)
                        killed["pid"], killed["t"] = pid, time.time()
                        print(f"[crash] {node}: SIGKILL pid {pid} after {after} stops sensed", flush=True)
                    except ProcessLookupError:
                        pass
                return
            stop.wait(0.2)
    k = threading.Thread(target=killer, daemon=True)
    k.start()
    try:
        code = proc.wait(timeout + 120)
    except subprocess.TimeoutExpired:
        proc.kill()
        code = proc.wait()
    stop.set()
    reader.join(5)
    text = "".join(lines)
    (out / f"{node}-seed{seed}.log").write_text(text)
    r = analyse(node, run_dir, text, killed["pid"], killed["t"])
    r.update({"seed": seed, "exit_code": code, "wall_s": time.monotonic() - t0})
    return r


def analyse(node: str, run_dir: Path, text: str, killed_pid: Optional[int], killed_t: Optional[float]) -> dict:
    """One run's record from the demo's stdout and the run directory's logs."""
    r = parse_demo(text)
    restart_s = None
    if killed_t is not None:
        for m in _STAMP.finditer(_read(run_dir / "launcher.log")):
            if m.group(2) == node and int(m.group(3)) != killed_pid:
                try:
                    ts = datetime.fromisoformat(m.group(1)).timestamp()
                except ValueError:
                    continue
                if ts >= killed_t - 1.0:
                    restart_s = ts - killed_t
                    break
    merged = sorted(set(_MERGED.findall(_read(run_dir / "worldmodel.log"))), key=lambda n: int(n[2:]))
    frames = (r.get("stops") or {}).get("frames")
    return {"node": node, "outcome": r["outcome"], "message": r["message"],
            "goal_err_cm": r["goal_err_cm"], "filtered_err_cm": r["filtered_err_cm"], "frames": frames,
            "merged_frames_logged": len(merged), "frames_missing": (None if frames is None else len(merged) - frames),
            "killed_pid": killed_pid, "kill_to_restart_s": restart_s, "run_dir": str(run_dir)}


def figure(runs: List[dict], out: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.6))
    names = [r["node"] for r in runs]
    err = [r["goal_err_cm"] if r["goal_err_cm"] is not None else 0.0 for r in runs]
    col = ["tab:green" if r["outcome"] == "ARRIVED" else "tab:red" for r in runs]
    a.bar(names, err, color=col)
    a.set_ylabel("final pose to the goal pose [cm]")
    a.set_title("mission with the node killed (green: arrived)")
    rs = [r["kill_to_restart_s"] or 0.0 for r in runs]
    b.bar(names, rs, color="tab:blue")
    b.set_ylabel("SIGKILL to the restarted process [s, wall]")
    b.set_title("recovery")
    for ax in (a, b):
        ax.tick_params(axis="x", rotation=30)
    fig.tight_layout()
    path = out / "crash.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: Optional[List[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="mobi experiment crash", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--nodes", default=",".join(NODES), help=f"comma list (default {','.join(NODES)})")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--after", type=int, default=2, help="kill once the planner sensed this many stops (default 2)")
    ap.add_argument("--delay", type=float, default=3.0, help="then this many wall seconds later (default 3)")
    ap.add_argument("--timeout", type=float, default=900.0, help="per mission [s, wall]")
    ap.add_argument("--out", default=None, help="output directory (default runs/experiment-crash-<time>)")
    args = ap.parse_args(argv)
    nodes = [n.strip() for n in args.nodes.split(",") if n.strip()]
    bad = [n for n in nodes if n not in NODES]
    if bad:
        ap.error(f"--nodes: not an offboard node of the sim profile: {', '.join(bad)} (choose from {', '.join(NODES)})")
    out = Path(args.out or Path("runs") / time.strftime("experiment-crash-%Y%m%d-%H%M%S")).resolve()
    out.mkdir(parents=True, exist_ok=True)
    print(f"[experiment] crash: {len(nodes)} missions ({', '.join(nodes)}), seed {args.seed}; writing to {out}",
          flush=True)
    runs = []
    for i, n in enumerate(nodes):
        r = run_one(n, args.seed, out, args.after, args.delay, args.timeout)
        runs.append(r)
        print(f"[experiment] {i + 1}/{len(nodes)} {n}: {r['outcome']} goal {r['goal_err_cm']} cm, frames {r['frames']} "
              f"(merges logged {r['merged_frames_logged']}), restarted after {r['kill_to_restart_s']} s, "
              f"wall {r['wall_s']:.0f} s", flush=True)
    ok = [r for r in runs if r["outcome"] == "ARRIVED" and r["frames_missing"] == 0 and r["killed_pid"]]
    metrics = {"experiment": "crash", "seed": args.seed, "after": args.after, "delay": args.delay, "runs": runs,
               "completed_with_no_frame_missing": len(ok), "of": len(runs)}
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    fig = figure(runs, out)
    print(f"[experiment] {len(ok)} of {len(runs)} missions completed with every merged frame in the map; "
          f"metrics {out / 'metrics.json'}, figure {fig}", flush=True)
    return 0 if len(ok) == len(runs) else 1


if __name__ == "__main__":
    sys.exit(main())

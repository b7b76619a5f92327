"""`mobi experiment missions`: the paper's mission (``mobi demo``) over worlds, goals, seeds and modes,
with the hierarchical map scored against the simulator's truth (docs/missions.md).

For each (world, goal, seed, mode) the demo runs as a subprocess, recording, in its own run directory
under OUT (``OUT/<world>/<goal>/seed<N>-<mode>``); two progress lines are printed per run as it goes:
one when its stack is up and the mission starts (the demo's ``go_to`` line), one when it ends.
Its stdout gives the outcome, the final goal-pose error, the filtered and odometry errors to the
truth, the e-stop; its ``planner.log`` the closed doors sensed (``replan: <door> is closed``) and the
replans; its bag the hierarchy score (the last ``/worldmodel/map`` against the world's halls and
doors in map, the robot's true path from ``/sim/ground_truth``: mobi_worldmodel.hierarchy_eval).

Modes: ``merge`` (the demo as it is: stop, sense, merge) and ``odometry`` (the demo with
``--no-merge``: odometry and the sketch alone). Goals default to every room of the world behind at
least one open door. A world is a name (src/mobi_sim/worlds/<name>.yaml) or a path; the planner gets
the shipped plan src/mobi_planner/plans/<name>.yaml when there is one, else the launcher drafts one.

Writes ``OUT/metrics.json`` (every run and a summary per world and mode), ``OUT/missions.png``
(success rate and final goal error per world, merge against odometry) and ``OUT/hierarchy.png``
(hall width / direction, door centre errors and door precision / recall against the bounds).
Exit code 0 when it ran: the numbers are the result.

    mobi experiment missions [--worlds default_hallway,two_doors,t_junction] [--goals ROOM,...]
                             [--seeds 1-10] [--modes merge,odometry] [--out DIR]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Dict, List, Optional

from mobi_bag.report_metrics import nees_band

from .demo import GO_TO_LINE

TOP = Path(__file__).resolve().parents[3]
WORLDS_DIR = TOP / "src" / "mobi_sim" / "worlds"
PLANS_DIR = TOP / "src" / "mobi_planner" / "plans"
DEFAULT_WORLDS = "default_hallway,two_doors,t_junction"
MODES = ("merge", "odometry")
#: the issue's bounds for the hierarchy (figure lines, ``within_bounds`` in the summary)
BOUNDS = {"hall_width_cm": 2.0, "hall_direction_deg": 0.5, "door_centre_cm": 5.0, "door_precision": 0.9,
          "door_recall": 0.9}
WITHIN_CM = 10.0

_NUM = r"[-+]?\d+(?:\.\d+)?"
_POSE = rf"\(\s*({_NUM}),\s*({_NUM}),\s*({_NUM}) deg\)"
_RE = {
    "outcome": re.compile(r"^\[demo\] (ARRIVED|FAILED): (.*)$", re.M),
    "route": re.compile(r"^\[demo\] route taken \(building level\): (.*)$", re.M),
    "truth": re.compile(rf"^\[demo\] truth\s+{_POSE} in map", re.M),
    "odometry": re.compile(rf"^\[demo\] odometry alone\s+{_POSE}\s+error to truth\s+({_NUM}) cm,\s*({_NUM}) deg", re.M),
    "filtered": re.compile(rf"^\[demo\] filtered\s+{_POSE}\s+error to truth\s+({_NUM}) cm,\s*({_NUM}) deg", re.M),
    "stops": re.compile(r"^\[demo\] stops sensed and merged: (\d+) frames \((\d+) merges\), (\d+) points, (\d+) seen "
                        r"from more than one stop; (\d+) walls, (\d+) halls, (\d+) doors found", re.M),
    "goal": re.compile(rf"^\[demo\] final pose to (\S+)'s goal pose \((.*)\): ({_NUM}) cm, ({_NUM}) deg \(truth\)", re.M),
    "estop": re.compile(r"^\[demo\] e-stop active at the end: (.*)$", re.M),
    "problem": re.compile(r"^\[demo\] (gave up: .*|the launcher exited early.*|the launcher stopped during.*|"
                          r"the planner refused.*|\(no goal-pose error: .*\))$", re.M),
}
_CLOSED = re.compile(r"replan: (\S+) is closed")
_REPLAN = re.compile(r"replan(?: \d+)?: ")


# ------------------------------------------------------------------------------------ parsing
def parse_demo(stdout: str) -> dict:
    """The demo's report (its stdout) -> a dict; missing lines give None."""
    r: dict = {"outcome": None, "message": None, "route": [], "truth": None, "odometry": None,
               "odometry_err_cm": None, "odometry_err_deg": None, "filtered": None, "filtered_err_cm": None,
               "filtered_err_deg": None, "stops": None, "goal_err_cm": None, "goal_err_deg": None,
               "estop": None, "problems": []}
    m = _RE["outcome"].search(stdout)
    if m:
        r["outcome"], r["message"] = m.group(1), m.group(2).strip()
    m = _RE["route"].search(stdout)
    if m and m.group(1).strip() != "-":
        r["route"] = [s.strip() for s in m.group(1).split("->")]
    m = _RE["truth"].search(stdout)
    if m:
        r["truth"] = [float(m.group(1)), float(m.group(2)), float(m.group(3))]
    for k in ("odometry", "filtered"):
        m = _RE[k].search(stdout)
        if m:
            r[k] = [float(m.group(i)) for i in (1, 2, 3)]
            r[f"{k}_err_cm"], r[f"{k}_err_deg"] = float(m.group(4)), float(m.group(5))
    m = _RE["stops"].search(stdout)
    if m:
        r["stops"] = dict(zip(("frames", "merges", "points", "multi_view_points", "walls", "halls", "doors"),
                              (int(g) for g in m.groups())))
    m = _RE["goal"].search(stdout)
    if m:
        r["goal_err_cm"], r["goal_err_deg"] = float(m.group(3)), float(m.group(4))
        r["goal_pose"] = m.group(2)
    m = _RE["estop"].search(stdout)
    if m:
        r["estop"] = m.group(1).strip()
    r["problems"] = [p.strip() for p in _RE["problem"].findall(stdout)]
    return r


def parse_planner_log(text: str) -> dict:
    """Closed doors sensed (``replan: <door> is closed``, in order, once each) and the replans logged."""
    closed: List[str] = []
    for d in _CLOSED.findall(text):
        if d not in closed:
            closed.append(d)
    return {"closed_doors_sensed": closed, "replans": len(_REPLAN.findall(text))}


def parse_seeds(text: str) -> List[int]:
    from mobi_launch.experiment import parse_seeds as ps
    return ps(text)


# ------------------------------------------------------------------------------------ worlds
def world_path(name: str) -> Path:
    p = Path(name).expanduser()
    if p.suffix in (".yaml", ".yml") or p.exists():
        if not p.exists():
            raise ValueError(f"world {name!r}: no such file")
        return p.resolve()
    q = WORLDS_DIR / f"{name}.yaml"
    if not q.exists():
        known = ", ".join(sorted(x.stem for x in WORLDS_DIR.glob("*.yaml")))
        raise ValueError(f"world {name!r}: not a file and not one of the shipped worlds ({known})")
    return q


def world_label(path: Path) -> str:
    return path.stem


def plan_for(path: Path) -> Optional[Path]:
    """The shipped plan of a shipped world (plans/<name>.yaml), else None (the launcher drafts one)."""
    q = PLANS_DIR / f"{path.stem}.yaml"
    return q if path.parent.resolve() == WORLDS_DIR.resolve() and q.exists() else None


def open_goals(world) -> List[str]:
    """Rooms behind at least one open door, in the world file's order of doors."""
    out: List[str] = []
    for d in world.doors:
        if d.get("state") == "open" and d.get("leads_to") and d["leads_to"] not in out:
            out.append(d["leads_to"])
    return out


# ------------------------------------------------------------------------------------ bag
def read_bag(bag_dir: Path):
    """(the last /worldmodel/map or None, the true path [(x, y, theta)] in the world frame)."""
    from rclpy.serialization import deserialize_message
    from mobi_bag.storage import open_bag
    from mobi_interfaces.msg import WorldModel
    from nav_msgs.msg import Odometry

    last, path = None, []
    for topic, _t, data in open_bag(bag_dir).messages(["/worldmodel/map", "/sim/ground_truth"]):
        if topic == "/worldmodel/map":
            last = data
        else:
            p = deserialize_message(data, Odometry).pose.pose
            path.append((p.position.x, p.position.y, 2.0 * math.atan2(p.orientation.z, p.orientation.w)))
    return (deserialize_message(last, WorldModel) if last is not None else None), path


def hierarchy_score(bag_dir: Path, world) -> Optional[dict]:
    """The hierarchy score of a run's bag, or {"error": why}."""
    import numpy as np
    from mobi_common import se2
    from mobi_worldmodel.hierarchy_eval import jsonable, score, truth_hierarchy

    if not (bag_dir / "metadata.yaml").exists() and not any(bag_dir.glob("*.mcap")):
        return {"error": f"no bag in {bag_dir}"}
    try:
        wm, path = read_bag(bag_dir)
    except Exception as e:                      # a damaged bag must not stop the experiment
        return {"error": f"{type(e).__name__}: {e}"}
    if not path:
        return {"error": "no /sim/ground_truth in the bag"}
    start = np.array(path[0])
    truth = truth_hierarchy(world, start)
    path_map = se2.compose(se2.inverse(start), np.array(path))[:, :2]
    s = score(wm.objects if wm is not None else [], truth, path_map)
    s["map_message"] = wm is not None
    return jsonable(s)


# ------------------------------------------------------------------------------------ runs
def run_dir_for(out: Path, world: str, goal: str, seed: int, mode: str) -> Path:
    d = out / world / goal / f"seed{seed}-{mode}"
    k = 2
    base = d
    while d.exists():                          # never record into an old run's bag
        d = base.with_name(f"{base.name}-{k}")
        k += 1
    return d


def demo_command(world: Path, goal: str, seed: int, mode: str, run_dir: Path) -> List[str]:
    cmd = [sys.executable, "-m", "mobi_launch.cli", "demo", "--world", str(world), "--goal", goal,
           "--seed", str(seed), "--run-dir", str(run_dir)]
    plan = plan_for(world)
    if plan is not None:
        cmd += ["--plan", str(plan)]
    if mode == "odometry":
        cmd.append("--no-merge")
    return cmd


def frame_nees(run_dir: Path) -> List[float]:
    """The NEES of every merged frame's pose against the truth (3 dof), from the run's report
    (mobi report: ``stops[].truth_error``); [] without one."""
    try:
        m = json.loads((run_dir / "report" / "metrics.json").read_text())
    except (OSError, ValueError):
        return []
    return [s["truth_error"]["nees"] for s in m.get("stops", [])
            if (s.get("truth_error") or {}).get("nees") is not None]


def analyse_run(run_dir: Path, stdout: str, exit_code: int, world, meta: dict) -> dict:
    """One run's record from its stdout, its planner.log and its bag."""
    demo = parse_demo(stdout)
    log = run_dir / "planner.log"
    planner = parse_planner_log(log.read_text(errors="replace")) if log.exists() else \
        {"closed_doors_sensed": [], "replans": 0, "missing": True}
    hier = hierarchy_score(run_dir / "bag", world)
    return {**meta, "frame_nees": frame_nees(run_dir), "exit": exit_code, "success": exit_code == 0 and demo["outcome"] == "ARRIVED",
            "outcome": demo["outcome"], "message": demo["message"], "route": demo["route"],
            "goal_err_cm": demo["goal_err_cm"], "goal_err_deg": demo["goal_err_deg"],
            "filtered_err_cm": demo["filtered_err_cm"], "filtered_err_deg": demo["filtered_err_deg"],
            "odometry_err_cm": demo["odometry_err_cm"], "odometry_err_deg": demo["odometry_err_deg"],
            "estop": demo["estop"] is not None, "estop_reason": demo["estop"], "stops": demo["stops"],
            "problems": demo["problems"], "closed_doors_sensed": planner["closed_doors_sensed"],
            "replans": planner["replans"], "hierarchy": hier, "run_dir": str(run_dir)}


def run_one(world_file: Path, world, goal: str, seed: int, mode: str, out: Path, timeout: float) -> dict:
    label = world_label(world_file)
    run_dir = run_dir_for(out, label, goal, seed, mode)
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    cmd = demo_command(world_file, goal, seed, mode, run_dir)
    t = time.monotonic()
    from .launcher import child_preexec
    # the demo gets SIGTERM should the experiment die (it then stops its stack)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, bufsize=1,
                            preexec_fn=lambda p=os.getpid(): child_preexec(p))
    out_lines: List[str] = []
    err_lines: List[str] = []

    def pump(stream, sink: List[str], relay: bool) -> None:
        for line in stream:
            sink.append(line)
            if relay and line.startswith(GO_TO_LINE):   # the stack is up and the mission starts
                print(f"[experiment] {label} {goal} seed {seed} {mode}: go_to {line[len(GO_TO_LINE):].rstrip()}"
                      f" (stack up after {time.monotonic() - t:.0f} s)", flush=True)
    pumps = [threading.Thread(target=pump, args=(proc.stdout, out_lines, True), daemon=True),
             threading.Thread(target=pump, args=(proc.stderr, err_lines, False), daemon=True)]
    for th in pumps:
        th.start()

    def collected() -> tuple:
        for th in pumps:                       # the pipes close when the demo exits
            th.join(30.0)
        return "".join(out_lines), "".join(err_lines)

    def stop_demo() -> tuple:                  # the demo stops its launcher on SIGINT
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=90)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        return collected()
    try:
        proc.wait(timeout=timeout)
        stdout, stderr = collected()
    except subprocess.TimeoutExpired:
        stdout, stderr = stop_demo()
        stderr += f"\n[experiment] killed after {timeout:.0f} s\n"
    except KeyboardInterrupt:                  # Ctrl-C, or SIGTERM/SIGHUP (terminate_as_interrupt)
        print(f"[experiment] interrupted: stopping the demo of {label} {goal} seed {seed}", flush=True)
        stop_demo()
        raise
    wall = time.monotonic() - t
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "demo.log").write_text(stdout + ("\n--- stderr\n" + stderr if stderr else ""))
    meta = {"world": label, "world_file": str(world_file), "goal": goal, "seed": seed, "mode": mode,
            "plan": str(plan_for(world_file) or run_dir / "plan.yaml"), "command": cmd}
    rec = analyse_run(run_dir, stdout, proc.returncode, world, meta)
    rec["wall_s"] = round(wall, 1)
    return rec


def progress_line(i: int, n: int, r: dict) -> str:
    s = f"[experiment] {i}/{n} {r['world']} {r['goal']} seed {r['seed']} {r['mode']}: "
    s += "ARRIVED" if r["success"] else f"FAILED (exit {r['exit']}{': ' + r['message'] if r['message'] else ''}" \
                                        f"{'; ' + '; '.join(r['problems']) if r['problems'] else ''})"
    if r["goal_err_cm"] is not None:
        s += f" {r['goal_err_cm']:.1f} cm from the goal (truth)"
    if r["filtered_err_cm"] is not None:
        s += f", filtered {r['filtered_err_cm']:.1f} cm"
    if r["odometry_err_cm"] is not None:
        s += f", odometry {r['odometry_err_cm']:.1f} cm from the truth"
    s += f", {r['replans']} replans"
    if r["closed_doors_sensed"]:
        s += f" ({', '.join(r['closed_doors_sensed'])} closed)"
    h = (r.get("hierarchy") or {}).get("summary")
    if h and r["mode"] == "merge":
        parts = []
        if h["hall_width_err_cm_max"] is not None:
            parts.append(f"halls {h['halls_found']}/{h['halls_passed']}: width {h['hall_width_err_cm_max']:.1f} cm, "
                         f"direction {h['hall_direction_err_deg_max']:.2f} deg")
        else:
            parts.append(f"halls {h['halls_found']}/{h['halls_passed']}")
        if h["door_recall"] is not None:
            parts.append(f"doors P {_f(h['door_precision'], '.2f')} R {h['door_recall']:.2f}"
                         + (f" centre {h['door_centre_err_cm_max']:.1f} cm" if h["door_centre_err_cm_max"] is not None else ""))
        s += "; " + ", ".join(parts)
    elif r.get("hierarchy", {}).get("error"):
        s += f"; no hierarchy score ({r['hierarchy']['error']})"
    if r["estop"]:
        s += "; e-stop at the end"
    return s + f" [{r['wall_s']:.0f} s]"


def _f(x, fmt):
    return "-" if x is None else format(x, fmt)


# ------------------------------------------------------------------------------------ summary
def _stats(xs):
    xs = [x for x in xs if x is not None]
    if not xs:
        return {"n": 0, "mean": None, "max": None}
    return {"n": len(xs), "mean": sum(xs) / len(xs), "max": max(xs)}


def summarize(runs: List[dict]) -> Dict[str, Dict[str, dict]]:
    """Per world, per mode: success, goal error, within 10 cm, e-stops, hierarchy errors."""
    out: Dict[str, Dict[str, dict]] = {}
    for r in runs:
        out.setdefault(r["world"], {}).setdefault(r["mode"], []).append(r)
    summary: Dict[str, Dict[str, dict]] = {}
    for world, by_mode in out.items():
        summary[world] = {}
        for mode, rs in by_mode.items():
            n = len(rs)
            ok = [r for r in rs if r["success"]]
            goal = [r["goal_err_cm"] for r in ok if r["goal_err_cm"] is not None]
            hs = [(r.get("hierarchy") or {}).get("summary") or {} for r in rs]
            hw = [h.get("hall_width_err_cm_max") for h in hs]
            hd = [h.get("hall_direction_err_deg_max") for h in hs]
            dc = [h.get("door_centre_err_cm_max") for h in hs]
            dcm = [h.get("door_centre_err_cm_mean") for h in hs]
            dp = [h.get("door_precision") for h in hs]
            dr = [h.get("door_recall") for h in hs]
            sa = [h.get("door_state_accuracy") for h in hs]
            s = {"runs": n, "success": len(ok), "success_rate": len(ok) / n if n else None,
                 "goal_err_cm": _stats(goal),
                 "within_10cm": sum(1 for g in goal if g <= WITHIN_CM) / n if n else None,
                 "filtered_err_cm": _stats([r["filtered_err_cm"] for r in rs]),
                 "odometry_err_cm": _stats([r["odometry_err_cm"] for r in rs]),
                 "estops": sum(1 for r in rs if r["estop"]),
                 "closed_doors_sensed": sum(len(r["closed_doors_sensed"]) for r in rs),
                 "replans": sum(r["replans"] for r in rs),
                 "hall_width_err_cm": _stats(hw), "hall_direction_err_deg": _stats(hd),
                 "halls_passed": sum(h.get("halls_passed", 0) for h in hs),
                 "halls_found": sum(h.get("halls_found", 0) for h in hs),
                 "door_precision": _stats(dp), "door_recall": _stats(dr),
                 "door_centre_err_cm": {"mean": _stats(dcm)["mean"], "max": _stats(dc)["max"],
                                        "n": sum(h.get("door_true_positives", 0) for h in hs)},
                 "door_state_accuracy": _stats(sa),
                 "wall_s": _stats([r["wall_s"] for r in rs])}
            ne = [v for r in rs for v in r.get("frame_nees") or []]
            s["frame_nees"] = {"mean": sum(ne) / len(ne) if ne else None, "frames": len(ne),
                               "band_95": list(nees_band(3, len(ne))) if ne else None}
            s["within_bounds"] = {
                "hall_width": s["hall_width_err_cm"]["max"] is not None and s["hall_width_err_cm"]["max"] <= BOUNDS["hall_width_cm"],
                "hall_direction": s["hall_direction_err_deg"]["max"] is not None
                and s["hall_direction_err_deg"]["max"] <= BOUNDS["hall_direction_deg"],
                "door_centre": s["door_centre_err_cm"]["max"] is not None and s["door_centre_err_cm"]["max"] <= BOUNDS["door_centre_cm"],
                "door_precision": s["door_precision"]["n"] > 0 and min(x for x in dp if x is not None) >= BOUNDS["door_precision"],
                "door_recall": s["door_recall"]["n"] > 0 and min(x for x in dr if x is not None) >= BOUNDS["door_recall"],
            }
            summary[world][mode] = s
    return summary


# ------------------------------------------------------------------------------------ figures
def figures(runs: List[dict], summary: dict, out: Path) -> List[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    worlds = list(summary)
    modes = [m for m in MODES if any(m in summary[w] for w in worlds)]
    colours = {"merge": "tab:blue", "odometry": "tab:orange"}
    paths = []

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2))
    x = np.arange(len(worlds))
    wdt = 0.8 / max(1, len(modes))
    for k, m in enumerate(modes):
        rates = [summary[w].get(m, {}).get("success_rate") for w in worlds]
        ax.bar(x + (k - (len(modes) - 1) / 2) * wdt, [r if r is not None else 0 for r in rates], wdt,
               color=colours.get(m), label=m)
        for i, w in enumerate(worlds):
            g = [r["goal_err_cm"] for r in runs if r["world"] == w and r["mode"] == m and r["success"]
                 and r["goal_err_cm"] is not None]
            xs = np.full(len(g), i + (k - (len(modes) - 1) / 2) * wdt)
            bx.plot(xs, g, "o", color=colours.get(m), alpha=0.7, label=m if i == 0 else None)
            if g:
                bx.plot([xs[0] - wdt / 3, xs[0] + wdt / 3], [np.mean(g)] * 2, "-", color="k", lw=1.5)
    for a in (ax, bx):
        a.set_xticks(x)
        a.set_xticklabels(worlds)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate")
    ax.set_title("missions arrived")
    ax.legend()
    bx.axhline(WITHIN_CM, color="0.5", ls="--", label=f"{WITHIN_CM:g} cm")
    bx.set_ylabel("final pose to the goal pose [cm] (truth)")
    bx.set_title("final goal error (arrived runs; bar: mean)")
    bx.set_yscale("symlog", linthresh=10.0)    # linear to 10 cm, logarithmic beyond (missed goals)
    bx.set_ylim(bottom=0, top=max([12.0] + [1.2 * r["goal_err_cm"] for r in runs if r["success"]
                                              and r["goal_err_cm"] is not None]))
    if bx.get_legend_handles_labels()[0]:
        bx.legend()
    fig.tight_layout()
    p = out / "missions.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)

    merge_runs = [r for r in runs if (r.get("hierarchy") or {}).get("summary")]
    fig, axs = plt.subplots(1, 4, figsize=(15, 4.0))
    panels = [("hall width error [cm]", lambda h: [abs(r["width_err_cm"]) for r in h["halls"] if r["passed"] and r["found"]],
               BOUNDS["hall_width_cm"], "≤"),
              ("hall direction error [deg]",
               lambda h: [abs(r["direction_err_deg"]) for r in h["halls"] if r["passed"] and r["found"]],
               BOUNDS["hall_direction_deg"], "≤"),
              ("door centre error [cm]", lambda h: [r["centre_err_cm"] for r in h["doors"] if r.get("centre_err_cm") is not None
                                                     and r["passed"]], BOUNDS["door_centre_cm"], "≤"),
              ("door precision / recall", None, BOUNDS["door_precision"], "≥")]
    for a, (title, get, bound, rel) in zip(axs, panels):
        for i, w in enumerate(worlds):
            for k, m in enumerate(modes):
                rs = [r for r in merge_runs if r["world"] == w and r["mode"] == m]
                off = i + (k - (len(modes) - 1) / 2) * wdt
                if get is not None:
                    v = [e for r in rs for e in get(r["hierarchy"])]
                    a.plot(np.full(len(v), off), v, "o", color=colours.get(m), alpha=0.6,
                           label=m if i == 0 else None)
                else:
                    pr = [r["hierarchy"]["summary"]["door_precision"] for r in rs]
                    rc = [r["hierarchy"]["summary"]["door_recall"] for r in rs]
                    pr = [v for v in pr if v is not None]
                    rc = [v for v in rc if v is not None]
                    a.plot(np.full(len(pr), off - 0.06), pr, "^", color=colours.get(m), alpha=0.6,
                           label=f"precision ({m})" if i == 0 else None)
                    a.plot(np.full(len(rc), off + 0.06), rc, "v", color=colours.get(m), alpha=0.6, mfc="none",
                           label=f"recall ({m})" if i == 0 else None)
        a.axhline(bound, color="r", ls="--", label=f"bound {rel} {bound:g}")
        a.set_xticks(np.arange(len(worlds)))
        a.set_xticklabels(worlds, fontsize=8)
        a.set_title(title, fontsize=10)
        if get is None:
            a.set_ylim(-0.05, 1.05)
        else:
            a.set_ylim(bottom=0)
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=7)
    fig.suptitle("the hierarchical map against the truth (halls passed, doors within 2 m of the path)", fontsize=10)
    fig.tight_layout()
    p = out / "hierarchy.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths


# ------------------------------------------------------------------------------------ main
def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mobi experiment missions", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--worlds", default=DEFAULT_WORLDS, help=f"comma list of world names or files (default {DEFAULT_WORLDS})")
    ap.add_argument("--goals", default=None,
                    help="comma list of rooms (default: every room behind an open door, per world; a goal a world "
                         "does not have is skipped for it)")
    ap.add_argument("--seeds", default="1-10", help="seeds: N, N-M or a comma list (default 1-10)")
    ap.add_argument("--modes", default="merge,odometry", help="comma list of merge, odometry (default both)")
    ap.add_argument("--out", default=None, help="output directory (default runs/experiment-missions-<time>)")
    ap.add_argument("--timeout", type=float, default=1200.0, help="wall-clock limit per run [s] (default 1200)")
    return ap


def write_outputs(runs: List[dict], out: Path, config: dict) -> dict:
    summary = summarize(runs)
    metrics = {"experiment": "missions", **config, "bounds": BOUNDS, "summary": summary, "runs": runs}
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, default=str))
    return metrics


def main(argv: Optional[List[str]] = None) -> int:
    ap = parser()
    args = ap.parse_args(argv)
    from mobi_sim.world import load_world

    try:
        seeds = parse_seeds(args.seeds)
        worlds = [world_path(w.strip()) for w in args.worlds.split(",") if w.strip()]
    except ValueError as e:
        ap.error(str(e))
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    bad = [m for m in modes if m not in MODES]
    if bad or not modes:
        ap.error(f"--modes {args.modes!r}: expected a comma list of {', '.join(MODES)}")
    out = Path(args.out or Path("runs") / time.strftime("experiment-missions-%Y%m%d-%H%M%S")).resolve()
    out.mkdir(parents=True, exist_ok=True)
    jobs = []
    loaded = {}
    for wf in worlds:
        try:
            world = load_world(wf)
        except Exception as e:
            ap.error(f"world {wf}: {e}")
        loaded[wf] = world
        rooms = set(world.rooms)
        if args.goals:
            goals = [g.strip() for g in args.goals.split(",") if g.strip()]
            skipped = [g for g in goals if g not in rooms]
            if skipped:
                print(f"[experiment] {wf.stem}: no room {', '.join(skipped)}: skipped there", flush=True)
            goals = [g for g in goals if g in rooms]
        else:
            goals = open_goals(world)
        for g in goals:
            for seed in seeds:
                for m in modes:
                    jobs.append((wf, g, seed, m))
    config = {"worlds": [str(w) for w in worlds], "goals": args.goals, "seeds": seeds, "modes": modes,
              "out": str(out)}
    print(f"[experiment] missions: {len(jobs)} runs ({', '.join(w.stem for w in worlds)}; seeds {seeds}; "
          f"modes {', '.join(modes)}); writing to {out}", flush=True)
    runs: List[dict] = []
    t0 = time.monotonic()
    from .launcher import terminate_as_interrupt
    try:
        with terminate_as_interrupt():         # SIGTERM stops the running demo too, as Ctrl-C does
            for i, (wf, g, seed, m) in enumerate(jobs):
                r = run_one(wf, loaded[wf], g, seed, m, out, args.timeout)
                runs.append(r)
                print(progress_line(i + 1, len(jobs), r), flush=True)
                write_outputs(runs, out, config)   # partial results survive an interrupted experiment
    except KeyboardInterrupt as e:
        print(f"[experiment] {str(e) or 'interrupted'}: {len(runs)} of {len(jobs)} runs written to {out}", flush=True)
        return 130
    config["wall_s"] = round(time.monotonic() - t0, 1)
    metrics = write_outputs(runs, out, config)
    paths = figures(runs, metrics["summary"], out) if runs else []
    for w, by_mode in metrics["summary"].items():
        for m, s in by_mode.items():
            g = s["goal_err_cm"]
            print(f"[experiment] {w} {m}: {s['success']}/{s['runs']} arrived"
                  + (f", goal error mean {g['mean']:.1f} cm, max {g['max']:.1f} cm" if g["n"] else "")
                  + f", {100 * s['within_10cm']:.0f} % within {WITHIN_CM:g} cm, {s['estops']} e-stops"
                  + (f"; hall width max {s['hall_width_err_cm']['max']:.1f} cm, direction max "
                     f"{s['hall_direction_err_deg']['max']:.2f} deg" if s["hall_width_err_cm"]["n"] else "")
                  + (f"; doors precision mean {_f(s['door_precision']['mean'], '.2f')}, recall mean "
                     f"{_f(s['door_recall']['mean'], '.2f')}, centre error max {_f(s['door_centre_err_cm']['max'], '.1f')} cm"
                     if s["door_recall"]["n"] else ""), flush=True)
    print(f"[experiment] wrote {out / 'metrics.json'}" + (f", {', '.join(str(p) for p in paths)}" if paths else "")
          + f" in {time.monotonic() - t0:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

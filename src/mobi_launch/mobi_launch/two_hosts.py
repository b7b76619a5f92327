"""Two-host runs: the mission across a radio link with faults (docs/two_hosts.md).

:func:`run_mission` makes a link (:mod:`mobi_launch.netns`), sets its loss, starts
``mobi launch onboard`` in the robot namespace and ``mobi launch offboard`` in the offboard one
(each recording a bag of what it sees), and runs the demo's mission (``mobi demo --attach``) in the
offboard namespace, as the paper's VAX and Lisp machine talked to the robot over its link. It
returns the run's record: the demo's report (outcome, goal-pose error), the mission's sim and wall
time, the recorders' per-topic delivery (every reliable topic: lost and sequence gaps, on both
sides), the sim's lockstep note on the planner across the link, and the link's drop counters.
The link is always removed at the end.

``mobi experiment two_hosts`` (:func:`experiment_main`) runs it over seeds and loss levels and
writes ``metrics.json`` and ``two_hosts.png``; ``bench/link_loss.py`` runs it at 0, 10 and 30 %.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Callable, Dict, List, Optional

from . import netns

DEFAULT_GOAL = "office_105"
OFFBOARD_RECORD_EXCLUDE = r"^/stereo/(left|right)/image_raw$|^/sim/truth/"
#: not part of the delivery check: the simulator's evaluation streams (read by no robot node,
#: published on the robot side in bursts deeper than their history; its own recorder, with no link
#: in between, loses some of them too)
NOT_CHECKED = ("/sim/truth/",)
#: the reliable streams whose every sample matters, each published with a deep history (200-2000):
#: the lockstep ticks and answers, odometry, bumpers, sonar ranges, wheel commands, heartbeats, the
#: e-stop, the map, the pose, /tf, the route, the truth. (With depth 10-200 the heartbeat, answers,
#: pose, /tf and sonar ranges lost samples at a recorder on a loaded machine, even on its own side of
#: the link; node_util.STREAM_PUB_QOS.)
EVERY_SAMPLE = ("/wheels/state", "/odom", "/bumpers", "/wheels/command", "/base/estop", "/worldmodel/map",
                "/planner/route", "/sim/ground_truth", "/clock", "/sonar/range", "/base/heartbeat",
                "/lockstep/ack", "/worldmodel/pose", "/tf")
_LOCKSTEP_LINE = "lockstep:"


def unique_link_name(tag: str = "m") -> str:
    """A link name unique per run (namespaces are machine-wide: runs must never collide)."""
    return f"mobi{tag}{os.getpid() % 10000:04d}{uuid.uuid4().hex[:4]}"


def _stop(proc: Optional[subprocess.Popen], timeout: float = 60.0) -> None:
    """SIGINT to a launcher's process group (it stops its nodes), then SIGKILL if it hangs."""
    if proc is None or proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGINT)
    except ProcessLookupError:
        return
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait()


class TwoHosts:
    """A link and the two launchers on it; a context manager that always cleans up.

    ``onboard_args`` / ``offboard_args`` are extra ``mobi launch`` options (``--set``, ...)."""

    def __init__(self, out: Path, loss: float = 0.0, seed: int = 1, domain: int = 42, record: bool = True,
                 onboard_args: Optional[List[str]] = None, offboard_args: Optional[List[str]] = None,
                 link_name: Optional[str] = None, offboard: bool = True):
        self.with_offboard = offboard
        self.out = Path(out).resolve()
        self.loss, self.seed, self.domain, self.record = float(loss), int(seed), int(domain), record
        self.onboard_args = list(onboard_args or [])
        self.offboard_args = list(offboard_args or [])
        self.link = netns.link(link_name or unique_link_name(), str(self.out / "link"))
        self.procs: Dict[str, subprocess.Popen] = {}

    def run_dir(self, side: str) -> Path:
        return self.out / side

    def __enter__(self) -> "TwoHosts":
        self.out.mkdir(parents=True, exist_ok=True)
        from mobi_common import authority
        self.key_file = authority.write_key(self.out / "command.key")   # one key for both launchers
        auth = ["--authority-key", str(self.key_file)]
        self.link.up()
        try:
            self.link.set_loss(self.loss)
            py = [sys.executable, "-m", "mobi_launch.cli", "launch"]
            rec = ["--record"] if self.record else []
            self.start("onboard", "robot", py + ["onboard", "--rate", "0", "--run-dir", str(self.run_dir("robot")),
                                                 "--set", f"sim.seed={self.seed}", *rec, *auth, *self.onboard_args])
            if self.with_offboard:
                # the offboard recorder leaves out the images and the sim's truth streams: they would
                # cross the link a second time only to be recorded (the robot side records them)
                rec_off = rec + (["--record-exclude", OFFBOARD_RECORD_EXCLUDE] if rec else [])
                self.start("offboard", "offboard", py + ["offboard", "--run-dir", str(self.run_dir("offboard")),
                                                         *rec_off, *auth, *self.offboard_args])
        except BaseException:
            self.close()
            raise
        return self

    def start(self, key: str, side: str, argv: List[str], **kw) -> subprocess.Popen:
        log = open(self.out / f"{key}.out", "w")
        kw.setdefault("stdout", log)
        kw.setdefault("stderr", subprocess.STDOUT)
        p = self.link.popen(side, argv, self.domain, **kw)
        log.close()
        self.procs[key] = p
        return p

    def close(self) -> None:
        # the mission and the helpers first, then the robot side (so that its sim's lockstep note
        # is not about a planner that stopped first), then the offboard side
        for key in [k for k in self.procs if k not in ("onboard", "offboard")] + ["onboard", "offboard"]:
            _stop(self.procs.get(key))
        self.counters = self.link.counters() if self.link.exists() else {}
        self.link.down()

    def __exit__(self, *exc) -> None:
        self.close()

    def alive(self) -> Optional[str]:
        """None while both launchers run, else which one exited and how."""
        for key in ("onboard", "offboard"):
            p = self.procs.get(key)
            if p is None:
                continue
            if p.poll() is not None:
                return f"the {key} launcher exited with code {p.returncode}"
        return None


class LineReader:
    """Read a subprocess's stdout in a thread: every line with its monotonic arrival time; waiters
    are woken on each line (bounded, event-driven waits)."""

    def __init__(self, proc: subprocess.Popen, echo: Optional[Callable[[str], None]] = None):
        self.proc, self.echo = proc, echo
        self.lines: List[tuple] = []
        self.cond = threading.Condition()
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            with self.cond:
                self.lines.append((time.monotonic(), line))
                self.cond.notify_all()
            if self.echo:
                self.echo(line)
        with self.cond:
            self.cond.notify_all()

    def wait_for(self, pred: Callable[[str], bool], timeout: float) -> Optional[tuple]:
        """The first (time, line) with pred(line), waiting up to ``timeout``; None on timeout or EOF."""
        end = time.monotonic() + timeout
        i = 0
        with self.cond:
            while True:
                while i < len(self.lines):
                    if pred(self.lines[i][1]):
                        return self.lines[i]
                    i += 1
                left = end - time.monotonic()
                if left <= 0 or (not self.thread.is_alive() and i >= len(self.lines)):
                    return None
                self.cond.wait(left)

    def text(self) -> str:
        with self.cond:
            return "\n".join(ln for _, ln in self.lines)


# ------------------------------------------------------------------------------------ analysis
def recorder_summary(bag_dir: Path) -> Optional[dict]:
    """The recorder's per-topic summary (messages, lost, sequence gaps, reliability) from its bag."""
    import yaml

    meta = bag_dir / "metadata.yaml"
    if not meta.is_file():
        return None
    info = (yaml.safe_load(meta.read_text()) or {}).get("rosbag2_bagfile_information", {})
    raw = (info.get("custom_data") or {}).get("mobi_bag.record_summary")
    return json.loads(raw) if raw else None


def delivery(out: Path) -> dict:
    """Every reliable topic as each side's recorder got it: {side: {topic: {messages, lost, gaps}}},
    and ``undelivered``: the reliable topics with a message lost or a sequence gap on either side."""
    res: dict = {"sides": {}, "undelivered": [], "undelivered_every_sample": [], "reliable_topics": 0}
    names = set()
    for side in ("robot", "offboard"):
        s = recorder_summary(out / side / "bag")
        if s is None:
            res["sides"][side] = None
            res["undelivered"].append(f"{side}: no recorder summary in {out / side / 'bag'}")
            res["undelivered_every_sample"].append(res["undelivered"][-1])
            continue
        rel = {t: {"messages": v["messages"], "lost": v["lost"], "sequence_gaps": v["sequence_gaps"]}
               for t, v in s.items() if v.get("reliability") == "reliable" and not t.startswith(NOT_CHECKED)}
        res["sides"][side] = rel
        for t, v in rel.items():
            names.add(t)
            if v["lost"] or v["sequence_gaps"]:
                res["undelivered"].append(f"{side}: {t}: lost {v['lost']}, sequence gaps {v['sequence_gaps']}")
                if t in EVERY_SAMPLE:
                    res["undelivered_every_sample"].append(res["undelivered"][-1])
    res["reliable_topics"] = len(names)
    return res


def truth_motion(bag_dir: Path) -> dict:
    """From the robot side's bag: sim time of the first and last motion of the true pose, and the
    path length (the mission's sim time is last - first)."""
    from nav_msgs.msg import Odometry
    from rclpy.serialization import deserialize_message

    from mobi_bag.storage import open_bag

    prev, first, last, length = None, None, None, 0.0
    for _topic, _t, data in open_bag(bag_dir).messages(["/sim/ground_truth"]):
        m = deserialize_message(data, Odometry)
        p = m.pose.pose
        t = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
        q = (p.position.x, p.position.y, 2.0 * math.atan2(p.orientation.z, p.orientation.w))
        if prev is not None:
            d = math.hypot(q[0] - prev[0], q[1] - prev[1])
            dth = abs(math.atan2(math.sin(q[2] - prev[2]), math.cos(q[2] - prev[2])))
            if d > 1e-5 or dth > 1e-5:
                first = t if first is None else first
                last = t
                length += d
        prev = q
    return {"first_motion_s": first, "last_motion_s": last, "path_m": round(length, 3),
            "mission_sim_s": None if first is None else round(last - first, 2)}


def lockstep_note(out: Path) -> Optional[str]:
    """The sim's lockstep summary (waits and timeouts per participant) from the robot launcher's log."""
    log = out / "robot" / "launcher.log"
    if not log.is_file():
        return None
    notes = [ln.split(" ", 1)[-1] for ln in log.read_text(errors="replace").splitlines() if "]: lockstep:" in ln
             or " lockstep: " in ln]
    return notes[-1] if notes else None


# ------------------------------------------------------------------------------------ mission
def run_mission(out: Path, loss: float = 0.0, seed: int = 1, goal: str = DEFAULT_GOAL, timeout: float = 600.0,
                domain: int = 42, echo: Optional[Callable[[str], None]] = None, record: bool = True) -> dict:
    """One mission across the link at ``loss`` % (each way); the run's record (see the module)."""
    from .missions import parse_demo

    out = Path(out).resolve()
    t0 = time.monotonic()
    rec: dict = {"loss_pct": loss, "seed": seed, "goal": goal, "out": str(out)}
    demo_text, demo_exit = "", None
    with TwoHosts(out, loss=loss, seed=seed, domain=domain, record=record) as th:
        rec["link"] = th.link.name
        cmd = [sys.executable, "-m", "mobi_launch.demo", "--attach", "--goal", goal, "--seed", str(seed),
               "--run-dir", str(th.run_dir("offboard")), "--timeout", str(timeout)]
        if not record:
            cmd.append("--no-record")
        demo = th.start("demo", "offboard", cmd, stdout=subprocess.PIPE, text=True, bufsize=1)
        reader = LineReader(demo, echo=echo)
        end = time.monotonic() + timeout + 30.0
        while demo.poll() is None and time.monotonic() < end:
            why = th.alive()
            if why:
                rec.setdefault("problems", []).append(why)
                break
            reader.wait_for(lambda ln: False, min(2.0, max(0.1, end - time.monotonic())))
        if demo.poll() is None:
            rec.setdefault("problems", []).append(f"the mission did not end within {timeout + 30:.0f} s")
            _stop(demo, 30.0)
        demo.wait()
        reader.thread.join(timeout=10)
        demo_exit = demo.returncode
        demo_text = reader.text()
        sent = reader.wait_for(lambda ln: ln.startswith("[demo] go_to "), 0)
        done = reader.wait_for(lambda ln: ln.startswith("[demo] ARRIVED") or ln.startswith("[demo] FAILED"), 0)
        rec["mission_wall_s"] = round(done[0] - sent[0], 1) if sent and done else None
    rec["counters"] = getattr(th, "counters", {})
    (out / "demo.log").write_text(demo_text + "\n")
    d = parse_demo(demo_text)
    rec.update({"exit": demo_exit, "success": demo_exit == 0 and d["outcome"] == "ARRIVED",
                "outcome": d["outcome"], "message": d["message"], "goal_err_cm": d["goal_err_cm"],
                "goal_err_deg": d["goal_err_deg"], "filtered_err_cm": d["filtered_err_cm"],
                "odometry_err_cm": d["odometry_err_cm"], "route": d["route"]})
    rec.setdefault("problems", []).extend(d["problems"])
    try:
        rec.update(truth_motion(out / "robot" / "bag")) if record else None
    except Exception as e:                     # a damaged bag must not hide the outcome
        rec["problems"].append(f"truth from the robot bag: {type(e).__name__}: {e}")
    if record:
        rec["delivery"] = delivery(out)
    rec["lockstep"] = lockstep_note(out)
    rec["wall_s"] = round(time.monotonic() - t0, 1)
    (out / "run.json").write_text(json.dumps(rec, indent=2))
    return rec


def summary_line(r: dict) -> str:
    s = f"loss {r['loss_pct']:g} % seed {r['seed']}: " + ("ARRIVED" if r["success"] else
                                                          f"FAILED ({r.get('message') or '; '.join(r.get('problems') or [])})")
    if r.get("goal_err_cm") is not None:
        s += f", {r['goal_err_cm']:.1f} cm from the goal pose"
    if r.get("mission_sim_s") is not None:
        s += f", mission {r['mission_sim_s']:.1f} s sim"
    if r.get("mission_wall_s") is not None:
        s += f" / {r['mission_wall_s']:.0f} s wall"
    dl = r.get("delivery")
    if dl is not None:
        every = [t for t in EVERY_SAMPLE if any(t in (dl["sides"].get(sd) or {}) for sd in ("robot", "offboard"))]
        s += (f", {len(every)} every-sample streams delivered whole" if not dl["undelivered_every_sample"]
              else f", NOT delivered: {'; '.join(dl['undelivered_every_sample'][:4])}")
        s += (f", all {dl['reliable_topics']} reliable topics whole on both recorders" if not dl["undelivered"]
              else f"; other reliable topics a recorder missed samples of: {'; '.join(dl['undelivered'][:6])}")
    c = r.get("counters") or {}
    if c:
        s += f" (link dropped {c.get('loss_out', 0) + c.get('loss_in', 0)} packets)"
    return s


# ------------------------------------------------------------------------------------ experiment
def _figure(runs: List[dict], path: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    levels = sorted({r["loss_pct"] for r in runs})
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 4))
    for lv in levels:
        rs = [r for r in runs if r["loss_pct"] == lv]
        ok = [r for r in rs if r["success"]]
        ax.plot([lv] * len(ok), [r["mission_sim_s"] or float("nan") for r in ok], "o", color="tab:blue", alpha=0.7)
        ax.plot([lv] * len(ok), [r["mission_wall_s"] or float("nan") for r in ok], "s", color="tab:orange", alpha=0.7)
        bx.plot([lv] * len(ok), [r["goal_err_cm"] if r["goal_err_cm"] is not None else float("nan") for r in ok],
                "o", color="tab:green", alpha=0.7)
    ax.plot([], [], "o", color="tab:blue", label="sim time")
    ax.plot([], [], "s", color="tab:orange", label="wall time")
    ax.set_xlabel("packet loss on the link, each way [%]")
    ax.set_ylabel("mission time [s]")
    ax.legend()
    ax.set_title("two hosts: mission time")
    bx.set_xlabel("packet loss on the link, each way [%]")
    bx.set_ylabel("final pose to goal pose [cm] (truth)")
    bx.set_ylim(bottom=0)
    bx.set_title("goal-pose error; arrived: " + ", ".join(
        f"{sum(r['success'] for r in runs if r['loss_pct'] == lv)}/{sum(r['loss_pct'] == lv for r in runs)} at {lv:g} %"
        for lv in levels))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def summarize(runs: List[dict]) -> dict:
    out = {}
    for lv in sorted({r["loss_pct"] for r in runs}):
        rs = [r for r in runs if r["loss_pct"] == lv]
        ok = [r for r in rs if r["success"]]

        def stat(key):
            xs = [r[key] for r in ok if r.get(key) is not None]
            return {"min": min(xs), "max": max(xs), "mean": round(sum(xs) / len(xs), 2)} if xs else None
        out[f"{lv:g}"] = {"runs": len(rs), "arrived": len(ok),
                          "every_sample_streams_delivered": sum(1 for r in rs if r.get("delivery")
                                                                and not r["delivery"]["undelivered_every_sample"]),
                          "all_reliable_whole_on_recorders": sum(1 for r in rs if r.get("delivery")
                                                                 and not r["delivery"]["undelivered"]),
                          "mission_sim_s": stat("mission_sim_s"), "mission_wall_s": stat("mission_wall_s"),
                          "goal_err_cm": stat("goal_err_cm")}
    return out


def experiment_main(argv: Optional[List[str]] = None) -> int:
    from .missions import parse_seeds

    ap = argparse.ArgumentParser(prog="mobi experiment two_hosts", description=
                                 "The mission (planner/go_to, as mobi demo) across two network namespaces "
                                 "joined by a veth radio link with random packet loss (nftables), per seed "
                                 "and loss level; writes metrics.json and two_hosts.png (docs/two_hosts.md).")
    ap.add_argument("--seeds", default="1-5", help="seeds: N, N-M or a comma list (default 1-5)")
    ap.add_argument("--loss", default="30", help="loss levels [%%], comma list (default 30)")
    ap.add_argument("--goal", default=DEFAULT_GOAL)
    ap.add_argument("--timeout", type=float, default=900.0, help="wall-clock limit per mission [s]")
    ap.add_argument("--out", default=None, help="output directory (default runs/experiment-two_hosts-<time>)")
    args = ap.parse_args(argv)
    why = netns.available()
    if why:
        print(f"mobi experiment two_hosts: cannot run: {why}", file=sys.stderr)
        return 2
    try:
        seeds = parse_seeds(args.seeds)
        levels = [float(x) for x in args.loss.split(",") if x.strip()]
    except ValueError as e:
        ap.error(str(e))
    out = Path(args.out or Path("runs") / time.strftime("experiment-two_hosts-%Y%m%d-%H%M%S")).resolve()
    out.mkdir(parents=True, exist_ok=True)
    runs, t0, n = [], time.monotonic(), len(seeds) * len(levels)
    for lv in levels:
        for seed in seeds:
            print(f"[experiment] {len(runs) + 1}/{n}: loss {lv:g} % seed {seed} ...", flush=True)
            r = run_mission(out / f"loss{lv:g}" / f"seed{seed}", loss=lv, seed=seed, goal=args.goal,
                            timeout=args.timeout)
            runs.append(r)
            print(f"[experiment] {len(runs)}/{n}: {summary_line(r)} [{r['wall_s']:.0f} s]", flush=True)
            metrics = {"experiment": "two_hosts", "goal": args.goal, "seeds": seeds, "loss_pct": levels,
                       "summary": summarize(runs), "runs": runs, "wall_s": round(time.monotonic() - t0, 1)}
            (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    fig = _figure(runs, out / "two_hosts.png")
    for lv, s in metrics["summary"].items():
        print(f"[experiment] loss {lv} %: {s['arrived']}/{s['runs']} arrived, every-sample streams delivered whole in "
              f"{s['every_sample_streams_delivered']}/{s['runs']}, all reliable topics whole on both recorders in "
              f"{s['all_reliable_whole_on_recorders']}/{s['runs']}; mission sim s {s['mission_sim_s']}, wall s "
              f"{s['mission_wall_s']}; goal error cm {s['goal_err_cm']}")
    print(f"[experiment] metrics {out / 'metrics.json'}; figure {fig}")
    return 0

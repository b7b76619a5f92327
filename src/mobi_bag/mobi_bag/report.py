"""``mobi report BAG [--out DIR]``: a recorded run as the paper's figures, a report and its numbers.

Written from the bag alone (docs/report.md): ``report.md``, ``metrics.json`` and PNGs —
the route and the poses (odometry, filtered, the simulator's truth where the bag has it, labelled
truth: the report is an offline tool), the planned route, the sonar scans (Fig 7), the stereo
points with their full-covariance ellipses (Fig 9), the uncertainty before and after each merge
(Fig 10), the Fig 11 replica (points seen from one stop against points merged), the e-stops and
bumper contacts, and per-topic rates and losses.

The end-of-run numbers (truth, odometry alone and filtered, each against the truth; the map's
counts; the goal-pose error) are computed by :mod:`mobi_bag.report_metrics`, the same functions
``mobi demo`` prints them with. A damaged bag (a recording cut short) gives the report of its
readable part and says so. A path that cannot be read gives an error naming it (exit code 2).
"""
from __future__ import annotations

import argparse
import importlib
import json
import math
import re
import struct
import sys
import time
from array import array
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mobi_common import se2

from . import report_metrics as RM
from .storage import NS, Bag, BagError, open_bag
from .types import UnknownTypeError, normalize_type

__all__ = ["main", "make_report", "read_run", "RunData", "topic_stats", "EXIT_USAGE"]

EXIT_USAGE = 2
FORMAT = "mobi_report/1"

#: topics decoded (bag names without the leading slash) -> what they are for
DECODED = ("odom", "sim/ground_truth", "worldmodel/pose", "worldmodel/map", "worldmodel/map_to_odom",
           "planner/route", "sonar/scan", "stereo/verticals", "sim/truth/verticals", "bumpers",
           "bumpers/contacts", "base/estop", "rosout")


class ReportError(Exception):
    """A report that cannot be written; the message names the file and the problem."""


# ----------------------------------------------------------------------------------------------
# Reading


class Progress:
    """A progress bar on stderr: ``[report] reading BAG [####......] 42% 8,000/19,000 messages``.
    Redrawn at most every ``every`` seconds; shown only for bags of at least ``min_total`` messages."""

    def __init__(self, total: int, label: str, stream=None, every: float = 0.25, min_total: int = 2000):
        self.total, self.label = max(1, int(total)), label
        self.stream = sys.stderr if stream is None else stream
        self.every = every
        self.on = total >= min_total
        self.n = 0
        self._next = 0.0
        self.drawn = 0

    def step(self, k: int = 1) -> None:
        self.n += k
        if self.on:
            now = time.monotonic()
            if now >= self._next:
                self._next = now + self.every
                self._draw()

    def _draw(self, end: str = "") -> None:
        f = min(1.0, self.n / self.total)
        bar = "#" * int(30 * f) + "." * (30 - int(30 * f))
        self.stream.write(f"\r[report] {self.label} [{bar}] {100 * f:3.0f}% {self.n:,}/{self.total:,} messages{end}")
        self.stream.flush()
        self.drawn += 1

    def close(self) -> None:
        if self.on:
            self._draw("\n")


@dataclass
class Series:
    """A time series of poses: log times [ns], (N, 3) poses, (N, 3, 3) covariances, kept in flat
    typed arrays (8 bytes a number: an hour at 50 Hz is a few MB)."""

    t: array = field(default_factory=lambda: array("q"))
    pose: array = field(default_factory=lambda: array("d"))
    cov: array = field(default_factory=lambda: array("d"))
    stamp: array = field(default_factory=lambda: array("q"))    # header stamps [ns] (-1: none)

    def add(self, t: int, p, c, stamp: int = -1) -> None:
        self.t.append(t)
        self.pose.extend(p)
        self.cov.extend(np.asarray(c, float).reshape(-1))
        self.stamp.append(-1 if stamp is None else int(stamp))

    def stamps(self) -> np.ndarray:
        return np.asarray(self.stamp, dtype=np.int64)

    def arrays(self):
        return (np.asarray(self.t, dtype=np.int64), np.asarray(self.pose, float).reshape(-1, 3),
                np.asarray(self.cov, float).reshape(-1, 3, 3))

    def at(self, i: int) -> np.ndarray:
        """The i-th pose (negative: from the end)."""
        i = i % len(self.t)
        return np.asarray(self.pose[3 * i:3 * i + 3], float)

    def __len__(self) -> int:
        return len(self.t)


@dataclass
class TopicTimes:
    name: str
    type: str
    log: array = field(default_factory=lambda: array("q"))     # log times [ns]
    stamp: array = field(default_factory=lambda: array("q"))   # header stamps [ns] (when the type has one)


@dataclass
class RunData:
    """What the report needs from a bag, gathered in one pass."""

    bag: Bag
    odom: Series = field(default_factory=Series)
    truth: Series = field(default_factory=Series)
    filtered: Series = field(default_factory=Series)
    maps: list = field(default_factory=list)          # (t, WorldModel)
    m2o: list = field(default_factory=list)           # (t, (3,) map -> odom)
    routes: list = field(default_factory=list)        # (t, (k, 2) points in map)
    scans: list = field(default_factory=list)         # (t, SonarScan)
    verticals: list = field(default_factory=list)     # (t, VerticalEdgeArray)
    truth_verticals: dict = field(default_factory=dict)   # stamp [ns] -> VerticalEdgeArray (truth)
    bumpers: list = field(default_factory=list)       # (t, (12,) bool)
    contacts: list = field(default_factory=list)      # (t, ContactArray)
    estops: list = field(default_factory=list)        # (t, EStop)
    mission: list = field(default_factory=list)       # (t, planner's go_to outcome line from rosout)
    times: dict = field(default_factory=dict)         # topic -> TopicTimes
    undecodable: dict = field(default_factory=dict)   # topic -> count
    read_s: float = 0.0


def _cov3(c36) -> np.ndarray:
    return np.asarray(c36, float).reshape(6, 6)[np.ix_([0, 1, 5], [0, 1, 5])]


def _yaw(q) -> float:
    return se2.wrap(2.0 * math.atan2(q.z, q.w))


def _msg_class(msgtype: str):
    pkg, sub, name = normalize_type(msgtype).split("/")
    return getattr(importlib.import_module(f"{pkg}.{sub}"), name)


_STAMP = struct.Struct("<iI")
_STAMP_BE = struct.Struct(">iI")


def _stamped(msgdef: str) -> bool:
    """Does the type's first field carry a time (std_msgs/Header, or a Time first: Clock)?"""
    for ln in msgdef.splitlines():
        ln = ln.split("#", 1)[0].strip()
        if ln:
            return ln.split()[0] in ("std_msgs/Header", "Header", "builtin_interfaces/Time", "time")
    return False


def _cdr_stamp(data: bytes) -> int | None:
    """The first field's time [ns] straight from the CDR bytes (encapsulation header, then int32 sec
    and uint32 nanosec), without decoding the message."""
    if len(data) < 12:
        return None
    sec, nsec = (_STAMP if data[1] == 1 else _STAMP_BE).unpack_from(data, 4)
    return sec * NS + nsec


_U32 = struct.Struct("<I")
_POSE_COV = struct.Struct("<43d")        # position 3, orientation 4, covariance 36


def _skip_strings(b, off: int, n: int) -> int:
    for _ in range(n):
        off = (off + 3) & ~3
        off += 4 + _U32.unpack_from(b, off)[0]
    return off


def cdr_pose_cov(data: bytes, strings: int):
    """(x, y, yaw), 3x3 (x, y, yaw) covariance straight from the CDR bytes of a message laid out as
    a Header, ``strings - 1`` more strings, then a PoseWithCovariance: nav_msgs/Odometry
    (``strings=2``) and geometry_msgs/PoseWithCovarianceStamped (``strings=1``). Little-endian CDR
    only (ValueError otherwise); the same numbers rclpy's deserialisation gives (tested)."""
    if len(data) < 4 or data[1] != 1:
        raise ValueError("not little-endian CDR")
    b = memoryview(data)[4:]
    off = _skip_strings(b, 8, strings)
    off = (off + 7) & ~7
    v = _POSE_COV.unpack_from(b, off)
    yaw = 2.0 * math.atan2(v[5], v[6])
    pose = np.array([v[0], v[1], math.atan2(math.sin(yaw), math.cos(yaw))])
    c = np.array(v[7:43]).reshape(6, 6)[np.ix_([0, 1, 5], [0, 1, 5])]
    return pose, c


def cdr_bumpers(data: bytes) -> np.ndarray:
    """``pressed`` (12 bools) of a mobi_interfaces/BumperState straight from its CDR bytes."""
    if len(data) < 4 or data[1] != 1:
        raise ValueError("not little-endian CDR")
    b = memoryview(data)[4:]
    off = _skip_strings(b, 8, 1)
    if off + 12 > len(b):
        raise ValueError("BumperState too short")
    return np.frombuffer(b[off:off + 12], dtype=np.uint8).astype(bool)


#: types read straight from their CDR bytes (hot topics at 50 Hz): type -> (short topic kind, reader)
_FAST = {"nav_msgs/msg/Odometry": lambda d: cdr_pose_cov(d, 2),
         "geometry_msgs/msg/PoseWithCovarianceStamped": lambda d: cdr_pose_cov(d, 1),
         "mobi_interfaces/msg/BumperState": cdr_bumpers}


def read_run(bag: Bag, progress: Progress | None = None) -> RunData:
    """One pass over every readable message: timings of all topics, the decoded ones kept."""
    from rclpy.serialization import deserialize_message

    t0 = time.perf_counter()
    run = RunData(bag=bag)
    want, classes, stamped, fast = {}, {}, {}, {}
    for name, ti in bag.topics.items():
        short = name.lstrip("/")
        run.times[name] = TopicTimes(name, ti.type)
        stamped[name] = _stamped(ti.msgdef)
        if short in DECODED and short in ("odom", "sim/ground_truth", "worldmodel/pose", "bumpers") \
                and ti.type in _FAST:
            fast[name] = (short, _FAST[ti.type])
        if short in DECODED:
            try:
                classes[name] = _msg_class(ti.type)
                want[name] = short
            except (ImportError, AttributeError, ValueError, UnknownTypeError):
                run.undecodable[name] = ti.count
    for topic, t, data in bag.messages():
        tt = run.times[topic]
        tt.log.append(t)
        s = None
        if stamped[topic]:
            s = _cdr_stamp(data)
            if s is not None:
                tt.stamp.append(s)
        short = want.get(topic)
        if topic in fast:
            try:
                _keep_fast(run, fast[topic][0], t, fast[topic][1](data), s)
                short = None
            except (ValueError, struct.error):
                pass                              # big-endian or odd: decoded the ordinary way
        if short is not None:
            try:
                msg = deserialize_message(data, classes[topic])
                _keep(run, short, t, msg)
            except Exception:  # noqa: BLE001 - a damaged payload is counted, the rest is kept
                run.undecodable[topic] = run.undecodable.get(topic, 0) + 1
        if progress is not None:
            progress.step()
    if progress is not None:
        progress.close()
    run.read_s = time.perf_counter() - t0
    return run


def _keep_fast(run: RunData, short: str, t: int, v, stamp=None) -> None:
    if short == "bumpers":
        run.bumpers.append((t, v))
        return
    p, c = v
    if np.all(np.isfinite(p)):
        s = {"odom": run.odom, "sim/ground_truth": run.truth, "worldmodel/pose": run.filtered}[short]
        s.add(t, p, c, stamp)


def _keep(run: RunData, short: str, t: int, m) -> None:
    if short in ("odom", "sim/ground_truth", "worldmodel/pose"):
        s = {"odom": run.odom, "sim/ground_truth": run.truth, "worldmodel/pose": run.filtered}[short]
        p = RM.pose_of(m)
        c = _cov3(m.pose.covariance)
        if np.all(np.isfinite(p)):
            s.add(t, p, c, m.header.stamp.sec * NS + m.header.stamp.nanosec)
    elif short == "worldmodel/map":
        run.maps.append((t, m))
    elif short == "worldmodel/map_to_odom":
        tr = m.transform
        run.m2o.append((t, np.array([tr.translation.x, tr.translation.y, _yaw(tr.rotation)])))
    elif short == "planner/route":
        run.routes.append((t, np.array([[p.pose.position.x, p.pose.position.y] for p in m.poses]).reshape(-1, 2)))
    elif short == "sonar/scan":
        run.scans.append((t, m))
    elif short == "stereo/verticals":
        run.verticals.append((t, m))
    elif short == "sim/truth/verticals":
        run.truth_verticals[m.header.stamp.sec * NS + m.header.stamp.nanosec] = m
    elif short == "bumpers":
        run.bumpers.append((t, np.array(m.pressed, bool)))
    elif short == "bumpers/contacts":
        run.contacts.append((t, m))
    elif short == "base/estop":
        run.estops.append((t, m))
    elif short == "rosout":
        if m.name == "planner" and m.msg.startswith("go_to "):
            run.mission.append((t, m.msg))


# ----------------------------------------------------------------------------------------------
# Numbers


def topic_stats(name: str, type_: str, log_ns, stamp_ns=None) -> dict:
    """Count, mean rate, periods and gaps of one topic.

    Periods are taken from the header stamps when the type has them (the publisher's clock), else
    from the log times. A topic is *periodic* when it has at least 10 messages and 90 % of its
    periods are within 1.5x the median; then a gap is a period over 2.5x the median, and the
    messages lost in it are estimated as round(gap / median) - 1.
    """
    log = np.asarray(log_ns, dtype=np.int64)
    n = len(log)
    out = {"type": type_, "count": int(n), "rate_hz": 0.0, "first_s": None, "last_s": None,
           "period_source": None, "median_period_s": None, "max_gap_s": None, "periodic": False,
           "gaps": 0, "missing_estimate": 0, "stamps_backwards": 0, "stamps_repeated": 0}
    if n == 0:
        return out
    out["first_s"], out["last_s"] = log[0] / NS, log[-1] / NS
    if n >= 2 and log[-1] > log[0]:
        out["rate_hz"] = (n - 1) * NS / float(log[-1] - log[0])
    use_stamp = stamp_ns is not None and len(stamp_ns) == n and n >= 2 and np.any(np.asarray(stamp_ns) > 0)
    times = np.asarray(stamp_ns, dtype=np.int64) if use_stamp else log
    out["period_source"] = "header stamp" if use_stamp else "log time"
    if n < 2:
        return out
    d = np.diff(times).astype(float) / NS
    out["stamps_backwards"] = int(np.sum(d < 0)) if use_stamp else 0
    out["stamps_repeated"] = int(np.sum(d == 0)) if use_stamp else 0
    pos = d[d > 0]
    if len(pos) == 0:
        return out
    med = float(np.median(pos))
    out["median_period_s"] = med
    out["max_gap_s"] = float(pos.max())
    if n >= 10 and np.mean(pos <= 1.5 * med) >= 0.9:
        out["periodic"] = True
        big = pos[pos > 2.5 * med]
        out["gaps"] = int(len(big))
        out["missing_estimate"] = int(np.sum(np.round(big / med) - 1))
    return out


def _nearest(t_arr: np.ndarray, t: int) -> int:
    i = int(np.searchsorted(t_arr, t))
    if i >= len(t_arr):
        return len(t_arr) - 1
    if i > 0 and abs(t_arr[i - 1] - t) <= abs(t_arr[i] - t):
        return i - 1
    return i


def _frame_poses(wm) -> dict:
    """map -> F_i transforms of a WorldModel: name -> (pose (3,), cov (3, 3))."""
    return {tr.child: (np.array([tr.x, tr.y, tr.theta]), np.asarray(tr.covariance, float).reshape(3, 3))
            for tr in wm.transforms if tr.parent == wm.header.frame_id}


def _m2o_at(run: RunData, t: int):
    """The map -> odom published with (just before) the map message logged at ``t``."""
    best = None
    for tm, T in run.m2o:
        if tm <= t + NS // 2:
            best = T
    return best


def _m2o_for(run: RunData, t: int, X, op) -> "np.ndarray | None":
    """The map -> odom published with the map logged at ``t`` for its new frame at ``X`` (map): of
    those logged within 5 s of the map (a loaded recorder logs the two apart, in either order), the
    one that puts the frame on the odometry the robot drove, ⊖T ⊕ X (nearest sample); without
    odometry, the latest logged up to t + 0.5 s."""
    near = [T for tm, T in run.m2o if abs(tm - t) <= 5 * NS]
    if not near or not len(op):
        return _m2o_at(run, t)
    def miss(T):
        O = se2.compose(se2.inverse(T), X)
        return float(np.min(np.hypot(op[:, 0] - O[0], op[:, 1] - O[1]) + 0.3 * np.abs(se2.wrap(op[:, 2] - O[2]))))
    return min(near, key=miss)


def stops(run: RunData) -> list[dict]:
    """Per stop the pose uncertainty before the merge (the world model's odometry prediction, as it
    published it on worldmodel/pose just before the stop's sense) and after (the map's pose of the
    new frame), and odometry alone's at the same place."""
    out = []
    ft, fp, fc = run.filtered.arrays()
    ot, op, oc = run.odom.arrays()
    tt, tp, _ = run.truth.arrays()
    ost, tst = run.odom.stamps(), run.truth.stamps()
    prev_T = None
    prev_t = None
    seen: set = set()
    for t, wm in run.maps:
        frames = _frame_poses(wm)
        fresh = [n for n in wm.frames if n not in seen and n in frames]
        T = _m2o_for(run, t, frames[fresh[-1]][0], op) if fresh else _m2o_at(run, t)
        for name in wm.frames:
            if name in seen or name not in frames:
                continue
            seen.add(name)
            X, C = frames[name]
            rec = {"frame": name, "t_s": t / NS, "after": _sig(C), "after_pose": X.tolist(),
                   "after_cov": C.tolist(), "before": None, "before_pose": None, "before_cov": None,
                   "odometry": None}
            if T is not None:
                O = se2.compose(se2.inverse(T), X)           # the odometry pose the frame was made at
                if len(ot):
                    k = int(np.argmin(np.hypot(op[:, 0] - O[0], op[:, 1] - O[1])
                                      + 0.3 * np.abs(se2.wrap(op[:, 2] - O[2]))))
                    rec["odometry"] = _sig(oc[k])
                    if len(tt):                              # the truth when the frame was made:
                        # by header stamps (sim time; a loaded recorder logs the two streams apart)
                        if ost[k] >= 0 and len(tst) and tst[0] >= 0:
                            j = min(int(np.searchsorted(tst, ost[k])), len(tt) - 1)
                        else:
                            j = min(int(np.searchsorted(tt, ot[k])), len(tt) - 1)
                        rec["truth_error"] = RM.frame_error(X, C, RM.in_start_frame(tp[0], tp[j]))
                if prev_T is not None and len(ft):
                    prior = se2.compose(prev_T, O)
                    m = (ft > prev_t) & (ft <= t)
                    if np.any(m):
                        idx = np.nonzero(m)[0]
                        dist = np.hypot(fp[idx, 0] - prior[0], fp[idx, 1] - prior[1]) + 0.3 * np.abs(
                            se2.wrap(fp[idx, 2] - prior[2]))
                        j = idx[int(np.argmin(dist))]
                        if dist.min() < 0.01:
                            rec["before"] = _sig(fc[j])
                            rec["before_pose"] = fp[j].tolist()
                            rec["before_cov"] = fc[j].tolist()
            out.append(rec)
        if T is not None:
            prev_T, prev_t = T, t
    return out


def _sig(C) -> dict:
    C = np.asarray(C, float)
    d = np.sqrt(np.maximum(np.diag(C), 0.0))
    return {"sigma_x_cm": 100 * d[0], "sigma_y_cm": 100 * d[1], "sigma_theta_deg": math.degrees(d[2])}


def final_numbers(run: RunData) -> dict | None:
    """The demo's end-of-run numbers from the bag: truth at the start and the end, the last odometry,
    the filtered pose = the last map -> odom composed with the last odometry (what the planner
    reports as its final pose). Without truth (a real robot's bag): the poses, no errors."""
    if not len(run.odom):
        return None
    filt = None
    if run.maps and run.maps[-1][1].frames and run.m2o:
        filt = se2.compose(run.m2o[-1][1], run.odom.at(-1))
    if len(run.truth):
        out = RM.final_errors(run.truth.at(0), run.truth.at(-1), run.odom.at(-1), filt)
    else:
        def pose(p):
            return None if p is None else {"x": float(p[0]), "y": float(p[1]), "theta_deg": math.degrees(p[2]),
                                           "error": None}
        out = {"truth": None, "odometry": pose(run.odom.at(-1)), "filtered": pose(filt)}
    out["t_s"] = run.odom.t[-1] / NS
    return out


def _run_yaml_param(bag_path: Path, node: str, param: str) -> str | None:
    """A node's ``-p param:=value`` from the run.yaml beside the bag (the launcher's record)."""
    import yaml

    for cand in (bag_path.parent / "run.yaml", bag_path.parent.parent / "run.yaml"):
        if cand.is_file():
            try:
                doc = yaml.safe_load(cand.read_text(encoding="utf-8"))
                cmd = doc["nodes"][node]["command"]
            except Exception:  # noqa: BLE001 - run.yaml is optional; a bad one is ignored
                return None
            for a in cmd:
                if isinstance(a, str) and a.startswith(f"{param}:="):
                    return a.split(":=", 1)[1]
            return None
    return None


def mission_outcome(run: RunData) -> dict | None:
    if not run.mission:
        return None
    t, text = run.mission[-1]
    m = re.match(r"go_to (succeeded|failed): (.*)", text)
    if not m:
        return {"t_s": t / NS, "text": text, "success": None, "place": None}
    place = re.match(r"arrived at (\S+)", m.group(2))
    return {"t_s": t / NS, "text": m.group(2), "success": m.group(1) == "succeeded",
            "place": place.group(1) if place else None}


def compute_metrics(run: RunData, goal: str | None = None, world: str | None = None,
                    plan: str | None = None) -> dict:
    bag = run.bag
    files = []
    for f in bag.files:
        last = max((c.stop for c in f.chunks if c.counts), default=None)
        files.append({"path": str(f.path), "size": f.size, "chunks": len(f.chunks), "complete": f.complete,
                      "readable_end": f.readable_end, "readable_until_s": None if last is None else last / NS,
                      "problems": [{"offset": p.offset, "kind": p.kind, "what": p.what} for p in f.problems]})
    m = {"format": FORMAT,
         "bag": {"path": str(bag.path), "files": files, "messages": bag.message_count,
                 "start_s": None if bag.start is None else bag.start / NS,
                 "end_s": None if bag.end is None else bag.end / NS,
                 "duration_s": 0.0 if bag.start is None else (bag.end - bag.start) / NS,
                 "damaged": bag.damaged, "truncated": any(p.kind == "truncated" for p in bag.problems),
                 "complete": all(f.complete for f in bag.files) and not bag.damaged,
                 "problems": [str(p) for p in bag.problems], "notes": list(bag.notes)},
         "mission": mission_outcome(run)}
    m["final"] = final_numbers(run)
    m["map"] = RM.map_counts(run.maps[-1][1]) if run.maps else None
    m["goal"] = None
    outcome = m["mission"]
    goal = goal or (outcome or {}).get("place")
    if goal and m["final"] is not None and m["final"]["truth"] is not None:
        world = world or _run_yaml_param(bag.path, "sim", "world")
        plan = plan or _run_yaml_param(bag.path, "planner", "plan")
        true_now = RM.in_start_frame(run.truth.at(0), run.truth.at(-1))
        try:
            g = RM.goal_pose_error(world, plan, goal, run.truth.at(0), true_now,
                                   hint=(outcome or {}).get("text") or "")
            if g is not None:
                g.update(world=world or "(the default building)", plan=plan or "(the shipped plan)")
            m["goal"] = g
        except Exception as e:  # noqa: BLE001 - the world/plan files are extras: say why, keep going
            m["goal"] = {"goal": goal, "error": f"{type(e).__name__}: {e}"}
    m["stops"] = stops(run)
    m["sonar"] = {"scans": len(run.scans)}
    m["stereo"] = {"views": len(run.verticals), "edges": sum(len(v.edges) for _, v in run.verticals),
                   "truth_views": len(run.truth_verticals)}
    presses = _bumper_presses(run)
    m["events"] = {
        "estop_messages": len(run.estops),
        "estops": [{"t_s": t / NS, "active": bool(e.active), "reason": int(e.reason), "text": e.reason_text}
                   for t, e in run.estops],
        "estop_latched": sum(1 for _, e in run.estops if e.active),
        "contact_messages": len(run.contacts),
        "contacts": sum(len(c.contacts) for _, c in run.contacts),
        "bumper_presses": presses,
    }
    m["topics"] = {name: topic_stats(name, tt.type, tt.log, tt.stamp if tt.stamp else None)
                   for name, tt in sorted(run.times.items())}
    m["undecodable"] = dict(run.undecodable)
    return m


def _bumper_presses(run: RunData) -> list[dict]:
    """Each press of a bumper: start and end [s] (None: still pressed at the end)."""
    out, down = [], {}
    for t, p in run.bumpers:
        for k in range(len(p)):
            if p[k] and k not in down:
                down[k] = t
            elif not p[k] and k in down:
                out.append({"bumper": k, "start_s": down.pop(k) / NS, "end_s": t / NS})
    out += [{"bumper": k, "start_s": t / NS, "end_s": None} for k, t in down.items()]
    return sorted(out, key=lambda r: r["start_s"])


# ----------------------------------------------------------------------------------------------
# Writing


def make_report(bag_path, out_dir, goal=None, world=None, plan=None, progress: bool = True,
                all_scans: bool = False) -> dict:
    """Read ``bag_path``, write report.md, metrics.json and the figures into ``out_dir``; return the
    metrics. Raises :class:`BagError` / :class:`ReportError` naming the file that cannot be read or
    written."""
    from . import report_figures as F

    t0 = time.perf_counter()
    bag = open_bag(bag_path)
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".mobi_report_write_test"
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        raise ReportError(f"{out}: cannot write the report there: {e.strerror or e}") from None
    prog = Progress(bag.message_count, f"reading {bag.path.name}") if progress else None
    run = read_run(bag, prog)
    metrics = compute_metrics(run, goal, world, plan)
    figures, skipped = F.draw_all(run, metrics, out, all_scans)
    metrics["figures"] = figures
    metrics["figures_not_drawn"] = skipped
    metrics["timing"] = {"read_s": run.read_s, "total_s": time.perf_counter() - t0}
    (out / "metrics.json").write_text(json.dumps(_plain(metrics), indent=1, allow_nan=False) + "\n")
    (out / "report.md").write_text(markdown(metrics))
    return metrics


def _plain(x):
    """JSON-safe: numpy scalars to Python, non-finite floats to None."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    return x


def _f(v, fmt="{:.1f}", none="-"):
    return none if v is None else fmt.format(v)


FIGURE_TEXT = {
    "route": "Route and poses: odometry alone, filtered (worldmodel/pose), truth (sim/ground_truth, "
             "in the start frame), the planned route (planner/route), the stops (map frames), "
             "walls and doors found, e-stops and contacts",
    "fig7_sonar": "Fig 7: the last rotational sonar scan, re-interpreted with the shipped settings "
                  "(mobi_sonar, as `mobi sonar figure`)",
    "fig9_stereo": "Fig 9: the stereo view with the most edges, 95 % full-covariance ellipses in "
                   "base_link (true scale and magnified); truth edges where the bag has them",
    "fig10_uncertainty": "Fig 10: the pose uncertainty at each stop before the merge (odometry "
                         "prediction) and after it; the filtered and odometry-alone uncertainty over time",
    "fig11_map": "Fig 11 replica: the final map, points seen from one stop (circles) and merged from "
                 "several (squares), 2-sigma ellipses; frames with their 2-sigma ellipses",
    "events": "E-stops and bumper contacts over time (bumpers pressed, contacts interpreted, e-stop latched)",
    "rates": "Per-topic rates and gaps: mean rate of each topic, and when its messages were logged "
             "(gaps in red)",
}


def markdown(m: dict) -> str:
    b = m["bag"]
    L = [f"# Run report: {b['path']}", ""]
    if b["damaged"]:
        L += ["> **This bag is damaged" + (" (truncated)" if b["truncated"] else "") + ": this report covers "
              "its readable part only.**", ">"]
        for f in b["files"]:
            if f["problems"]:
                L.append(f"> - `{f['path']}`: readable up to byte {f['readable_end']} of {f['size']} "
                         f"({f['chunks']} intact chunks, last message at "
                         f"{_f(f['readable_until_s'], '{:.3f}')} s)")
        for p in b["problems"]:
            L.append(f"> - {p}")
        L.append("")
    L += [f"- Bag time {_f(b['start_s'], '{:.3f}')} .. {_f(b['end_s'], '{:.3f}')} s "
          f"({b['duration_s']:.1f} s), {b['messages']} messages in {len(b['files'])} file(s)"
          f"{'' if b['complete'] else ' (not closed cleanly)'}"]
    for n in b["notes"]:
        L.append(f"- Note: {n}")
    mi = m.get("mission")
    if mi:
        L.append(f"- Mission (planner, from /rosout at {mi['t_s']:.1f} s): "
                 f"{'ARRIVED' if mi['success'] else 'FAILED' if mi['success'] is False else ''} {mi['text']}")
    L.append("")
    fin = m.get("final")
    L += ["## Final poses", ""]
    if fin:
        L += ["| | x [m] | y [m] | heading [deg] | error to truth |", "|---|---:|---:|---:|---|"]
        tr = fin["truth"]
        if tr is not None:
            L.append(f"| truth (sim/ground_truth, in map) | {tr['x']:.3f} | {tr['y']:.3f} | {tr['theta_deg']:.1f} | |")
        for key, label in (("odometry", "odometry alone (odom)"), ("filtered", "filtered (map->odom + odom)")):
            p = fin.get(key)
            if p:
                e = p["error"]
                err = "no truth in the bag" if e is None else f"{e['pos_cm']:.1f} cm, {e['heading_deg']:.2f} deg"
                L.append(f"| {label} | {p['x']:.3f} | {p['y']:.3f} | {p['theta_deg']:.1f} | {err} |")
        L.append("")
    else:
        L += ["No final poses: the bag has no odom.", ""]
    g = m.get("goal")
    if g and "error" in g:
        L += [f"Goal-pose error to {g['goal']}: not computed ({g['error']}).", ""]
    elif g:
        L += [f"Final pose to {g['goal']}'s goal pose ({g['depth']:g} m in through {g['door']}): "
              f"{g['pos_cm']:.1f} cm, {g['heading_deg']:.1f} deg (truth; world {g['world']}, plan {g['plan']}).", ""]
    c = m.get("map")
    if c:
        L += [f"Stops sensed and merged: {c['frames']} frames ({c['merges']} merges), {c['points']} points, "
              f"{c['merged_points']} seen from more than one stop; {c['walls']} walls, {c['halls']} halls, "
              f"{c['doors']} doors found.", ""]
    L += ["## Figures", ""]
    for name, path in m.get("figures", {}).items():
        key = "fig7_sonar" if name.startswith("fig7_sonar") else name
        L += [f"### {name}", "", FIGURE_TEXT.get(key, ""), "", f"![{name}]({Path(path).name})", ""]
    for name, why in m.get("figures_not_drawn", {}).items():
        L += [f"- {name}: not drawn: {why}"]
    L.append("")
    if m.get("stops"):
        L += ["## Stops: uncertainty before and after the merge (1 sigma)", "",
              "| frame | t [s] | odometry alone x/y [cm], θ [deg] | before merge | after merge | error to truth | NEES (3 dof) |",
              "|---|---:|---|---|---|---|---:|"]

        def s3(s):
            return "-" if not s else f"{s['sigma_x_cm']:.1f} / {s['sigma_y_cm']:.1f}, {s['sigma_theta_deg']:.2f}"

        def te(s):
            e = s.get("truth_error")
            if not e:
                return "-", "-"
            return (f"{e['position_cm']:.1f} cm, {e['heading_deg']:.2f}°",
                    "-" if e["nees"] is None else f"{e['nees']:.2f}")
        for s in m["stops"]:
            L.append(f"| {s['frame']} | {s['t_s']:.1f} | {s3(s['odometry'])} | {s3(s['before'])} | {s3(s['after'])} | "
                     + " | ".join(te(s)) + " |")
        ns = [s["truth_error"]["nees"] for s in m["stops"] if s.get("truth_error") and s["truth_error"]["nees"] is not None]
        if ns:
            L += ["", f"Frame pose NEES against the truth (the simulator's, offline): mean {np.mean(ns):.2f} over "
                      f"{len(ns)} frames (3 dof: 3 when consistent; the 95 % band of a mean of {len(ns)} is "
                      f"[{RM.nees_band(3, len(ns))[0]:.2f}, {RM.nees_band(3, len(ns))[1]:.2f}])."]
        L.append("")
    sn = m.get("sonar", {})
    if sn.get("per_scan"):
        L += ["## Sonar scans", "", "| # | frame | readings | lines | walls | corners | specular |",
              "|---:|---|---:|---:|---:|---:|---:|"]
        for i, s in enumerate(sn["per_scan"]):
            if "rejected" in s:
                L.append(f"| {i} | {s['frame']} | {s['readings']} | rejected: {s['rejected']} | | | |")
                continue
            L.append(f"| {i} | {s['frame']} | {s['readings']} | {s['lines']} | {s['walls']} | {s['corners']} | {s['specular']} |")
        L.append("")
    st = m.get("stereo", {})
    L += [f"Stereo: {st.get('views', 0)} views (stereo/verticals), {st.get('edges', 0)} edges.", ""]
    ev = m["events"]
    L += ["## E-stops and contacts", "",
          f"- base/estop: {ev['estop_messages']} messages, {ev['estop_latched']} with the stop latched"]
    for e in ev["estops"]:
        if e["active"]:
            L.append(f"  - {e['t_s']:.2f} s: latched, reason {e['reason']} {e['text']}")
    L += [f"- bumpers/contacts: {ev['contact_messages']} messages, {ev['contacts']} contacts",
          f"- bumper presses: {len(ev['bumper_presses'])}"]
    for p in ev["bumper_presses"][:20]:
        L.append(f"  - bumper_{p['bumper']}: {p['start_s']:.2f} .. {_f(p['end_s'], '{:.2f}', 'end')} s")
    L += ["", "## Topics: rates and losses", "",
          "Periods from header stamps where the type has them, else log times; gaps and the messages "
          "estimated lost in them only for periodic topics (docs/report.md).", "",
          "| topic | type | count | rate [Hz] | median period [ms] | max gap [ms] | gaps | est. lost | stamps back |",
          "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for name, s in m["topics"].items():
        per = "-" if s["median_period_s"] is None else f"{1000 * s['median_period_s']:.1f}"
        gap = "-" if s["max_gap_s"] is None else f"{1000 * s['max_gap_s']:.0f}"
        L.append(f"| {name} | {s['type']} | {s['count']} | {s['rate_hz']:.2f} | {per} | {gap} | "
                 f"{s['gaps'] if s['periodic'] else '-'} | {s['missing_estimate'] if s['periodic'] else '-'} | "
                 f"{s['stamps_backwards']} |")
    if m.get("undecodable"):
        L += ["", "Messages that could not be decoded: " + ", ".join(f"{k} {v}" for k, v in m["undecodable"].items())]
    L += ["", f"Written by `mobi report` in {m['timing']['total_s']:.1f} s (reading the bag {m['timing']['read_s']:.1f} s).", ""]
    return "\n".join(L)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mobi report", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bag", help="a bag directory (rosbag2 MCAP) or one .mcap file")
    p.add_argument("--out", metavar="DIR", help="where to write report.md, metrics.json and the PNGs "
                                                "(default: RUN/report for a bag RUN/bag, as the demo's; "
                                                "else <bag>_report beside the bag)")
    p.add_argument("--goal", help="the mission's goal room, for the goal-pose error (default: the one the "
                                  "planner's go_to outcome in /rosout names)")
    p.add_argument("--world", help="world file for the goal-pose error (default: the run.yaml beside the "
                                   "bag, else the default building)")
    p.add_argument("--plan", help="a-priori plan for the goal-pose error (default: as --world)")
    p.add_argument("--all-scans", action="store_true",
                   help="a Fig 7 of every sonar scan (fig7_sonar_<i>.png), not only of the last")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def default_out(bag: Path) -> Path:
    bag = Path(bag)
    if bag.is_file():
        return bag.with_name(bag.stem + "_report")
    return bag.parent / (bag.name + "_report") if bag.name != "bag" else bag.parent / "report"


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    out = Path(args.out) if args.out else default_out(Path(args.bag))
    try:
        m = make_report(args.bag, out, args.goal, args.world, args.plan, progress=not args.quiet,
                        all_scans=args.all_scans)
    except (BagError, ReportError) as e:
        print(f"mobi report: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    print(summary_line(m, out))
    return 0


def summary_line(m: dict, out: Path) -> str:
    b = m["bag"]
    s = (f"[report] {out / 'report.md'}: {b['messages']} messages, {b['duration_s']:.1f} s, "
         f"{len(m['figures'])} figures")
    if b["damaged"]:
        s += " (DAMAGED bag: the readable part only)"
    return s


if __name__ == "__main__":
    sys.exit(main())

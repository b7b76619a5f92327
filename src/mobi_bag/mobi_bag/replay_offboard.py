"""Deterministic offboard replay: a recorded run's robot-side topics into fresh offboard nodes, in
lockstep, rebuilding the world model (docs/replay.md).

``mobi bag play BAG --replay-offboard [--out DIR]``

Fresh processes on a ROS domain nobody uses, with the run's own parameters (``run.yaml`` next to
the bag): the ``stereo`` node (OpenCV again on the recorded images), the ``sonar`` node (the
rotational scans again: readings, poses, interpretation) and the ``worldmodel`` node. The
replayer plays the robot side and the planner:

- the planner: one ``worldmodel/sense`` goal per recorded stop (frame name from the recorded
  ``worldmodel/map``, pans from the recorded ``pan_tilt/command``, sonar when the stop has a
  recorded ``sonar/scan``);
- the base: ``base/new_frame`` answered as the worldmodel recorded the base's answer
  (``worldmodel/new_frame``; in older bags from the base's own odometry code,
  :class:`mobi_base.odometry.Odometry`, over the recorded ``wheels/state``); ``base/follow_path``
  rotation steps of a scan answered as ended where the recorded step's readings begin; ``odom``,
  ``pan_tilt/state`` and ``/clock`` published from the bag;
- the cameras: ``stereo/capture`` (the trigger the worldmodel calls) is answered by publishing
  the recorded pair that capture used in the live run (its stamp is the recorded
  ``stereo/verticals`` stamp) to the fresh stereo node, with the head states it had then, waiting
  for that node's verticals of the pair and handing them on to the worldmodel unchanged;
- the sonar ring: each scan step's ``sonar/range`` readings that the live node took.

Lockstep: the recorded streams advance only when the fresh nodes have answered what the live run
had them answer at that point (the sense's new_frame call, each head command, each capture, each
rotation step, the sense result); every wait is bounded (``--timeout`` wall seconds) and
event-driven; flow control by parameter round trips keeps bursts within what the nodes' best
effort inputs take. The recorded ``sim/*`` topics are never published.

Compared at each stop: the replayed ``worldmodel/map`` against the recorded one (frames, links
and poses, points with their ids and observation counts, walls/halls/doors), all numbers within
``--tol`` (1e-9); at the end the replayed snapshot's stops and correspondences (every
observation's track and status) against the recorded ``worldmodel.snapshot.json`` when the run
directory has one. Prints the comparison and the real-time factor; exit 0 equal, 1 different or
diverged, 2 unreadable bag or bad arguments.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np
import yaml

from .storage import BagError, open_bag

EXIT_EQUAL, EXIT_DIFFERENT, EXIT_UNREADABLE = 0, 1, 2

CMD, VERT, MAP, SCAN, FEAT = "/pan_tilt/command", "/stereo/verticals", "/worldmodel/map", "/sonar/scan", "/sonar/features"
NEW_FRAME = "/worldmodel/new_frame"          # the base's answers to base/new_frame, as the worldmodel took them
CLOCK, ODOM, STATE, WHEELS = "/clock", "/odom", "/pan_tilt/state", "/wheels/state"
LEFT, RIGHT = "/stereo/left/image_raw", "/stereo/right/image_raw"
LEFT_INFO, RIGHT_INFO = "/stereo/left/camera_info", "/stereo/right/camera_info"
RANGE = "/sonar/range"
#: the head states the stereo node gets, on a topic of its own: the stream, and the last few
#: before each pair again (its queue is best effort, 10 deep), with every retake
STEREO_STATE, STEREO_STATES = "replay/stereo/pan_tilt_state", 10
#: states fewer or more than those logged before a pair tried for the live stereo node's view of the head
MAX_STATE_SHIFT = 8
#: robot-side streams the fresh nodes subscribe to, played in log order between the lockstep points
PLAYED = (CLOCK, ODOM, STATE)
PAN_TOL = 1e-9
#: a pair's head pan within this of a view's commanded pan is that view's (the settle tolerance)
VIEW_PAN_TOL = 0.01
#: how much later than its stamp the recorder may have logged a head state [ns]
LOG_LAG = 500_000_000
#: messages published between two flow-control round trips (Replayer.flow) besides those before
#: each pair and each scan step, where a lost message would matter
FLOW_EVERY = 1000
#: a pair taken again at most this often when the stereo node had not yet taken its head states
RETAKES = 50
#: the stereo node's head_state_tolerance when the run's parameters do not say [s]
HEAD_TOLERANCE = 0.2


class Diverged(RuntimeError):
    """The fresh nodes did something else than the recorded run at this point."""


def _ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _cdr_stamp(data: bytes) -> int:
    """header.stamp [ns] of a CDR message that begins with a std_msgs/Header (Image, JointState,
    Odometry, Range): after the 4-byte encapsulation, sec (int32) and nanosec (uint32)."""
    import struct
    sec, nsec = struct.unpack("<iI" if data[1] == 1 else ">iI", data[4:12])
    return sec * 1_000_000_000 + nsec


# ---------------------------------------------------------------------------------------------
# the recording (what the live run did, from the bag)

@dataclass
class View:
    pan: float
    captures: list = field(default_factory=list)     # recorded VerticalEdgeArray, in order
    tilt: float = 0.0                # the commanded tilt ...
    cmd_t: int = 0                   # ... and the log time of the view's first command [ns]


@dataclass
class Stop:
    name: str = ""
    anchor: int = 0                  # log time [ns] the sense's first robot-side exchange (new_frame) is due
    views: List[View] = field(default_factory=list)
    scan: object = None              # recorded SonarScan (its frame_id = the stop's name) ...
    scan_t: int = 0                  # ... and its log time
    features: object = None          # recorded SonarFeatures of that scan
    new_frame: object = None         # the recorded answer of the base to the stop's base/new_frame (FrameTransform)
    map: object = None               # recorded WorldModel after the stop
    map_t: int = 0


@dataclass
class Recording:
    stops: List[Stop]
    stream: list                     # (log ns, topic, CDR bytes) of PLAYED and WHEELS, in log order
    images: Dict[int, dict]          # pair stamp -> {topic: CDR bytes} for the captured pairs (+ camera infos)
    start: int                       # first log time [ns]
    info: Dict[str, bytes]           # the last camera_info of each side before the first capture
    states: list = field(default_factory=list)    # (log ns, CDR, (stamp, pan, tilt)) of pan_tilt/state
    stereo_prefix: Dict[int, list] = field(default_factory=dict)  # pair stamp -> states the live stereo node had
    ranges: list = field(default_factory=list)    # (stamp ns, sensor, CDR) of sonar/range, by stamp
    heads: Dict[int, tuple] = field(default_factory=dict)  # stream index of a head state -> (pan, tilt, speed)


def read_recording(bag_path, progress=None, head_tol: float = HEAD_TOLERANCE) -> Recording:
    """One pass over the bag: the stops, the played streams and the captured pairs' images."""
    from rclpy.serialization import deserialize_message
    from mobi_interfaces.msg import FrameTransform, SonarFeatures, SonarScan, VerticalEdgeArray, WorldModel
    from sensor_msgs.msg import JointState, Range

    bag = open_bag(bag_path) if not hasattr(bag_path, "messages") else bag_path
    bag_path = getattr(bag, "path", bag_path)
    if bag.damaged:
        raise BagError(f"{bag_path}: damaged ({'; '.join(str(p) for p in bag.problems[:3])}); repair it first "
                       f"(mobi bag repair) and replay the readable part")
    need = [CMD, VERT, MAP]
    missing = [t for t in need + [WHEELS, STATE, LEFT, RIGHT] if t not in bag.topics]
    if missing:
        raise BagError(f"{bag_path}: no {', '.join(missing)}: not a recorded run of the world model "
                       f"(record with scripts/mobi demo or mobi launch ... --record)")
    stops: List[Stop] = []
    cur = Stop()
    stream, images, start = [], {}, None
    infos: Dict[str, bytes] = {}
    feats: Dict[str, object] = {}
    ranges = []
    want = need + [SCAN, FEAT, NEW_FRAME, RANGE] + list(PLAYED) + [WHEELS, LEFT, RIGHT, LEFT_INFO, RIGHT_INFO]
    n = 0
    for topic, t, data in bag.messages(want):
        n += 1
        if progress is not None and n % 20000 == 0 and bag.end and bag.start is not None and bag.end > bag.start:
            progress(t - bag.start, bag.end - bag.start)
        start = t if start is None else start
        if topic in PLAYED or topic == WHEELS:
            stream.append((t, topic, data, _cdr_stamp(data) if topic in (STATE, ODOM, CLOCK) else 0))
        elif topic in (LEFT, RIGHT):
            images.setdefault(_cdr_stamp(data), {})[topic] = data
        elif topic in (LEFT_INFO, RIGHT_INFO):
            infos[topic] = data
        elif topic == RANGE:
            m = deserialize_message(data, Range)
            fid = m.header.frame_id
            ranges.append((_ns(m.header.stamp), int(fid.rsplit("_", 1)[-1]) if fid.rsplit("_", 1)[-1].isdigit() else -1, data))
        elif topic == CMD:
            m = deserialize_message(data, JointState)
            pan = float(m.position[list(m.name).index("pan")])
            tilt = float(m.position[list(m.name).index("tilt")]) if "tilt" in list(m.name) else 0.0
            if not cur.views and not cur.anchor:
                cur.anchor = t
            last = cur.views[-1] if cur.views else None
            if last is None or last.captures or abs(last.pan - pan) > PAN_TOL:
                cur.views.append(View(pan, tilt=tilt, cmd_t=t))
        elif topic == VERT:
            # the recorder may log a view's verticals after the next view's command: a pair belongs
            # to the latest view still without a pair at its pan (else to the current view)
            m = deserialize_message(data, VerticalEdgeArray)
            if not cur.views and not any(st.views for st in stops):
                # a capture before any head command in the bag: the recorder was not yet subscribed
                # to the command when the first sense began (the stop would be replayed without
                # this view and give another map)
                raise BagError(f"{bag_path}: the stereo/verticals of the pair stamped {_ns(m.header.stamp) / 1e9:.3f} s "
                               f"(pan {m.pan:.3f}), logged {(t - (start or t)) / 1e9:.3f} s into the bag, come before "
                               f"any {CMD}: the bag misses the start of the first sense (the recorder subscribed to "
                               f"its topics late: record with the recorder matched first: mobi_bag.matching), or the "
                               f"stereo node ran continuous")
            # logged after its stop's map (no command of the next stop yet): that stop's
            views = cur.views or next(st.views for st in reversed(stops) if st.views)
            own = [v for v in views if not any(abs(c.pan - v.pan) <= VIEW_PAN_TOL for c in v.captures)
                   and abs(m.pan - v.pan) <= VIEW_PAN_TOL]
            if own:
                own[-1].captures.append(m)
            else:
                views[-1].captures.append(m)
        elif topic == SCAN:
            m = deserialize_message(data, SonarScan)
            if m.header.frame_id != "odom":          # a passive scan is no stop's
                cur.scan, cur.scan_t = m, t
                if not cur.anchor:
                    cur.anchor = _ns(m.readings[0].stamp) if m.readings else t
        elif topic == FEAT:                          # logged before or after its scan
            m = deserialize_message(data, SonarFeatures)
            feats[m.header.frame_id] = m
        elif topic == NEW_FRAME:
            cur.new_frame = deserialize_message(data, FrameTransform)
        elif topic == MAP:
            m = deserialize_message(data, WorldModel)
            if len(m.frames) != len(stops) + 1:
                if len(m.frames) == len(stops):      # the same map again (a load or a restore)
                    continue
                raise BagError(f"{bag_path}: worldmodel/map at {t / 1e9:.3f} s has {len(m.frames)} frames after "
                               f"{len(stops)} stops (a world model restored mid-run cannot be replayed)")
            cur.name, cur.map, cur.map_t = m.frames[-1], m, t
            cur.anchor = cur.anchor or t
            if cur.scan is not None and cur.scan.header.frame_id != cur.name:
                raise BagError(f"{bag_path}: the scan of stop {cur.name} is named {cur.scan.header.frame_id}")
            stops.append(cur)
            cur = Stop()
    if not stops:
        raise BagError(f"{bag_path}: no worldmodel/map in the bag: no stop to replay")
    for st in stops:
        if st.scan is not None:
            st.features = feats.get(st.name)
    used = {_ns(c.header.stamp) for s in stops for v in s.views for c in v.captures}
    lost = sorted(st for st in used if set(images.get(st, {})) != {LEFT, RIGHT})
    if lost:
        raise BagError(f"{bag_path}: the image pair of capture(s) stamped {[x / 1e9 for x in lost[:5]]} s is not "
                       f"in the bag: those views cannot be replayed")
    images = {st: images[st] for st in used}
    states, heads = [], {}
    for j, (t, topic, data, _) in enumerate(stream):
        if topic == STATE:
            m = deserialize_message(data, JointState)
            nm = list(m.name)
            if "pan" in nm and "tilt" in nm and len(m.position) == len(nm):
                pan, tilt = float(m.position[nm.index("pan")]), float(m.position[nm.index("tilt")])
                states.append((t, data, (_ns(m.header.stamp), pan, tilt)))
                vel = list(m.velocity)
                heads[j] = (pan, tilt, max(abs(float(vel[nm.index("pan")])), abs(float(vel[nm.index("tilt")])))
                            if len(vel) == len(nm) else 0.0)
    prefix = {}
    import bisect
    logs = [x[0] for x in states]
    for st in stops:
        for v in st.views:
            for c in v.captures:
                S = _ns(c.header.stamp)
                prefix[S] = stereo_prefix(states, bisect.bisect_left(logs, S), S, (float(c.pan), float(c.tilt)), head_tol)
    ranges.sort(key=lambda x: (x[0], x[1]))
    return Recording(stops, stream, images, start or 0, infos, states, prefix, ranges, heads)


def settled_at(rec: Recording, k: int, t_cmd: int, pan: float, tilt: float, tol: float, vtol: float,
               need: int) -> Optional[int]:
    """The stream index of the head state with which a world model that commanded (pan, tilt) at
    clock ``t_cmd`` [ns], the stream played up to index ``k``, sees the head settled by its
    criterion: ``need`` consecutive states from then on stamped at or after t_cmd, within ``tol``
    of the command and slower than ``vtol``. None if no such states are recorded. Its capture asks
    for the next pair after that, which can be older (images queued on a loaded machine: it
    retakes it)."""
    run = 0
    s = rec.stream
    for j in range(k, len(s)):
        h = rec.heads.get(j)
        if h is None:
            continue
        if s[j][3] >= t_cmd and abs(h[0] - pan) <= tol and abs(h[1] - tilt) <= tol and h[2] <= vtol:
            run += 1
            if run >= need:
                return j
        else:
            run = 0
    return None


def check_views(rec: Recording, snap: dict, where) -> None:
    """BagError when a stop of the bag has other views than the run's snapshot says the live world
    model took (a message the recorder did not get: the replay would give another map)."""
    for st, ss in zip(rec.stops, snap.get("stops", [])):
        got = [v.pan for v in st.views]                       # the commanded pans
        live = [float(v["pan"]) for v in ss.get("views", [])]  # the pans measured with their pairs
        if ss.get("name") != st.name or len(got) != len(live) or any(abs(a - b) > 2 * VIEW_PAN_TOL for a, b in zip(got, live)):
            raise BagError(f"{where}: stop {st.name} has views commanded to pans {[round(x, 4) for x in got]} in the "
                           f"bag, the run's snapshot has {ss.get('name')} with views at pans "
                           f"{[round(x, 4) for x in live]}: the bag misses part of that sense (a message the "
                           f"recorder did not get)")


#: the topics the replay reads from a bag (a recording for it has the recorder subscribed to all
#: of them before the first sense: mobi_bag.matching.watch_recording)
REPLAY_TOPICS = (CMD, VERT, MAP, SCAN, FEAT, NEW_FRAME, CLOCK, ODOM, STATE, WHEELS, LEFT, RIGHT, LEFT_INFO, RIGHT_INFO,
                 RANGE)


def head_at(states: list, t: int, tol_s: float = HEAD_TOLERANCE):
    """The stereo node's view of the head at t [ns] from its states (stamp, pan, tilt) in arrival
    order: as mobi_stereo.stereo_node keeps them (sorted by stamp, the last KEEP), interpolated."""
    from mobi_stereo.head import KEEP, head_at as interpolate
    return interpolate(sorted(states, key=lambda s: s[0])[-KEEP:], t, tol_s)


def stereo_prefix(states: list, base: int, S: int, want, tol_s: float = HEAD_TOLERANCE) -> list:
    """The head states (indices into ``states``, log order) to give the stereo node before the pair
    stamped S so that its view of the head (with its tolerance ``tol_s``) is the recorded (pan,
    tilt): it depends only on the states around S it had. Tried: those logged before the pair
    (``base``); else every state before S and one pair around it (a before S, b at or after S: the
    live node had lost or not yet taken the others), the states within 0.5 s of S by stamp (a
    loaded recorder logs a burst of states late, at one time); else the last before S alone. []
    when none gives ``want``."""
    hs = [h for _, _, h in states]
    if base > 0 and head_at(hs[max(0, base - 400):base], S, tol_s) == want:
        return list(range(base))
    near = [i for i in range(len(states)) if abs(hs[i][0] - S) <= 500_000_000]
    before = sorted((i for i in near if hs[i][0] < S), key=lambda i: (hs[i][0], i))
    after = sorted((i for i in near if hs[i][0] >= S), key=lambda i: (hs[i][0], i))
    for ia in reversed(before):
        older = [i for i in range(ia) if hs[i][0] < hs[ia][0]]
        for ib in [None] + after:
            pick = older[-400:] + [ia] + ([] if ib is None else [ib])
            if head_at([hs[i] for i in pick], S, tol_s) == want:
                return older + [ia] + ([] if ib is None else [ib])
    return []


# ---------------------------------------------------------------------------------------------
# comparing maps (pure)

def compare_maps(rec, rep, tol: float) -> List[str]:
    """Differences between two WorldModel messages (empty: the same map within ``tol``)."""
    out = []
    if list(rec.frames) != list(rep.frames):
        return [f"frames {list(rep.frames)} != recorded {list(rec.frames)}"]

    def close(a, b):
        a, b = np.asarray(a, float), np.asarray(b, float)
        return a.shape == b.shape and (a.size == 0 or float(np.max(np.abs(a - b))) <= tol)
    if len(rec.transforms) != len(rep.transforms):
        out.append(f"{len(rep.transforms)} transforms, recorded {len(rec.transforms)}")
    for a, b in zip(rec.transforms, rep.transforms):
        if (a.parent, a.child) != (b.parent, b.child) or not close([a.x, a.y, a.theta, *a.covariance],
                                                                   [b.x, b.y, b.theta, *b.covariance]):
            out.append(f"transform {a.parent}->{a.child}: ({b.x:.12f}, {b.y:.12f}, {b.theta:.12f}) recorded "
                       f"({a.x:.12f}, {a.y:.12f}, {a.theta:.12f})")
    ra, rb = {p.id: p for p in rec.points}, {p.id: p for p in rep.points}
    if set(ra) != set(rb):
        out.append(f"point ids differ: only recorded {sorted(set(ra) - set(rb))[:10]}, only replayed "
                   f"{sorted(set(rb) - set(ra))[:10]}")
    for i in sorted(set(ra) & set(rb)):
        a, b = ra[i], rb[i]
        if (a.observations, a.polarity, a.source) != (b.observations, b.polarity, b.source):
            out.append(f"point {i}: {b.observations} observations (polarity {b.polarity}), recorded "
                       f"{a.observations} ({a.polarity})")
        if not close([a.position.x, a.position.y, *a.position.covariance, a.contrast],
                     [b.position.x, b.position.y, *b.position.covariance, b.contrast]):
            out.append(f"point {i}: ({b.position.x:.12f}, {b.position.y:.12f}) recorded "
                       f"({a.position.x:.12f}, {a.position.y:.12f})")
    if len(rec.objects) != len(rep.objects):
        out.append(f"{len(rep.objects)} objects (walls, halls, doors), recorded {len(rec.objects)}")
    for a, b in zip(rec.objects, rep.objects):
        if ((a.id, a.kind, a.name, a.state, list(a.parts), a.parent) != (b.id, b.kind, b.name, b.state, list(b.parts), b.parent)
                or not close([*a.geometry, *a.values, *a.covariance], [*b.geometry, *b.values, *b.covariance])):
            out.append(f"object {a.id} (kind {a.kind}, {a.name!r}) differs")
    return out


def max_point_difference(rec, rep) -> float:
    ra = {p.id: p for p in rec.points}
    d = [math.hypot(p.position.x - ra[p.id].position.x, p.position.y - ra[p.id].position.y)
         for p in rep.points if p.id in ra]
    return max(d, default=0.0)


def compare_snapshots(rec: dict, rep: dict, tol: float) -> List[str]:
    """The snapshots' stops (odometry, views) and correspondences (each observation's frame, view,
    track and status)."""
    out = []
    if rec.get("frames") != rep.get("frames"):
        return [f"snapshot frames {rep.get('frames')} != recorded {rec.get('frames')}"]
    for k, (a, b) in enumerate(zip(rec["stops"], rep["stops"])):
        if (a["odometry"] is None) != (b["odometry"] is None) or (a["odometry"] is not None and not (
                np.allclose(a["odometry"]["mean"], b["odometry"]["mean"], rtol=0, atol=tol)
                and np.allclose(a["odometry"]["cov"], b["odometry"]["cov"], rtol=0, atol=tol))):
            out.append(f"stop {a['name']}: new_frame odometry differs")
        if len(a["views"]) != len(b["views"]):
            out.append(f"stop {a['name']}: {len(b['views'])} views, recorded {len(a['views'])}")
            continue
        for j, (va, vb) in enumerate(zip(a["views"], b["views"])):
            if len(va["xy"]) != len(vb["xy"]) or not all(
                    np.allclose(va[key], vb[key], rtol=0, atol=tol) for key in ("xy", "cov", "R")) or va["pan"] != vb["pan"]:
                out.append(f"stop {a['name']} view {j}: edges differ ({len(vb['xy'])} replayed, {len(va['xy'])} recorded)")
    oa, ob = rec["problem"].get("observations", []), rep["problem"].get("observations", [])
    key = lambda o: (o.get("frame"), o.get("view"), o.get("track"), o.get("status"))   # noqa: E731
    if len(oa) != len(ob):
        out.append(f"{len(ob)} observations, recorded {len(oa)}")
    bad = [i for i, (x, y) in enumerate(zip(oa, ob)) if key(x) != key(y)]
    if bad:
        i = bad[0]
        out.append(f"{len(bad)} observations with another track or status, first #{i}: replayed {key(ob[i])}, "
                   f"recorded {key(oa[i])}")
    return out


def correspondence_counts(snap: dict) -> Dict[int, dict]:
    """frame -> {matched, new, rejected} from a snapshot's observations."""
    out: Dict[int, dict] = {}
    for o in snap["problem"].get("observations", []):
        c = out.setdefault(int(o["frame"]), {"matched": 0, "new": 0, "rejected": 0})
        c[o.get("status", "new")] = c.get(o.get("status", "new"), 0) + 1
    return out


# ---------------------------------------------------------------------------------------------
# the fresh nodes' commands, from run.yaml (the run's own parameters)

def _node_args(run: Optional[dict], name: str, module: str) -> List[str]:
    """``--ros-args ...`` of the node ``name`` as the run started it (params files and -p), or the
    package's shipped parameter file."""
    if run and name in (run.get("nodes") or {}):
        cmd = list(run["nodes"][name].get("command") or [])
        if "--ros-args" in cmd:
            return cmd[cmd.index("--ros-args"):]
    pkg = module.split(".")[0]
    cfg = Path(__file__).resolve().parents[2] / pkg / "config" / f"{name}.yaml"
    args = ["--ros-args", "-r", f"__node:={name}"]
    if cfg.is_file():
        args += ["--params-file", str(cfg)]
    return args


def _drop_param(args: List[str], names) -> List[str]:
    out, k = [], 0
    while k < len(args):
        if args[k] == "-p" and k + 1 < len(args) and args[k + 1].split(":=")[0] in names:
            k += 2
            continue
        out.append(args[k])
        k += 1
    return out


def node_params(run: Optional[dict], name: str, module: str) -> dict:
    """The parameters (dotted names) of node ``name`` as the run gave them: its params files, then -p."""
    vals: dict = {}

    def flat(d, prefix=""):
        for k, v in (d or {}).items():
            if isinstance(v, dict):
                flat(v, f"{prefix}{k}.")
            else:
                vals[f"{prefix}{k}"] = v
    args = _node_args(run, name, module)
    for k, a in enumerate(args):
        if a == "--params-file" and k + 1 < len(args):
            try:
                d = yaml.safe_load(Path(args[k + 1]).read_text()) or {}
            except (OSError, yaml.YAMLError):
                continue
            flat((d.get(name) or d.get("/**") or {}).get("ros__parameters", {}))
        if a == "-p" and k + 1 < len(args) and ":=" in args[k + 1]:
            n, v = args[k + 1].split(":=", 1)
            vals[n] = yaml.safe_load(v)
    return vals


def odometry_settings(run: Optional[dict]):
    """The base's odometry model and wheel names as the run had them (its params files and -p)."""
    from mobi_base.odometry import OdometrySettings
    import dataclasses
    vals = {}
    args = _node_args(run, "base", "mobi_base.base_node")
    for k, a in enumerate(args):
        if a == "--params-file" and k + 1 < len(args):
            try:
                d = yaml.safe_load(Path(args[k + 1]).read_text()) or {}
            except OSError:
                continue
            p = (d.get("base") or d.get("/**") or {}).get("ros__parameters", {})
            vals.update({f"odometry.{n}": v for n, v in (p.get("odometry") or {}).items()})
        if a == "-p" and k + 1 < len(args) and args[k + 1].startswith("odometry."):
            n, v = args[k + 1].split(":=", 1)
            vals[n] = yaml.safe_load(v)
    names = {f.name for f in dataclasses.fields(OdometrySettings)}
    return OdometrySettings(**{n[len("odometry."):]: v for n, v in vals.items() if n[len("odometry."):] in names})


# ---------------------------------------------------------------------------------------------
# the replayer (the robot side and the planner)

class Replayer:
    def __init__(self, rec: Optional[Recording], run: Optional[dict], out: Path, domain: int, timeout: float, tol: float,
                 log=print, fresh_sonar: bool = True):
        self.rec, self.run, self.out, self.domain, self.timeout, self.tol, self.log = rec, run, out, domain, timeout, tol, log
        self.events: "queue.Queue" = queue.Queue()
        self._ask_lock = threading.Lock()
        self._new_frame_box = None                 # the last base/new_frame call with an id (resends)
        self.resends = 0
        self.maps: list = []
        self._cond = threading.Condition()
        self._verticals: list = []
        self.procs: Dict[str, subprocess.Popen] = {}
        self.sonar_scans: list = []
        self.fresh_sonar = fresh_sonar              # the sonar node re-run on the recorded ranges
        sp = node_params(run, "sonar", "mobi_sonar.sonar_node")
        self.sonar_per_step = int(sp.get("readings_per_step", 5))
        self.sonar_settle_ns = int(float(sp.get("settle", 0.05)) * 1e9)
        wp = node_params(run, "worldmodel", "mobi_worldmodel.worldmodel_node")
        #: the world model's criterion of a settled head (settled_at)
        self.head_settle = (float(wp.get("settle_tolerance", 0.01)), float(wp.get("settle_velocity", 0.01)),
                            int(wp.get("settle_count", 2)))
        self.report: dict = {"stops": []}

    # -------------------------------------------------------------- processes
    def start_nodes(self) -> None:
        from mobi_common.testing import isolated_ros_env
        env = isolated_ros_env(self.domain)
        env["MOBI_RUN_ID"] = f"replay-{os.getpid()}"
        self.out.mkdir(parents=True, exist_ok=True)
        wm = _drop_param(_node_args(self.run, "worldmodel", "mobi_worldmodel.worldmodel_node"), {"snapshot", "use_sim_time"})
        wm += ["-p", f"snapshot:={self.out / 'worldmodel.snapshot.json'}", "-p", "use_sim_time:=true"]
        st = _drop_param(_node_args(self.run, "stereo", "mobi_stereo.stereo_node"),
                         {"continuous", "rate", "reliable_images", "use_sim_time"})
        # the trigger is the replayer's (its capture serves the recorded pair); the node's own
        # capture, moved aside, is called by the replayer for each pair it publishes (its answer
        # says when the node had no head state near the pair: then the pair goes again); its
        # verticals go through the replayer, which checks them against the recorded head angles
        st += ["-p", "continuous:=false", "-p", "rate:=0.0", "-p", "reliable_images:=true", "-p", "use_sim_time:=true",
               "-r", "stereo/verticals:=replay/stereo/verticals", "-r", "pan_tilt/state:=replay/stereo/pan_tilt_state", "-r", "stereo/capture:=replay/stereo/own_capture"]
        nodes = [("stereo", "mobi_stereo.stereo_node", st), ("worldmodel", "mobi_worldmodel.worldmodel_node", wm)]
        if self.fresh_sonar:
            # the replayer is the base its rotation steps go to: no command key needed
            so = _drop_param(_node_args(self.run, "sonar", "mobi_sonar.sonar_node"), {"authority.key_file", "use_sim_time"})
            nodes.append(("sonar", "mobi_sonar.sonar_node", so + ["-p", "use_sim_time:=true"]))
        for name, module, args in nodes:
            snap = self.out / "worldmodel.snapshot.json"
            if name == "worldmodel" and snap.exists():
                snap.unlink()
            logf = open(self.out / f"{name}.log", "w")
            self.procs[name] = subprocess.Popen([sys.executable, "-m", module] + args, env=env, stdout=logf,
                                                stderr=subprocess.STDOUT, start_new_session=True)
            logf.close()

    def stop_nodes(self) -> None:
        for name, p in self.procs.items():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for name, p in self.procs.items():
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)

    def _check_alive(self) -> None:
        for name, p in self.procs.items():
            if p.poll() is not None:
                raise Diverged(f"the fresh {name} node exited ({p.returncode}); see {self.out / (name + '.log')}")

    # -------------------------------------------------------------- ROS side
    def make_node(self):
        import rclpy
        from rclpy.action import ActionClient, ActionServer, CancelResponse, GoalResponse
        from rclpy.callback_groups import ReentrantCallbackGroup
        from rclpy.context import Context
        from rclpy.executors import MultiThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        from nav_msgs.msg import Odometry
        from sensor_msgs.msg import CameraInfo, Image, JointState
        from std_srvs.srv import Trigger
        from mobi_interfaces.action import RotationalScan, Sense
        from mobi_interfaces.msg import VerticalEdgeArray, WorldModel
        from mobi_interfaces.srv import NewFrame
        from mobi_common.node_util import LATCHED_QOS

        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=self.domain)
        node = Node("replay_offboard", context=self.ctx)
        self.node = node
        g = ReentrantCallbackGroup()
        rel = lambda depth: QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,  # noqa: E731
                                       reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
        self.pubs = {CLOCK: node.create_publisher(Clock, "/clock", rel(10)),
                     ODOM: node.create_publisher(Odometry, "odom", rel(200)),
                     STATE: node.create_publisher(JointState, "pan_tilt/state", rel(200)),
                     STEREO_STATE: node.create_publisher(JointState, "replay/stereo/pan_tilt_state", rel(50)),
                     LEFT: node.create_publisher(Image, "stereo/left/image_raw", rel(4)),
                     RIGHT: node.create_publisher(Image, "stereo/right/image_raw", rel(4)),
                     LEFT_INFO: node.create_publisher(CameraInfo, "stereo/left/camera_info", rel(4)),
                     RIGHT_INFO: node.create_publisher(CameraInfo, "stereo/right/camera_info", rel(4))}
        self.vert_pub = node.create_publisher(VerticalEdgeArray, "stereo/verticals", rel(20))
        self.own_capture = node.create_client(Trigger, "replay/stereo/own_capture", callback_group=g)
        self.Trigger = Trigger
        node.create_subscription(JointState, "pan_tilt/command", lambda m: self.events.put(("command", m)), rel(50),
                                 callback_group=g)
        node.create_subscription(VerticalEdgeArray, "replay/stereo/verticals", self._on_verticals, rel(50),
                                 callback_group=g)
        node.create_subscription(WorldModel, "worldmodel/map", self._on_map, LATCHED_QOS, callback_group=g)
        node.create_service(NewFrame, "base/new_frame", lambda req, resp: self._ask("new_frame", req, resp),
                            callback_group=g)
        node.create_service(Trigger, "stereo/capture", lambda req, resp: self._ask("capture", req, resp),
                            callback_group=g)
        if self.fresh_sonar:
            from mobi_interfaces.action import FollowPath
            from mobi_interfaces.msg import SonarScan
            from sensor_msgs.msg import Range
            self.FollowPath = FollowPath
            self.pubs[RANGE] = node.create_publisher(Range, "sonar/range", rel(2000))
            self.follow_server = ActionServer(node, FollowPath, "base/follow_path", self._on_follow,
                                              goal_callback=lambda _: GoalResponse.ACCEPT,
                                              cancel_callback=lambda _: CancelResponse.REJECT, callback_group=g)
            node.create_subscription(RotationalScan.Impl.FeedbackMessage, "sonar/rotational_scan/_action/feedback",
                                     lambda m: self.events.put(("scan_step", int(m.feedback.step))), rel(50),
                                     callback_group=g)
            node.create_subscription(SonarScan, "sonar/scan", self._on_sonar_scan, LATCHED_QOS, callback_group=g)
        else:
            self.scan_server = ActionServer(node, RotationalScan, "sonar/rotational_scan", self._on_scan,
                                            goal_callback=lambda _: GoalResponse.ACCEPT,
                                            cancel_callback=lambda _: CancelResponse.REJECT, callback_group=g)
        # the action client's responses and the calls that send its goals in one exclusive group:
        # rclpy's ActionClient registers a goal's future only after sending it, so a response
        # handled meanwhile on another executor thread would be dropped
        from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
        self.g_client = MutuallyExclusiveCallbackGroup()
        self.sense = ActionClient(node, Sense, "worldmodel/sense", callback_group=self.g_client)
        self.Sense, self.RotationalScan = Sense, RotationalScan
        self.executor = MultiThreadedExecutor(num_threads=4, context=self.ctx)
        self.executor.add_node(node)
        self._calls: list = []
        self._gc = node.create_guard_condition(self._run_calls, callback_group=self.g_client)
        self.spin_thread = threading.Thread(target=self._spin, daemon=True)
        self.spin_thread.start()

    def _spin(self) -> None:
        try:
            while self.ctx.ok():
                self.executor.spin_once(timeout_sec=0.05)
        except Exception:  # noqa: BLE001 - the context shut down under the executor
            if self.ctx.ok():
                raise

    def close(self) -> None:
        import rclpy
        try:
            self.node.destroy_node()
        finally:
            rclpy.try_shutdown(context=self.ctx)
            self.spin_thread.join(5)

    def _run_calls(self) -> None:
        with self._cond:
            calls, self._calls = self._calls, []
        for fn, box in calls:
            try:
                box["value"] = fn()
            except Exception as e:  # noqa: BLE001
                box["error"] = e
            with self._cond:
                self._cond.notify_all()

    def in_spin(self, fn):
        """Run ``fn`` on the executor (rclpy's ActionClient is not thread-safe)."""
        box: dict = {}
        with self._cond:
            self._calls.append((fn, box))
        self._gc.trigger()
        self.wait(lambda: box, "an executor turn")
        if "error" in box:
            raise box["error"]
        return box["value"]

    def wait(self, pred, what: str):
        from mobi_common.node_util import wait_until
        try:
            return wait_until(self._cond, pred, self.timeout, what, error=Diverged, poll=0.5)
        except Diverged:
            self._check_alive()          # a fresh node that died is named rather than the wait
            raise

    def wait_future(self, fut, what: str):
        fut.add_done_callback(lambda _: self._notify())
        return self.wait(lambda: fut.done() and fut, what).result()

    def _notify(self) -> None:
        with self._cond:
            self._cond.notify_all()

    def _on_verticals(self, msg) -> None:
        with self._cond:
            self._verticals.append(msg)
            self._cond.notify_all()

    def _on_map(self, msg) -> None:
        with self._cond:
            self.maps.append(msg)
            self._cond.notify_all()

    def _ask(self, kind: str, req, resp):
        """A request of a fresh node to the robot side: handed to the main thread, which answers it
        in the recorded order. A ``base/new_frame`` resend (the ``request_id`` of the last call: the
        world model sends it again while unanswered) is answered as the base does: the first call's
        answer again, with no new event (no new frame)."""
        rid = getattr(req, "request_id", 0) if kind == "new_frame" else 0
        with self._ask_lock:
            first = self._new_frame_box if rid and self._new_frame_box and self._new_frame_box["id"] == rid else None
            if first is None:
                box = {"req": req, "resp": resp, "done": threading.Event(), "id": rid}
                if rid:
                    self._new_frame_box = box
        if first is not None:
            self.resends += 1
            if first["done"].wait(self.timeout + 5):
                r = first["resp"]
                resp.success, resp.message, resp.transform = r.success, r.message + " (answered again)", r.transform
            else:
                resp.success, resp.message = False, "the replayer did not answer"
            return resp
        self.events.put((kind, box))
        if not box["done"].wait(self.timeout + 5):
            resp.success, resp.message = False, "the replayer did not answer"
        return resp

    def _on_sonar_scan(self, msg) -> None:
        with self._cond:
            self.sonar_scans.append(msg)
            self._cond.notify_all()

    def _on_follow(self, handle):
        box = {"req": handle.request, "resp": self.FollowPath.Result(), "done": threading.Event()}
        self.events.put(("follow", box))
        if not box["done"].wait(self.timeout + 5):
            handle.abort()
        else:
            handle.succeed()
        return box["resp"]

    def _on_scan(self, handle):
        box = {"req": handle.request, "resp": self.RotationalScan.Result(), "done": threading.Event()}
        self.events.put(("scan", box))
        if not box["done"].wait(self.timeout + 5) or not box["resp"].success:
            handle.abort()
        else:
            handle.succeed()
        return box["resp"]

    # -------------------------------------------------------------- the robot side's streams
    def play_until(self, t_ns: int) -> None:
        """Publish the played streams with log time < t_ns; run the base's odometry on wheels/state."""
        s = self.rec.stream
        while self.k < len(s) and s[self.k][0] < t_ns:
            self.play_one()

    def _wheels(self, data: bytes) -> None:
        from rclpy.serialization import deserialize_message
        from sensor_msgs.msg import JointState
        m = deserialize_message(data, JointState)
        names = list(m.name)
        try:
            angles = np.array([m.position[names.index(n)] for n in self.wheel_names], float)
        except (ValueError, IndexError):
            return
        st = _ns(m.header.stamp) * 1e-9
        if not np.all(np.isfinite(angles)) or (self.last_wheel is not None and st <= self.last_wheel):
            return
        if self.last_wheel is not None and self.odo.initialized:   # the base's re-reference on a jump
            if float(np.max(np.abs(angles - self.odo.last_angles))) > 2.0 * self.geom.wheel_max_speed * (st - self.last_wheel) + 0.1:
                self.odo.last_angles = angles.copy()
                self.last_wheel = st
                return
        self.last_wheel = st
        self.odo.update(angles)

    def next_event(self, what: str, ignore_pan: Optional[float] = None):
        deadline = time.monotonic() + self.timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                self._check_alive()
                raise Diverged(f"no {what} from the fresh nodes within {self.timeout:g} s")
            try:
                ev = self.events.get(timeout=min(left, 1.0))
            except queue.Empty:
                self._check_alive()
                continue
            if os.environ.get("MOBI_REPLAY_DEBUG"):
                self.log(f"[replay] debug: event {ev[0]} {self._pan(ev[1]) if ev[0] == 'command' else ''} at cursor "
                         f"{self.played_to / 1e9:.3f} s")
            if ev[0] == "scan_step" and not getattr(self, "_want_steps", False):
                continue
            if ev[0] == "command" and ignore_pan is not None and abs(self._pan(ev[1]) - ignore_pan) <= PAN_TOL:
                continue                      # the command again (the worldmodel repeats it until settled)
            return ev

    @staticmethod
    def _pan(cmd) -> float:
        return float(cmd.position[list(cmd.name).index("pan")]) if "pan" in list(cmd.name) else math.nan

    def expect(self, kind: str, what: str, ignore_pan: Optional[float] = None):
        ev = self.next_event(what, ignore_pan)
        if ev[0] != kind:
            detail = f"pan {self._pan(ev[1]):.4f}" if ev[0] == "command" else ""
            raise Diverged(f"expected {what}, the fresh nodes asked for {ev[0]} {detail}".rstrip())
        return ev[1]

    # -------------------------------------------------------------- one capture
    def serve_capture(self, recorded, box) -> dict:
        """Publish the recorded pair of this capture to the fresh stereo node, take its verticals,
        check the head angles against the recorded ones, hand them to the worldmodel, answer."""
        S = _ns(recorded.header.stamp)
        want = (float(recorded.pan), float(recorded.tilt))
        feed = self.rec.stereo_prefix.get(S, [])
        self.feed_stereo(feed)
        tail = [self.rec.states[i][1] for i in feed[-STEREO_STATES:]]
        head_ok = bool(feed)
        # the stereo node takes the pair's images and the head states on separate subscriptions:
        # when it took the pair before the last states, it had no state near it (its capture says
        # so) or its verticals carry other head angles (not handed on); the pair goes again (the
        # states have arrived meanwhile). A capture request it took after the images waits for
        # the next pair (capture_timeout) and fails: again too.
        got = None
        for attempt in range(RETAKES):
            with self._cond:
                n0 = len(self._verticals)
            for topic in (LEFT_INFO, RIGHT_INFO):
                if topic in self.rec.info:
                    self.pubs[topic].publish(self.rec.info[topic])
            for d in tail:
                self.pubs[STEREO_STATE].publish(d)
            self.flow("stereo")                  # the states in before the images
            fut = self.own_capture.call_async(self.Trigger.Request())
            self.flow("stereo")                  # the capture request in before the images
            self.pubs[LEFT].publish(self.rec.images[S][LEFT])
            self.pubs[RIGHT].publish(self.rec.images[S][RIGHT])
            answer = self.wait_future(fut, f"the fresh stereo node's capture of the pair stamped {S / 1e9:.3f} s")
            if not answer.success:
                if os.environ.get("MOBI_REPLAY_DEBUG"):
                    self.log(f"[replay] debug: pair {S / 1e9:.3f}: the stereo node's capture: {answer.message}; again")
                continue
            got = self.wait(lambda: next((v for v in self._verticals[n0:] if _ns(v.header.stamp) == S), None),
                            f"verticals of the pair stamped {S / 1e9:.3f} s from the fresh stereo node")
            if (float(got.pan), float(got.tilt)) == want or not head_ok:
                break
            if os.environ.get("MOBI_REPLAY_DEBUG"):
                self.log(f"[replay] debug: pair {S / 1e9:.3f}: head ({got.pan!r}, {got.tilt!r}), recorded {want}; again")
        if got is None:
            raise Diverged(f"the fresh stereo node took no verticals of the pair stamped {S / 1e9:.3f} s in {RETAKES} captures")
        self.retakes += attempt
        self.feed_stereo(self.next_prefix.get(S, []))      # the next pair's states, well ahead of it
        self.vert_pub.publish(got)
        resp = box["resp"]
        resp.success = True
        resp.message = f"{len(got.edges)} edges, stamp {got.header.stamp.sec}.{got.header.stamp.nanosec:09d}"
        box["done"].set()
        a = np.array([[e.x, e.y] for e in recorded.edges]).reshape(-1, 2)
        b = np.array([[e.x, e.y] for e in got.edges]).reshape(-1, 2)
        same = a.shape == b.shape and (a.size == 0 or float(np.max(np.abs(a - b))) <= self.tol)
        return {"stamp": S / 1e9, "edges": len(got.edges), "recorded_edges": len(recorded.edges),
                "head_equal": (float(got.pan), float(got.tilt)) == want, "edges_equal": bool(same)}

    # -------------------------------------------------------------- one rotational scan
    def _scan_steps(self, stop) -> list:
        """The recorded scan's steps: (first stamp, last stamp, {(stamp, sensor)}) each."""
        rows = [(_ns(r.stamp), int(r.sensor)) for r in stop.scan.readings]
        n = self.sonar_per_step * self.ring_count
        if not rows or len(rows) % n:
            raise Diverged(f"the recorded scan of {stop.name} has {len(rows)} readings, not steps of "
                           f"{self.sonar_per_step} x {self.ring_count}")
        return [(min(t for t, _ in rows[j:j + n]), max(t for t, _ in rows[j:j + n]), set(rows[j:j + n]))
                for j in range(0, len(rows), n)]

    def publish_ranges(self, until: int) -> None:
        """sonar/range by stamp up to ``until``, the readings within the steps of the scan under way
        (no other is taken): those the live node took. One it did not take although it lies among
        a sensor's taken ones it had lost (its input is best effort) or had got after the step's
        last (it takes a sensor's first readings in arrival order): left out, counted."""
        r = self.rec.ranges
        while self.rk < len(r) and r[self.rk][0] <= until:
            t, k, data = r[self.rk]
            self.rk += 1
            w = next(((a, b, keys) for a, b, keys in self.windows if a <= t <= b), None)
            if w is None:                     # between the steps and scans: no reading there is taken
                continue
            if (t, k) not in w[2]:             # not taken: after the sensor's last of the step, or
                # among its readings but not taken live (lost, or it came after the step's last)
                if any(k == k2 and t < t2 for t2, k2 in w[2]):
                    self.ranges_dropped += 1
                continue
            self.pubs[RANGE].publish(data)
            self.since_flow += 1
            self.unsynced += 1

    def sonar_preposition(self, stop) -> None:
        """Before the scan's goal: the odometry up to the latest message at or before the scan's
        first reading (the start the live node took, the robot at rest), the first step's readings."""
        steps = self._scan_steps(stop)
        t_first = steps[0][0]
        s = self.rec.stream
        while self.k < len(s) and not (s[self.k][1] == ODOM and s[self.k][3] > t_first):
            self.play_one()
        self.flow()
        self.sonar_sync(t_first)
        self.windows = steps
        self.publish_ranges(self.windows[0][1])
        self.flow()

    def sonar_sync(self, t_first: int) -> None:
        """Until the sonar node has taken the odometry played so far: the scan's start is its
        latest odometry when the goal comes. A recorded reading from just before the scan (no scan
        takes it) is sent, and passive scans (they leave the rotational scans' state alone) are asked
        for until one has counted it: a passive scan takes the readings up to its latest odometry."""
        from std_srvs.srv import Trigger
        r = self.rec.ranges
        probe = None
        while self.rk < len(r) and r[self.rk][0] < t_first:
            probe = r[self.rk]
            self.rk += 1
        if probe is None:
            return
        self.pubs[RANGE].publish(probe[2])
        self.unsynced += 1
        if self._passive is None:
            self._passive = self.node.create_client(Trigger, "sonar/passive_scan")
        if not self._passive.wait_for_service(timeout_sec=self.timeout):
            raise Diverged("the fresh sonar node serves no sonar/passive_scan")
        deadline = time.monotonic() + self.timeout
        while self.unsynced > 0:
            resp = self.wait_future(self._passive.call_async(Trigger.Request()), "the sonar node's passive scan")
            if resp.success:
                self.unsynced -= int(resp.message.split(" ", 1)[0])
            if time.monotonic() > deadline:
                raise Diverged(f"the fresh sonar node did not take the odometry up to {probe[0] / 1e9:.3f} s")
        self.syncs += 1

    def serve_scan_fresh(self, stop, last_pan) -> dict:
        """The fresh sonar node's scan: its rotation steps answered (ended where the recorded step's
        readings begin, less the node's settle), the readings of each step, the odometry through
        the turn; its scan compared with the recorded one."""
        from builtin_interfaces.msg import Time
        steps = self.windows
        for j in range(1, len(steps)):
            box = self.expect("follow", f"base/follow_path (rotation step {j + 1}/{len(steps)} of {stop.name}'s scan)",
                              ignore_pan=last_pan)
            self.publish_ranges(steps[j][1])
            self.play_until(steps[j][1] + 1)
            self.flow()
            end = steps[j][0] - self.sonar_settle_ns
            res = box["resp"]
            res.outcome = self.FollowPath.Result.OUTCOME_SUCCEEDED
            res.end_time = Time(sec=end // 1_000_000_000, nanosec=end % 1_000_000_000)
            res.message = "replayed rotation step"
            box["done"].set()
        self._want_steps = True
        try:
            while True:
                step = self.expect("scan_step", f"the last step of {stop.name}'s scan", ignore_pan=last_pan)
                if step >= len(steps):
                    break
        finally:
            self._want_steps = False
        s, t_last = self.rec.stream, steps[-1][1]
        while self.k < len(s) and not (s[self.k - 1][1] == ODOM and s[self.k - 1][3] >= t_last):
            self.play_one()                       # the odometry after the last reading
        self.play_until(stop.scan_t)
        self.windows = []
        got = self.wait(lambda: next((m for m in self.sonar_scans if m.header.frame_id == stop.name), None),
                        f"sonar/scan {stop.name} from the fresh sonar node")
        diff = ""
        a, b = stop.scan.readings, got.readings
        if len(a) != len(b):
            diff = f"{len(b)} readings, recorded {len(a)}"
        else:
            for x, y in zip(a, b):
                u = [x.range, x.bearing, x.robot_pose.x, x.robot_pose.y, x.robot_pose.theta, *x.robot_pose_covariance]
                v = [y.range, y.bearing, y.robot_pose.x, y.robot_pose.y, y.robot_pose.theta, *y.robot_pose_covariance]
                if (_ns(x.stamp), x.sensor) != (_ns(y.stamp), y.sensor) or not np.allclose(u, v, rtol=0, atol=self.tol, equal_nan=True):
                    d = np.abs(np.asarray(u, float) - np.asarray(v, float))
                    diff = (f"reading of sensor {y.sensor} at {_ns(y.stamp) / 1e9:.3f} s differs (largest by "
                            f"{np.nanmax(d):.2e} in field {int(np.nanargmax(d))} of range, bearing, x, y, theta, cov)")
                    break
        return {"equal": not diff, "difference": diff, "readings": len(b), "steps": len(steps)}

    def feed_stereo(self, indices: list) -> None:
        """The stereo node's head states (on its own topic): these of the stream, once each."""
        for i in indices:
            if i not in self.fed:
                self.fed.add(i)
                self.pubs[STEREO_STATE].publish(self.rec.states[i][1])

    def flow(self, only: Optional[str] = None) -> None:
        """Flow control: a parameter request to each fresh node, answered. Their inputs are best
        effort, and a burst larger than a process's transport queue is dropped in part; the request
        queues behind what was published before it, so its answer says that has been taken in."""
        from rcl_interfaces.srv import GetParameters
        if not hasattr(self, "_param_clients"):
            self._param_clients = [self.node.create_client(GetParameters, f"/{n}/get_parameters") for n in self.procs]
        futs = []
        for c in self._param_clients:
            if only is not None and c.srv_name != f"/{only}/get_parameters":
                continue
            if not c.wait_for_service(timeout_sec=self.timeout):
                self._check_alive()
                raise Diverged(f"{c.srv_name} is not served")
            futs.append(c.call_async(GetParameters.Request(names=["use_sim_time"])))
        for f in futs:
            self.wait_future(f, "a fresh node's parameter answer (flow control)")
        self.since_flow = 0

    def play_one(self) -> None:
        """Publish the next message of the played streams (only that one)."""
        t, topic, data, stamp = self.rec.stream[self.k]
        self.k += 1
        if self.k - 1 in self.early:              # published already (play_to_pair)
            self.played_to = t
            return
        self.since_flow += 1
        if self.since_flow >= FLOW_EVERY:
            self.flow()
        if topic == WHEELS:
            self._wheels(data)
        else:
            self.pubs[topic].publish(data)
            if topic in (ODOM, STATE):
                self.clock_ns = max(self.clock_ns, stamp)
        self.played_to = t

    # -------------------------------------------------------------- the run
    def replay(self) -> dict:
        from mobi_base.odometry import Odometry
        from mobi_common.description import RobotGeometry, load_robot
        from mobi_interfaces.msg import FrameTransform
        robot = load_robot()
        self.geom = RobotGeometry.from_description(robot)
        self.wheel_names = list(robot["wheels"]["names"])
        self.odo = Odometry(self.geom, odometry_settings(self.run))
        self.last_wheel = None
        self.k, self.played_to = 0, self.rec.start
        # the world model's clock: on sim time it reads the newest odometry or head state it took
        # (mobi_common.participant.StampClock), not /clock
        self.clock_ns = 0
        self.since_flow = 0
        self.early: set = set()
        self.fed: set = set()
        self.rk, self.windows, self.ranges_dropped = 0, [], 0
        self.unsynced, self.syncs, self._passive = 0, 0, None
        self.ring_count = int(robot["sonar"]["count"])
        self.new_frame_check: list = []
        caps = [_ns(c.header.stamp) for st in self.rec.stops for v in st.views for c in v.captures]
        self.next_prefix = {a: self.rec.stereo_prefix.get(b, []) for a, b in zip(caps, caps[1:])}
        self.retakes = 0
        frame_parent = "F_0"
        node = self.node
        # the fresh nodes are up when their subscriptions and servers have matched ours
        self.wait_ready()
        if caps:                                   # the stereo node's head states ahead of the first pair
            self.feed_stereo(self.rec.stereo_prefix.get(caps[0], []))
        for topic in (LEFT_INFO, RIGHT_INFO):       # the cameras' calibration before any pair
            if topic in self.rec.info:
                self.pubs[topic].publish(self.rec.info[topic])
        t_wall0 = time.monotonic()
        for i, stop in enumerate(self.rec.stops):
            self.play_until(stop.anchor)
            pans = [v.pan for v in stop.views]
            goal = self.Sense.Goal(frame_name=stop.name, use_stereo=bool(pans), use_sonar=stop.scan is not None,
                                   pan_angles=pans)
            fut = self.in_spin(lambda: self.sense.send_goal_async(goal))
            box = self.expect("new_frame", f"base/new_frame call of stop {stop.name}")
            T, C = self.odo.new_frame()
            r = box["resp"]
            r.transform = FrameTransform(parent=frame_parent, child=box["req"].name or stop.name, x=float(T[0]),
                                         y=float(T[1]), theta=float(T[2]), covariance=[float(v) for v in C.reshape(-1)])
            if stop.new_frame is not None:      # the base's recorded answer (when it was called is not recorded)
                nf = stop.new_frame
                d = max(abs(nf.x - T[0]), abs(nf.y - T[1]), abs(nf.theta - T[2])) if i else 0.0
                self.new_frame_check.append(d)
                r.transform = FrameTransform(parent=nf.parent, child=nf.child, x=nf.x, y=nf.y, theta=nf.theta,
                                             covariance=list(nf.covariance))
            r.success, r.message = True, f"{frame_parent} -> {r.transform.child}"
            frame_parent = r.transform.child
            box["done"].set()
            caps = []
            last_pan = None
            for v in stop.views:
                cmd = self.expect("command", f"pan_tilt/command to pan {v.pan:.4f} ({stop.name})", ignore_pan=last_pan)
                if abs(self._pan(cmd) - v.pan) > PAN_TOL:
                    raise Diverged(f"{stop.name}: the head commanded to {self._pan(cmd):.6f}, recorded {v.pan:.6f}")
                last_pan = v.pan
                # the world model asks for the view's first capture once it has seen the head
                # settled on states that came after its command: those go to it before the pair,
                # even when the pair is older (a queued one, which it retakes) or the recorder
                # logged them late (a loaded recorder logs a burst of them at one time)
                settle = settled_at(self.rec, self.k, self.clock_ns, v.pan, v.tilt, *self.head_settle)
                if os.environ.get("MOBI_REPLAY_DEBUG"):
                    self.log(f"[replay] debug: view at pan {v.pan:.4f}: commanded at clock {self.clock_ns / 1e9:.3f} s, "
                             + ("no settled head states recorded" if settle is None else
                                f"settled on the state stamped {self.rec.stream[settle][3] / 1e9:.3f} s, logged "
                                f"{self.rec.stream[settle][0] / 1e9:.3f} s")
                             + f"; pairs {[round(_ns(c.header.stamp) / 1e9, 3) for c in v.captures]}")
                for c in v.captures:
                    last = self.fresh_sonar and stop.scan is not None and v is stop.views[-1] and c is v.captures[-1]
                    # before the stop's scan the odometry goes no further than the scan's start (the
                    # live sonar node's latest odometry may have been older than the last pair)
                    self.play_to_pair(_ns(c.header.stamp), self._scan_steps(stop)[0][0] if last else None,
                                      settle if c is v.captures[0] else None)
                    self.flow()
                    box = self.expect("capture", f"stereo/capture at pan {v.pan:.4f} ({stop.name})", ignore_pan=last_pan)
                    if self.fresh_sonar and stop.scan is not None and v is stop.views[-1] and c is v.captures[-1]:
                        self.sonar_preposition(stop)   # before the last pair's answer: the scan comes next
                    caps.append(self.serve_capture(c, box))
            sonar = None
            if stop.scan is not None and self.fresh_sonar:
                if not stop.views:
                    self.sonar_preposition(stop)
                sonar = self.serve_scan_fresh(stop, last_pan)
            elif stop.scan is not None:
                box = self.expect("scan", f"sonar/rotational_scan of {stop.name}", ignore_pan=last_pan)
                if box["req"].frame_id != stop.name:
                    raise Diverged(f"scan goal for {box['req'].frame_id!r}, recorded {stop.name!r}")
                self.play_until(stop.scan_t)
                res = box["resp"]
                res.success, res.scan = True, stop.scan
                if stop.features is not None:
                    res.features = stop.features
                res.message = f"{len(stop.scan.readings)} readings (recorded)"
                box["done"].set()
            handle = self.wait_future(fut, f"the sense goal of {stop.name} accepted")
            if not handle.accepted:
                raise Diverged(f"the fresh worldmodel refused the sense goal of {stop.name}")
            rf = self.in_spin(handle.get_result_async)
            result = self.wait_future(rf, f"the sense result of {stop.name}").result
            if not result.success:
                raise Diverged(f"the fresh worldmodel's sense of {stop.name} failed: {result.message}")
            rep = self.wait(lambda: next((m for m in self.maps if len(m.frames) == i + 1), None),
                            f"worldmodel/map with {i + 1} frames")
            diffs = compare_maps(stop.map, rep, self.tol)
            entry = {"name": stop.name, "differences": diffs, "points": len(rep.points),
                     "objects": len(rep.objects), "max_point_difference": max_point_difference(stop.map, rep),
                     "captures": caps, "sonar": sonar, "message": result.message}
            self.report["stops"].append(entry)
            ok = "same" if not diffs else f"DIFFERENT ({len(diffs)}: {diffs[0]})"
            stereo = sum(c["edges_equal"] for c in caps)
            self.log(f"[replay] {stop.name}: {len(rep.frames)} frames, {len(rep.points)} points, {len(rep.objects)} "
                     f"objects: {ok}; max point difference {entry['max_point_difference']:.2e} m; stereo edges equal "
                     f"to the recorded in {stereo}/{len(caps)} captures"
                     + (f"; sonar scan {'equal to' if sonar['equal'] else 'DIFFERENT from'} the recorded"
                        f"{'' if sonar['equal'] else ' (' + sonar['difference'] + ')'}" if sonar else "")
                     + f"; {result.message}")
        wall = time.monotonic() - t_wall0
        sim = (self.rec.stops[-1].map_t - self.rec.start) / 1e9
        self.report.update(new_frame_from="the bag's worldmodel/new_frame" if self.new_frame_check else
                           "the base's odometry over the recorded wheels/state",
                           new_frame_odometry_difference=max(self.new_frame_check, default=None), new_frame_resends=self.resends,
                           retakes=self.retakes,
                           sonar="fresh" if self.fresh_sonar else "recorded results", ranges_dropped=self.ranges_dropped, wall_s=wall, sim_s=sim, real_time_factor=sim / wall if wall > 0 else math.inf)
        return self.report

    def play_to_pair(self, S: int, odom_limit: Optional[int] = None, settle: Optional[int] = None) -> None:
        """Before a capture: the streams logged before the pair's stamp; ahead of the rest, the head
        states up to the stream index ``settle`` (those the world model settles on: settled_at) and
        every head state stamped up to the pair's stamp that the recorder logged a little later (the
        worldmodel may have settled on it: a capture takes the next pair to complete, and the pair
        completes after its tick's state); the pair itself goes out when the capture asks for it."""
        s = self.rec.stream
        while self.k < len(s) and s[self.k][0] < S and not (
                odom_limit is not None and s[self.k][1] == ODOM and s[self.k][3] > odom_limit):
            self.play_one()
        for i in range(self.k, self.k if settle is None else min(settle + 1, len(s))):
            if s[i][1] == STATE and i not in self.early:
                self.early.add(i)
                self.pubs[STATE].publish(s[i][2])
                self.clock_ns = max(self.clock_ns, s[i][3])
        i = self.k
        while i < len(s) and s[i][0] <= S + LOG_LAG:   # ahead of the rest (odometry, clock): a scan
            if s[i][1] == STATE and s[i][3] <= S and i not in self.early:   # may start at the pair
                self.early.add(i)
                self.pubs[STATE].publish(s[i][2])
                self.clock_ns = max(self.clock_ns, s[i][3])
            i += 1

    def wait_ready(self) -> None:
        def ready():
            p = self.pubs
            return (p[LEFT].get_subscription_count() >= 1 and p[RIGHT].get_subscription_count() >= 1
                    and p[STATE].get_subscription_count() >= 1 and p[STEREO_STATE].get_subscription_count() >= 1 and p[ODOM].get_subscription_count() >= 1
                    and self.vert_pub.get_subscription_count() >= 1
                    and self.node.count_publishers("pan_tilt/command") >= 1 and self.sense.server_is_ready()
                    and self.own_capture.service_is_ready()
                    and (not self.fresh_sonar or (p[RANGE].get_subscription_count() >= 1
                                                  and p[ODOM].get_subscription_count() >= 2)))
        deadline = time.monotonic() + max(self.timeout, 60.0)
        while not ready():
            self._check_alive()
            if time.monotonic() > deadline:
                raise Diverged("the fresh stereo and worldmodel nodes did not come up")
            with self._cond:
                self._cond.wait(0.1)


# ---------------------------------------------------------------------------------------------
# command line

def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mobi bag play BAG --replay-offboard",
                                description="Replay a recorded run's robot-side topics into fresh stereo and "
                                            "worldmodel nodes in lockstep and compare the rebuilt map with the recorded one.")
    p.add_argument("bag")
    p.add_argument("--out", default="", help="directory for the fresh nodes' logs, snapshot and replay.json "
                                             "(default: BAG/../replay)")
    p.add_argument("--domain", type=int, default=None, help="ROS_DOMAIN_ID of the replay (default: from the pid)")
    p.add_argument("--timeout", type=float, default=60.0, help="longest wait for one answer of the fresh nodes [s, wall]")
    p.add_argument("--tol", type=float, default=1e-9, help="largest difference allowed in any number of the map")
    return p


def replay(bag: str, out: str = "", domain: Optional[int] = None, timeout: float = 60.0, tol: float = 1e-9,
           log=print) -> dict:
    """Replay ``bag``; returns the report (``equal``, ``stops``, ``real_time_factor``, ...).
    Raises BagError when the bag cannot be replayed."""
    from mobi_common.testing import pick_domain_id
    t0 = time.monotonic()
    bag_dir = Path(bag).expanduser()
    run_dir = bag_dir.parent if bag_dir.is_dir() else bag_dir.parent.parent
    run = None
    if (run_dir / "run.yaml").is_file():
        try:
            run = yaml.safe_load((run_dir / "run.yaml").read_text())
        except (OSError, yaml.YAMLError) as e:
            raise BagError(f"{run_dir / 'run.yaml'}: cannot read the run's parameters: {e}") from None
    outd = Path(out).expanduser() if out else run_dir / "replay"
    log(f"[replay] reading {bag_dir}")
    bag = open_bag(bag_dir)
    if any(t not in bag.topics for t in (CMD, MAP)):
        read_recording(bag)                        # the error naming what is missing
    if domain is not None:
        dom = domain
    else:                                          # a domain nobody uses (the demo's choice)
        try:
            from mobi_launch.domains import for_demo
            dom, note = for_demo(None)
            log(f"[replay] ROS_DOMAIN_ID={dom} ({note})")
        except Exception as e:  # noqa: BLE001 - no launcher package: the pid's domain
            dom = pick_domain_id()
            log(f"[replay] ROS_DOMAIN_ID={dom} (the pid's; no free-domain look: {e})")
    r = Replayer(None, run, outd, dom, timeout, tol, log, fresh_sonar=RANGE in bag.topics)
    r.start_nodes()                                # they start while the bag is read
    try:
        head_tol = float(node_params(run, "stereo", "mobi_stereo.stereo_node").get("head_state_tolerance", HEAD_TOLERANCE))
        rec = read_recording(bag, progress=lambda n, tot: log(f"[replay] read {100 * n / tot:.0f} % of the bag"),
                             head_tol=head_tol)
        if (run_dir / "worldmodel.snapshot.json").is_file():
            try:
                snap = json.loads((run_dir / "worldmodel.snapshot.json").read_text())
            except (OSError, ValueError):
                snap = None                        # reported with the comparison at the end
            if isinstance(snap, dict):
                check_views(rec, snap, bag_dir)
    except BaseException:
        r.stop_nodes()
        raise
    r.rec = rec
    log(f"[replay] {len(rec.stops)} stops ({', '.join(s.name for s in rec.stops)}), "
        f"{sum(len(v.captures) for s in rec.stops for v in s.views)} captures, "
        f"{sum(s.scan is not None for s in rec.stops)} scans; fresh stereo, worldmodel"
        f"{', sonar' if r.fresh_sonar else ' (the sonar results recorded: no sonar/range in the bag)'} nodes with the "
        f"parameters of {run_dir / 'run.yaml' if run else 'the shipped config files'}; their logs in {outd}")
    report: dict = {"bag": str(bag_dir), "out": str(outd), "domain": dom}
    try:
        r.make_node()
        try:
            report.update(r.replay())
            report["diverged"] = ""
        except Diverged as e:
            report.update(r.report)
            report["diverged"] = str(e)
            log(f"[replay] DIVERGED: {e}")
        finally:
            r.close()
    finally:
        r.stop_nodes()
    snap_rec, snap_rep = run_dir / "worldmodel.snapshot.json", outd / "worldmodel.snapshot.json"
    report["snapshot_differences"] = None
    if not report["diverged"] and snap_rec.is_file() and snap_rep.is_file():
        try:
            a, b = json.loads(snap_rec.read_text()), json.loads(snap_rep.read_text())
        except (OSError, ValueError) as e:
            report["snapshot_differences"] = [f"cannot read a snapshot: {e}"]
        else:
            report["snapshot_differences"] = compare_snapshots(a, b, tol)
            counts = correspondence_counts(b)
            report["correspondences"] = {b["frames"][k]: c for k, c in sorted(counts.items())}
            log(f"[replay] correspondences (every observation's track and status) against {snap_rec}: "
                + ("same" if not report["snapshot_differences"] else "DIFFERENT: " + "; ".join(report["snapshot_differences"][:3])))
            log("[replay] per stop matched/new/rejected: " + ", ".join(
                f"{n} {c['matched']}/{c['new']}/{c['rejected']}" for n, c in report["correspondences"].items()))
    report["equal"] = (not report["diverged"] and len(report.get("stops", [])) == len(rec.stops)
                       and all(not s["differences"] for s in report["stops"]) and not report["snapshot_differences"])
    report["total_wall_s"] = time.monotonic() - t0
    if "real_time_factor" in report:
        log(f"[replay] {report['sim_s']:.1f} s of recorded run replayed in {report['wall_s']:.1f} s of wall time: "
            f"real-time factor {report['real_time_factor']:.1f} ({report['total_wall_s']:.1f} s with reading the bag "
            f"and starting the nodes); pairs retaken {report.get('retakes', 0)} times; sonar readings within a "
            f"sensor's readings of a step that the live node did not take, left out: {report.get('ranges_dropped', 0)}")
    if report.get("new_frame_from"):
        nf = report.get("new_frame_odometry_difference")
        log(f"[replay] base/new_frame answered from {report['new_frame_from']}"
            + (f" (the base's odometry over wheels/state at the sense's start within {nf:.1e})" if nf is not None else ""))
    log(f"[replay] {'SAME MAP' if report['equal'] else 'NOT THE SAME MAP'}: {len(report.get('stops', []))}/"
        f"{len(rec.stops)} stops replayed, tolerance {tol:g}")
    try:
        outd.mkdir(parents=True, exist_ok=True)
        (outd / "replay.json").write_text(json.dumps(report, indent=1, default=str))
    except OSError as e:
        log(f"[replay] cannot write {outd / 'replay.json'}: {e.strerror or e}")
    return report


def main(argv: Optional[List[str]] = None) -> int:
    args = _parser().parse_args(argv)
    try:
        rep = replay(args.bag, args.out, args.domain, args.timeout, args.tol)
    except BagError as e:
        print(f"replay: error: {e}", file=sys.stderr)
        return EXIT_UNREADABLE
    return EXIT_EQUAL if rep["equal"] else EXIT_DIFFERENT


if __name__ == "__main__":
    sys.exit(main())

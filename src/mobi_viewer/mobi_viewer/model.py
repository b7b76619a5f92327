"""The viewer's picture of the run, as plain data (no rclpy, no message types).

The node converts each message it takes into the plain values below and hands them to
:class:`ViewModel`; the Foxglove scene (:mod:`mobi_viewer.scene`) and the status page's JSON
(:meth:`ViewModel.page_state`, :meth:`ViewModel.page_map`) are drawn from it. Poses are
(x, y, theta) with a 3x3 covariance, stamps integer nanoseconds of the run's clock.

The robot drawn on the page is in ``map``: ``worldmodel/pose`` when the world model has one
(its merged pose between stops) not older than odom by more than a second, else ``odom`` composed with the last ``worldmodel/map_to_odom``,
else ``odom`` itself (before the first sense, map = odom by the world model's construction).
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .geometry import RobotShape, ellipse, finite_bounds, transform_points, wrap

REASONS = {0: "none", 1: "bumper", 2: "watchdog", 3: "manual", 4: "hard contact"}
DOOR_STATES = {0: "unknown", 1: "open", 2: "closed"}
#: worldmodel/pose older than odom by more than this: the robot is drawn from odom and map_to_odom
STALE_NS = 1_000_000_000


@dataclass
class Pose2:
    x: float
    y: float
    theta: float
    cov: np.ndarray          # (3, 3) over (x, y, theta)
    stamp_ns: int = 0
    frame: str = "map"

    def xyt(self) -> np.ndarray:
        return np.array([self.x, self.y, self.theta])


@dataclass
class MapData:
    """The world model's map (worldmodel/map) reduced to what is drawn; all in ``frame``."""
    stamp_ns: int = 0
    frame: str = "map"
    frames: list = field(default_factory=list)   # [(name, x, y, theta, cov3 (9,))] pose of F_i in map
    points: list = field(default_factory=list)   # [(id, x, y, cov2 (4,), observations)]
    walls: list = field(default_factory=list)    # [(name, x0, y0, x1, y1)]
    halls: list = field(default_factory=list)    # [(name, x0, y0, x1, y1, width)]
    doors: list = field(default_factory=list)    # [(name, cx, cy, j0x, j0y, j1x, j1y, state)]


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], wrap(a[2] + b[2])])


def _r(v: float, nd: int = 4):
    """A float for JSON (rounded: the page draws pixels; NaN/inf become None)."""
    v = float(v)
    return round(v, nd) if math.isfinite(v) else None


class ViewModel:
    """The latest of every input, thread-safe; ``version`` counts changes (the page's SSE feed
    sends a new state when it moved), ``map_version`` counts maps."""

    def __init__(self, shape: RobotShape):
        self.shape = shape
        self.lock = threading.Lock()
        self.changed = threading.Condition(self.lock)
        self.version = 0
        self.map_version = 0
        self.odom: Optional[Pose2] = None
        self.wm_pose: Optional[Pose2] = None
        self.map_to_odom: Optional[np.ndarray] = None     # (x, y, theta)
        self.sonar: dict[int, tuple[float, int]] = {}     # k -> (range, stamp_ns)
        self.bumpers = [False] * len(shape.bumper_vertices)
        self.contacts: list = []                          # [(kind, x, y, cov2, normal, bumpers)] base_link
        self.verticals: list = []                         # [(x, y, cov2)] base_link
        self.verticals_pose = None                        # robot in map when they came
        self.map = MapData()
        self.route: list = []                             # [(x, y, theta)] in route_frame
        self.route_frame = "map"
        self.estop = {"active": False, "reason": 0, "reason_text": "", "bumpers": [], "stamp_ns": 0}
        self.estop_changed_wall = 0.0                     # time.time() when the viewer took it
        self.progress = {"level": "", "route": [], "current_leg": 0, "current_leg_name": "", "status": "idle",
                         "goal": ""}
        self.clock_ns = 0
        self.counts: dict[str, int] = {}

    # ------------------------------------------------------------------ updates (node thread)
    def _bump(self, key: str) -> None:
        self.counts[key] = self.counts.get(key, 0) + 1
        self.version += 1
        self.changed.notify_all()

    def set_clock(self, ns: int) -> None:
        with self.lock:
            self.clock_ns = max(self.clock_ns, int(ns))

    def set_odom(self, p: Pose2) -> None:
        with self.lock:
            self.odom = p
            self._bump("odom")

    def set_wm_pose(self, p: Pose2) -> None:
        with self.lock:
            self.wm_pose = p
            self._bump("worldmodel/pose")

    def set_map_to_odom(self, xyt) -> None:
        with self.lock:
            self.map_to_odom = np.asarray(xyt, dtype=float)
            self._bump("worldmodel/map_to_odom")

    def set_sonar(self, k: int, rng: float, stamp_ns: int) -> None:
        with self.lock:
            if 0 <= k < len(self.shape.sonar_angles):
                self.sonar[k] = (float(rng), int(stamp_ns))
                self._bump("sonar/range")

    def set_bumpers(self, pressed) -> None:
        with self.lock:
            self.bumpers = [bool(b) for b in pressed]
            self._bump("bumpers")

    def set_contacts(self, contacts) -> None:
        with self.lock:
            self.contacts = list(contacts)
            self._bump("bumpers/contacts")

    def set_verticals(self, verticals) -> None:
        """Edges in base_link at the pair's capture: drawn at the robot's pose when they came."""
        with self.lock:
            self.verticals = list(verticals)
            pose, _ = self.robot_in_map()
            self.verticals_pose = None if pose is None else pose.xyt()
            self._bump("stereo/verticals")

    def set_map(self, m: MapData) -> None:
        with self.lock:
            self.map = m
            self.map_version += 1
            self._bump("worldmodel/map")

    def set_route(self, poses, frame: str) -> None:
        with self.lock:
            self.route, self.route_frame = list(poses), frame
            self._bump("planner/route")

    def set_estop(self, active: bool, reason: int, text: str, bumpers, stamp_ns: int) -> None:
        with self.lock:
            if bool(active) != self.estop["active"]:
                self.estop_changed_wall = time.time()
            self.estop = {"active": bool(active), "reason": int(reason), "reason_text": str(text),
                          "bumpers": [int(k) for k, b in enumerate(bumpers) if b], "stamp_ns": int(stamp_ns)}
            self._bump("base/estop")

    def set_progress(self, **kw) -> None:
        with self.lock:
            self.progress.update(kw)
            self._bump("planner/progress")

    # ------------------------------------------------------------------ derived
    def robot_in_map(self) -> tuple[Optional[Pose2], str]:
        """The robot's pose in map and where it comes from (see the module docstring). Call
        with the lock held."""
        if self.wm_pose is not None and (self.odom is None or self.map_to_odom is None
                                         or self.odom.stamp_ns - self.wm_pose.stamp_ns <= STALE_NS):
            return self.wm_pose, "worldmodel/pose"
        if self.odom is not None and self.map_to_odom is not None:
            p = compose(self.map_to_odom, self.odom.xyt())
            c, s = math.cos(self.map_to_odom[2]), math.sin(self.map_to_odom[2])
            R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
            return Pose2(p[0], p[1], p[2], R @ self.odom.cov @ R.T, self.odom.stamp_ns, "map"), "odom+map_to_odom"
        if self.odom is not None:
            return self.odom, "odom"
        return None, "none"

    def sonar_rays_base(self) -> list:
        """[(k, range, echo, (x0, y0), (x1, y1))] in base_link for the latest reading of each sonar."""
        out = []
        for k in sorted(self.sonar):
            rng, _ = self.sonar[k]
            p0, p1, echo = self.shape.sonar_ray(k, rng)
            if math.isnan(rng):
                continue
            out.append((k, rng, echo, p0, p1))
        return out

    # ------------------------------------------------------------------ the page's JSON
    def page_state(self) -> dict:
        """The status page's live state (everything but the map), in map, rounded for pixels."""
        with self.lock:
            pose, source = self.robot_in_map()
            st = {"version": self.version, "map_version": self.map_version, "clock_ns": self.clock_ns,
                  "wall": time.time(), "pose": None, "pose_source": source, "ellipse": None,
                  "sonar": [], "bumpers": list(self.bumpers), "bumper_segments": [], "contacts": [],
                  "verticals": [], "route": [], "estop": dict(self.estop),
                  "estop_changed_wall": self.estop_changed_wall, "progress": dict(self.progress),
                  "counts": dict(self.counts)}
            if pose is None:
                return st
            X = pose.xyt()
            st["pose"] = {"x": float(X[0]), "y": float(X[1]), "theta": float(X[2]), "stamp_ns": int(pose.stamp_ns),
                          "sigma": [_r(math.sqrt(max(pose.cov[i, i], 0.0)), 5) for i in range(3)]}
            a, b, ang = ellipse(pose.cov[:2, :2])
            st["ellipse"] = {"a": _r(a, 5), "b": _r(b, 5), "angle": _r(ang, 5)}
            for k, rng, echo, p0, p1 in self.sonar_rays_base():
                q = transform_points(X, [p0, p1])
                st["sonar"].append({"k": k, "range": _r(rng) if echo else None, "echo": bool(echo),
                                    "seg": [_r(q[0, 0]), _r(q[0, 1]), _r(q[1, 0]), _r(q[1, 1])]})
            for k in range(len(self.bumpers)):
                q = transform_points(X, list(self.shape.bumper_segment(k)))
                st["bumper_segments"].append([_r(q[0, 0]), _r(q[0, 1]), _r(q[1, 0]), _r(q[1, 1])])
            for kind, cx, cy, cov2, normal, bumpers in self.contacts:
                q = transform_points(X, [[cx, cy]])[0]
                st["contacts"].append({"kind": int(kind), "x": _r(q[0]), "y": _r(q[1]),
                                       "normal": _r(wrap(normal + X[2])), "bumpers": list(bumpers)})
            V = self.verticals_pose if self.verticals_pose is not None else X
            for vx, vy, cov2 in self.verticals:
                q = transform_points(V, [[vx, vy]])[0]
                c2 = np.asarray(cov2, float).reshape(2, 2)
                c, s = math.cos(V[2]), math.sin(V[2])
                R = np.array([[c, -s], [s, c]])
                ea, eb, eang = ellipse(R @ c2 @ R.T)
                st["verticals"].append({"x": _r(q[0]), "y": _r(q[1]), "a": _r(ea, 5), "b": _r(eb, 5), "angle": _r(eang, 5)})
            if self.route_frame in ("map", self.map.frame):
                st["route"] = [[_r(x), _r(y)] for x, y, _ in self.route]
            return st

    def page_map(self) -> dict:
        """The map for the page: frames, points with their 1-sigma ellipses, walls, halls, doors."""
        with self.lock:
            m = self.map
            out = {"map_version": self.map_version, "stamp_ns": m.stamp_ns, "frame": m.frame,
                   "frames": [], "points": [], "walls": [], "halls": [], "doors": []}
            for name, x, y, th, cov3 in m.frames:
                a, b, ang = ellipse(np.asarray(cov3, float).reshape(3, 3)[:2, :2])
                out["frames"].append({"name": name, "x": _r(x), "y": _r(y), "theta": _r(th), "a": _r(a, 5),
                                      "b": _r(b, 5), "angle": _r(ang, 5)})
            for pid, x, y, cov2, nobs in m.points:
                a, b, ang = ellipse(cov2)
                out["points"].append({"id": int(pid), "x": _r(x), "y": _r(y), "a": _r(a, 5), "b": _r(b, 5),
                                      "angle": _r(ang, 5), "observations": int(nobs)})
            out["walls"] = [{"name": n, "seg": [_r(v) for v in seg]} for n, *seg in m.walls]
            out["halls"] = [{"name": n, "seg": [_r(v) for v in (x0, y0, x1, y1)], "width": _r(w)}
                            for n, x0, y0, x1, y1, w in m.halls]
            out["doors"] = [{"name": n, "centre": [_r(cx), _r(cy)], "jambs": [_r(v) for v in (a0, a1, b0, b1)],
                             "state": DOOR_STATES.get(int(s), "unknown")}
                            for n, cx, cy, a0, a1, b0, b1, s in m.doors]
            out["bounds"] = finite_bounds([[[f["x"], f["y"]] for f in out["frames"] if f["x"] is not None],
                                           [[p["x"], p["y"]] for p in out["points"] if p["x"] is not None],
                                           [[w["seg"][0], w["seg"][1]] for w in out["walls"]],
                                           [[w["seg"][2], w["seg"][3]] for w in out["walls"]]], margin=0.0)
            return out

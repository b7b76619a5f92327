"""The bumper ring as a sim Device (SIM_CONTRACT.md).

After every physics step the bumper state is computed from the body pose (bumper_model). It is
published on ``bumpers`` (mobi_interfaces/BumperState, frame ``bumpers.frame_id`` = base_link,
SENSOR_PUB_QOS) at ``bumpers.rate`` Hz of sim time (>= 50 Hz) and at once whenever any switch
changes (in lockstep a periodic state of an unchanged ring goes out after the period's tick, a
change at once, before it). With every BumperState the truth goes out on ``sim/truth/contacts`` (std_msgs/String,
compact JSON, same stamp): ``{"stamp": t, "frame_id": "map", "pose": [x, y, yaw],
"pressed": [k, ...], "contacts": [{"bumper": k, "point": [x, y], "penetration": d, "owner": id},
...]}`` with one entry per pressed bumper, its deepest obstacle point in ``map`` [m], how far that
point is inside the bumper edge [m], and the world face or post touched (built only while
someone subscribes).

Parameters (prefix ``bumpers.``): :class:`BumperDeviceSettings`.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np
from std_msgs.msg import String

from mobi_common.node_util import RELIABLE_QOS, SENSOR_PUB_QOS, declare_settings
from mobi_interfaces.msg import BumperState

from .bumper_model import BumperModel, BumperResult, BumperRing
from .sonar_device import sim_time_msg
from .topics import BUMPERS as TOPIC_BUMPERS
from .topics import TRUTH_CONTACTS as TOPIC_TRUTH_CONTACTS
PARAM_PREFIX = "bumpers."


@dataclass(frozen=True)
class BumperDeviceSettings:
    """Publication of the simulated bumper switches."""

    rate: float = field(default=50.0, metadata={"description": "BumperState rate [Hz] of sim time (>= 50); plus one on every change"})
    frame_id: str = field(default="base_link", metadata={"description": "frame id of BumperState"})
    map_frame: str = field(default="map", metadata={"description": "frame of the truth contact points"})
    publish_truth: bool = field(default=True, metadata={"description": "publish sim/truth/contacts"})

    def __post_init__(self):
        if not (isinstance(self.rate, (int, float)) and math.isfinite(self.rate) and self.rate >= 50.0):
            raise ValueError(f"bumpers.rate: must be >= 50 Hz, got {self.rate!r}")
        for name in ("frame_id", "map_frame"):
            if not isinstance(getattr(self, name), str) or not getattr(self, name):
                raise ValueError(f"bumpers.{name}: must be a non-empty string")


class BumperDevice:
    """Device protocol: ``BumperDevice(node, world, robot, rng)``, ``step(t, body)``."""

    def __init__(self, node, world, robot: dict, rng: np.random.Generator):
        self.node = node
        self.settings = declare_settings(node, BumperDeviceSettings, prefix=PARAM_PREFIX)
        self.ring = BumperRing.from_robot(robot)
        self.model = BumperModel.from_world(self.ring, world)
        self._pub = node.create_publisher(BumperState, TOPIC_BUMPERS, SENSOR_PUB_QOS)
        self._truth = (node.create_publisher(String, TOPIC_TRUTH_CONTACTS, RELIABLE_QOS)
                       if self.settings.publish_truth else None)
        self._period = 1.0 / float(self.settings.rate)
        self._next: float | None = None
        self._last: np.ndarray | None = None
        self._clear, self._clear_pose = -1.0, None
        n = self.ring.count
        self._free = BumperResult(pressed=np.zeros(n, bool), penetration=np.full(n, -np.inf),
                                  point=np.full((n, 2), np.nan), owner=[""] * n)
        self.published = 0
        #: set by the simulator in lockstep: an unchanged state due at the period is held for ``after_tick``
        self.defer = False
        self._held: list = []
        self._msg = BumperState()
        self._msg.header.frame_id = self.settings.frame_id
        self._diag = getattr(node, "diag", None)      # the sim node's Diagnostics, when it has one

    def step(self, t: float, body) -> None:
        """Compute the switches at ``body.pose``; publish when due or when any switch changed."""
        pose = np.asarray(body.pose, dtype=float)
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            if self._diag is not None:
                self._diag.reject("bumpers_bad_pose", f"body pose {pose.tolist()} at t={t:.3f}: state not updated")
            return
        # the circumscribed circle is free by `clearance` at `_clear_pose`: until the body has moved
        # that far nothing can touch it (rotation does not matter), so the contact test is skipped
        if self._clear_pose is not None and np.hypot(*(pose[:2] - self._clear_pose)) < self._clear:
            res = self._free
        else:
            res = self.model.press(pose)
            self._clear, self._clear_pose = res.clearance, pose[:2].copy()
        changed = self._last is None or bool(np.any(res.pressed != self._last))
        if self._next is None or t - self._next > 1.0:
            self._next = float(t)
        due = t + 1e-9 >= self._next
        if not (changed or due):
            return
        if due:
            while self._next <= t + 1e-9:
                self._next += self._period
        if changed and self._diag is not None:
            self._diag.set_value("bumpers.pressed", ",".join(str(int(k)) for k in np.nonzero(res.pressed)[0]) or "-")
        self._last = res.pressed.copy()
        if changed:
            self._held.clear()                           # superseded: a change goes out at once
        elif self.defer:                                 # lockstep: the periodic states of an unchanged ring
            self._held.append((t, res, pose.copy()))     # go out after the tick (no answer depends on them)
            return
        self._publish(t, res, pose)

    def after_tick(self) -> None:
        """Lockstep (``defer``): the held periodic states, now that the tick is out. They reach the
        base with the next tick, before any change published then (a change drops them)."""
        held, self._held = self._held, []
        for item in held:
            self._publish(*item)

    def _publish(self, t: float, res, pose) -> None:
        stamp = sim_time_msg(t)
        msg = self._msg                                   # refilled: stamp and switches change
        msg.header.stamp = stamp
        msg.pressed = res.pressed.tolist()
        self._pub.publish(msg)
        self.published += 1
        if self._truth is not None and self._truth.get_subscription_count() > 0:
            d = {"stamp": round(float(t), 9), "frame_id": self.settings.map_frame,
                 "pose": [round(float(v), 6) for v in pose],
                 "pressed": [int(k) for k in np.nonzero(res.pressed)[0]], "contacts": res.contacts()}
            self._truth.publish(String(data=json.dumps(d, separators=(",", ":"))))

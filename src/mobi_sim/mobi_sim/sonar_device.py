"""The sonar ring as a sim Device (SIM_CONTRACT.md): fires the 12 sensors in slots and publishes.

Firing: ``firing_order`` (a permutation of the sensors) is cut into slots of ``sensors_per_slot``
sensors fired together; slots follow each other every ``sensors_per_slot / (count * rate)`` s of
sim time, so each sensor fires at ``rate`` Hz (robot.yaml ``sonar.rate_per_sensor`` unless the
``sonar.rate_per_sensor`` parameter is > 0). Sensors in one slot must be at least
``crosstalk_guard`` positions apart around the ring (checked at start); they can still hear each
other's chirps through a mirror bounce (``crosstalk`` echoes, see sonar_model). Each firing uses
the body pose of the sim step in which it falls due and is stamped with its due time. In the sim
node the slots that fall due within one burst of physics steps are evaluated together and
published at the end of the burst (``flush``): one model call over all their sensors costs about
what one slot does.

Publishes, per firing of one sensor:
* ``sonar/range`` (sensor_msgs/Range, STREAM_PUB_QOS): ``frame_id`` ``<frame_prefix>k``,
  ULTRASOUND, field_of_view = robot.yaml ``sonar.field_of_view`` (30 deg), min/max range,
  ``range`` per REP-117 (+inf no echo, -inf closer than the minimum), ``variance`` =
  (noise_rel * range)^2 for a finite reading, 0 otherwise;
* ``sim/truth/sonar`` (std_msgs/String, RELIABLE_QOS): compact JSON of the truth label
  ``{"stamp": t, "frame_id": "sonar_k", "sensor": k, "range": r, "true_range": r0, "mechanism":
  "plane|diffuse|dihedral|edge|post|multipath|crosstalk|none", "owner": surface, "via": mirror
  face or "sonar_j", "hit": [x, y] (map), "strength": s, "origin": [x, y], "axis": theta}``;
  non-finite numbers are the strings "inf", "-inf", "nan"; built only while someone subscribes.

Parameters (prefix ``sonar.``): :class:`SonarDeviceSettings` and the echo model's
:class:`~mobi_sim.sonar_model.SonarModelSettings`.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np
from builtin_interfaces.msg import Time
from sensor_msgs.msg import Range
from std_msgs.msg import String

from mobi_common.node_util import RELIABLE_QOS, STREAM_PUB_QOS, declare_settings

from .clock import stamp
from .sonar_model import SonarModel, SonarModelSettings, SonarRing, SonarScene
from .topics import SONAR_RANGE as TOPIC_SONAR_RANGE
from .topics import TRUTH_SONAR as TOPIC_TRUTH_SONAR
PARAM_PREFIX = "sonar."


@dataclass(frozen=True)
class SonarDeviceSettings:
    """Firing schedule and names of the simulated sonar ring."""

    frame_prefix: str = field(default="sonar_", metadata={"description": "frame id of sensor k is <frame_prefix>k"})
    firing_order: tuple = field(default=(0, 3, 6, 9, 1, 4, 7, 10, 2, 5, 8, 11), metadata={
        "description": "permutation of the sensors, cut into slots of sensors_per_slot fired together"})
    sensors_per_slot: int = field(default=4, metadata={"description": "sensors fired together in one slot"})
    crosstalk_guard: int = field(default=3, metadata={
        "description": "minimum index distance around the ring between sensors of one slot"})
    rate_per_sensor: float = field(default=0.0, metadata={
        "description": "firings per second of each sensor [Hz]; <= 0: robot.yaml sonar.rate_per_sensor"})
    publish_truth: bool = field(default=True, metadata={"description": "publish sim/truth/sonar labels"})

    def __post_init__(self):
        if not isinstance(self.frame_prefix, str) or not self.frame_prefix:
            raise ValueError("sonar.frame_prefix: must be a non-empty string")
        order = tuple(self.firing_order)
        if not order or not all(isinstance(k, (int, np.integer)) for k in order):
            raise ValueError(f"sonar.firing_order: must be a list of sensor indices, got {self.firing_order!r}")
        if len(set(order)) != len(order):
            raise ValueError(f"sonar.firing_order: repeats a sensor: {list(order)}")
        if int(self.sensors_per_slot) != self.sensors_per_slot or self.sensors_per_slot < 1:
            raise ValueError(f"sonar.sensors_per_slot: must be an integer >= 1, got {self.sensors_per_slot!r}")
        if len(order) % int(self.sensors_per_slot):
            raise ValueError(f"sonar.sensors_per_slot: {self.sensors_per_slot} does not divide the "
                             f"{len(order)} sensors of firing_order")
        if int(self.crosstalk_guard) != self.crosstalk_guard or self.crosstalk_guard < 0:
            raise ValueError(f"sonar.crosstalk_guard: must be an integer >= 0, got {self.crosstalk_guard!r}")
        if not math.isfinite(self.rate_per_sensor):
            raise ValueError("sonar.rate_per_sensor: must be finite")

    def slots(self, count: int) -> list[list[int]]:
        """The firing slots for a ring of ``count`` sensors; ValueError when the order is not a
        permutation of 0..count-1 or a slot breaks the crosstalk guard."""
        order = [int(k) for k in self.firing_order]
        if sorted(order) != list(range(count)):
            raise ValueError(f"sonar.firing_order: must be a permutation of 0..{count - 1}, got {order}")
        g = int(self.sensors_per_slot)
        slots = [order[i:i + g] for i in range(0, len(order), g)]
        for sl in slots:
            for i, a in enumerate(sl):
                for b in sl[i + 1:]:
                    d = abs(a - b) % count
                    if min(d, count - d) < self.crosstalk_guard:
                        raise ValueError(f"sonar.firing_order: sensors {a} and {b} fire together but are "
                                         f"closer than crosstalk_guard={self.crosstalk_guard}")
        return slots


def sim_time_msg(t: float) -> Time:
    """builtin_interfaces/Time for sim time ``t`` [s] (the sim's one conversion, mobi_sim.clock)."""
    return stamp(t)


class SonarDevice:
    """Device protocol: ``SonarDevice(node, world, robot, rng)``, ``step(t, body)``."""

    def __init__(self, node, world, robot: dict, rng: np.random.Generator):
        self.node = node
        self.settings = declare_settings(node, SonarDeviceSettings, prefix=PARAM_PREFIX)
        self.model_settings = declare_settings(node, SonarModelSettings, prefix=PARAM_PREFIX)
        self.ring = SonarRing.from_robot(robot)
        try:
            self.slots = self.settings.slots(self.ring.count)
        except ValueError as e:
            raise ValueError(f"node {node.get_name()}: bad parameters: {e}") from None
        rate = self.settings.rate_per_sensor if self.settings.rate_per_sensor > 0 else self.ring.rate_per_sensor
        if not rate > 0:
            raise ValueError(f"node {node.get_name()}: bad parameters: sonar rate_per_sensor must be > 0")
        self.slot_period = 1.0 / (rate * len(self.slots))
        self.model = SonarModel(SonarScene.from_world(world), self.ring, self.model_settings)
        self.rng = rng
        self._pub = node.create_publisher(Range, TOPIC_SONAR_RANGE, STREAM_PUB_QOS)
        self._truth = node.create_publisher(String, TOPIC_TRUTH_SONAR, RELIABLE_QOS) if self.settings.publish_truth else None
        self._next: float | None = None
        self._slot = 0
        self.fired = 0
        #: True: ``step`` queues the slots that fall due and ``flush`` fires them together (the sim
        #: node sets it and flushes after every burst); at most ``max_batch`` slots wait
        self.batch = False
        self.max_batch = 16
        self._pending: list[tuple[float, np.ndarray, list]] = []
        self._msgs: dict[int, Range] = {}
        self._diag = getattr(node, "diag", None)      # the sim node's Diagnostics, when it has one

    def step(self, t: float, body) -> None:
        """Fire every slot due by sim time ``t`` [s] at ``body.pose`` (3,) and publish (with
        ``batch`` set: queue them for ``flush``)."""
        if self._next is None:
            self._next = float(t)
        if t - self._next > 1.0:            # far behind (a pause or a huge step): skip, do not burst
            self._next = float(t)
        pose = np.asarray(body.pose, dtype=float)
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            if self._diag is not None:
                self._diag.reject("sonar_bad_pose", f"body pose {pose.tolist()} at t={t:.3f}: no firing")
            while self._next <= t + 1e-9:
                self._next += self.slot_period
            return
        while self._next <= t + 1e-9:
            self._pending.append((self._next, pose.copy(), self.slots[self._slot]))
            self._slot = (self._slot + 1) % len(self.slots)
            self._next += self.slot_period
        if not self.batch or len(self._pending) >= self.max_batch:
            self.flush()

    def flush(self) -> None:
        """Fire the slots that fell due since the last flush, all in one model evaluation (each at
        the body pose of its own step), and publish them in order. The sim node calls this after
        every burst of physics steps when ``batch`` is set; with ``batch`` False ``step`` fires at
        once."""
        if not self._pending:
            return
        pending, self._pending = self._pending, []
        fired = self.fired
        shots = self.model.fire_many([(pose, sensors) for _, pose, sensors in pending], self.rng)
        for (stamp_s, _, _), readings in zip(pending, shots):
            self._publish(stamp_s, readings)
        if self._diag is not None and self.fired != fired:
            self._diag.set_value("sonar.firings", self.fired)

    def fire_slot(self, stamp: float, pose) -> list:
        """Fire the next slot now at ``pose`` and publish it (stamped ``stamp``)."""
        sensors = self.slots[self._slot]
        self._slot = (self._slot + 1) % len(self.slots)
        readings = self.model.fire(pose, sensors, self.rng, simultaneous=True)
        self._publish(stamp, readings)
        return readings

    def _message(self, k: int) -> Range:
        """Sensor k's Range message with its constant fields; refilled for every firing (building a
        message is a good part of what publishing one costs)."""
        msg = self._msgs.get(k)
        if msg is None:
            msg = self._msgs[k] = Range()
            msg.header.frame_id = f"{self.settings.frame_prefix}{k}"
            msg.radiation_type = Range.ULTRASOUND
            msg.field_of_view = float(2.0 * self.ring.half_angle)
            msg.min_range = float(self.ring.min_range)
            msg.max_range = float(self.ring.max_range)
        return msg

    def _publish(self, stamp: float, readings: list) -> None:
        st = sim_time_msg(stamp)
        truth = self._truth is not None and self._truth.get_subscription_count() > 0   # JSON only when heard
        for rd in readings:
            msg = self._message(rd.sensor)
            frame = msg.header.frame_id
            msg.header.stamp = st
            msg.range = float(rd.range)
            msg.variance = float((self.model_settings.noise_rel * rd.range) ** 2) if math.isfinite(rd.range) else 0.0
            self._pub.publish(msg)
            if truth:
                d = {"stamp": round(stamp, 9), "frame_id": frame}
                d.update(rd.as_dict())
                self._truth.publish(String(data=json.dumps(d, separators=(",", ":"))))
            self.fired += 1

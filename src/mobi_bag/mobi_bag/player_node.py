"""``bag_player`` node: republishes a bag's CDR bytes with the recorded timing and QoS.

Each topic gets a publisher with :func:`mobi_bag.ros_qos.playback_qos` of its recorded offered
profiles. :meth:`PlayerNode.play` runs the timing loop in the calling thread while an executor
spins the node elsewhere (services). Services (std_srvs/Trigger, relative names):
``bag/pause``, ``bag/resume``, ``bag/toggle_pause``, ``bag/step`` (while paused: publish the next
message now; the response names it). ``/clock`` (rosgraph_msgs/Clock) is published from bag time
at ``clock`` Hz when set, and frozen while paused.
"""
from __future__ import annotations

import threading
import time

from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger

from mobi_common.node_util import declare_settings

from .player import NS, PlaybackClock, PlayerSettings, parse_remaps, play_window, qualify
from .ros_qos import message_class, playback_qos
from .storage import open_bag
from .topics import CLOCK, PAUSE_SRV, RESUME_SRV, STEP_SRV, TOGGLE_SRV


class PlayerNode(Node):
    """Plays ``settings.bag``. Construction opens the bag (ValueError when it cannot)."""

    def __init__(self, node_name: str = "bag_player", **kwargs):
        super().__init__(node_name, **kwargs)
        s = declare_settings(self, PlayerSettings, topics=("",), remap=("",))
        self.settings = s
        self.bag = open_bag(s.bag)  # BagError (a ValueError) names the file and the problem
        for p in self.bag.problems:
            self.get_logger().warning(f"damaged bag: {p}; playing the readable part")
        remap = parse_remaps(s.remap)
        wanted = {qualify(t) for t in s.topics}
        self.pubs: dict[str, object] = {}
        for name, ti in sorted(self.bag.topics.items()):
            if wanted and name not in wanted:
                continue
            if s.clock > 0 and name == CLOCK:
                continue
            if ti.count == 0:
                continue
            try:
                cls = message_class(ti.type)
            except (ImportError, AttributeError, ValueError) as e:
                self.get_logger().warning(f"not playing {name}: type {ti.type} not importable ({e})")
                continue
            self.pubs[name] = self.create_publisher(cls, remap.get(name, name),
                                                    playback_qos(ti.offered_qos, s.queue_depth))
        self.clock_pub = self.create_publisher(Clock, CLOCK, QoSProfile(
            depth=10, reliability=ReliabilityPolicy.RELIABLE)) if s.clock > 0 else None
        self.pb = PlaybackClock(s.rate)
        self._cond = threading.Condition()
        self._paused_request = s.start_paused
        self._steps = 0
        self._stepped: list[str] = []
        self._stop = False
        self.published = 0
        self.published_by_topic: dict[str, int] = {}
        self.current_bag_time = 0
        self.create_service(Trigger, PAUSE_SRV, self._srv(lambda: self._set_paused(True)))
        self.create_service(Trigger, RESUME_SRV, self._srv(lambda: self._set_paused(False)))
        self.create_service(Trigger, TOGGLE_SRV, self._srv(lambda: self._set_paused(not self._paused_request)))
        self.create_service(Trigger, STEP_SRV, self._step_srv)

    # -- control -----------------------------------------------------------------------------
    def _srv(self, action):
        def cb(request, response):
            action()
            response.success = True
            response.message = "paused" if self._paused_request else "playing"
            return response
        return cb

    def _set_paused(self, paused: bool) -> None:
        with self._cond:
            self._paused_request = paused
            self._cond.notify_all()

    def _step_srv(self, request, response):
        with self._cond:
            if not self._paused_request:
                response.success = False
                response.message = "not paused (call bag/pause first)"
                return response
            self._steps += 1
            n = len(self._stepped)
            self._cond.notify_all()
            ok = self._cond.wait_for(lambda: len(self._stepped) > n or self._stop, timeout=2.0)
            response.success = bool(ok and len(self._stepped) > n)
            response.message = self._stepped[n] if response.success else "nothing left to play"
        return response

    def toggle_pause(self) -> None:
        self._set_paused(not self._paused_request)

    def step(self) -> None:
        with self._cond:
            self._steps += 1
            self._cond.notify_all()

    def stop(self) -> None:
        with self._cond:
            self._stop = True
            self._cond.notify_all()

    # -- playing -----------------------------------------------------------------------------
    def _publish_clock(self, bag_t: int) -> None:
        if self.clock_pub is not None:
            m = Clock()
            m.clock.sec, m.clock.nanosec = divmod(max(0, int(bag_t)), NS)
            self.clock_pub.publish(m)

    def wait_matched(self) -> None:
        """Sleep ``delay`` (interruptible), then wait up to ``wait_for_matched`` for matching."""
        with self._cond:
            self._cond.wait_for(lambda: self._stop, timeout=self.settings.delay)
        deadline = time.monotonic() + self.settings.wait_for_matched
        pubs = list(self.pubs.items())
        if self.clock_pub is not None:
            pubs.append(("/clock", self.clock_pub))
        while time.monotonic() < deadline and not self._stop:
            if all(p.get_subscription_count() >= self.count_subscribers(p.topic_name) for _, p in pubs):
                return
            with self._cond:
                self._cond.wait(0.02)

    def play(self) -> int:
        """Play (loops if set) until done or :meth:`stop`; returns messages published."""
        s = self.settings
        start, end = self.bag.start, self.bag.end
        if start is None or not self.pubs:
            self.get_logger().warning("nothing to play")
            return 0
        w_start, w_stop = play_window(start, end, s.start_offset, s.duration)
        self.wait_matched()
        clock_period = NS / s.clock if s.clock > 0 else None
        while not self._stop:
            now = time.monotonic_ns()
            self.pb.start(w_start, now, paused=self._paused_request)
            self.current_bag_time = w_start
            next_clock = now
            for topic, t, data in self.bag.messages(self.pubs.keys(), w_start, w_stop):
                stepped = False
                while True:
                    with self._cond:
                        if self._stop:
                            break
                        now = time.monotonic_ns()
                        if self._paused_request != self.pb.paused:
                            (self.pb.pause if self._paused_request else self.pb.resume)(now)
                        if self.pb.paused and self._steps > 0:
                            self._steps -= 1
                            stepped = True
                            break
                        due = self.pb.due(t)
                        if now >= due:
                            break
                        if clock_period is not None and now >= next_clock:
                            self._publish_clock(min(self.pb.bag_time(now), t))
                            next_clock = now + clock_period
                        wake = min(due, next_clock if clock_period is not None else due)
                        timeout = 0.1 if wake == float("inf") else max(0.0, (wake - now) / NS)
                        self._cond.wait(min(timeout, 0.1))
                if self._stop:
                    break
                if stepped:
                    self.pb.jump(t, time.monotonic_ns())
                    self._publish_clock(t)
                self.pubs[topic].publish(data)
                self.published += 1
                self.published_by_topic[topic] = self.published_by_topic.get(topic, 0) + 1
                self.current_bag_time = t
                if stepped:
                    with self._cond:
                        self._stepped.append(f"{topic} at {t / NS:.9f}")
                        self._cond.notify_all()
            if not s.loop:
                break
        self._publish_clock(self.current_bag_time)
        for p in self.pubs.values():
            if p.qos_profile.reliability == ReliabilityPolicy.RELIABLE:
                p.wait_for_all_acked(timeout=Duration(seconds=2.0))
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        return self.published

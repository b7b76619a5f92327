"""``bag_recorder`` node: subscribes raw (no deserialization) to the selected topics and writes a
rosbag2 MCAP bag.

Graph polling (``discovery_period``) picks up topics that appear later. Each subscription takes
the QoS that matches all the topic's publishers (:func:`mobi_bag.recorder.adapt_qos`), keep all
(or keep last ``queue_depth``); the publishers' offered profiles are stored in the bag for playback.
The subscriptions sit on a second node that no executor spins: :meth:`RecorderNode.poll` takes
every queued message each ``poll_period`` (one wait-set rebuild per poll instead of per message).
The log time of a message is the middleware's receive time (system clock) or, with ``stamp: sim``,
the sim time at that instant: the value of the last /clock received before it
(:class:`mobi_bag.recorder.SimTimeline`); messages received before the first /clock get the
first value. Counts and losses go to /diagnostics and are returned by :meth:`RecorderNode.close`,
with each subscription's matched writer count (``<topic>.matched_publishers``; :mod:`mobi_bag.matching`).
"""
from __future__ import annotations

import json
import time
from datetime import datetime
from pathlib import Path

from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.exceptions import InvalidHandle
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as Clock_

from mobi_common.node_util import Diagnostics, declare_settings

from .recorder import (RELIABLE, RecorderSettings, SimTimeline, TopicFilter, TopicStats, adapt_qos,
                       format_summary)
from .ros_qos import message_class, to_bag_qos
from .storage import BagError, BagWriter
from .topics import CLOCK


def default_bag_name() -> str:
    return datetime.now().strftime("rosbag2_%Y_%m_%d-%H_%M_%S")


def _take_lost(handler) -> int:
    """Messages lost since the last call, from a subscription's message-lost event handler.

    The handler's node is never spun, so the event is taken directly (rclpy 7.1's EventHandler:
    mark it ready, then ``take_data()`` returns the rmw status or None when nothing happened).
    """
    try:
        handler._ready_to_take_data = True
        info = handler.take_data()
    except (AttributeError, InvalidHandle):
        return 0
    return int(getattr(info, "total_count_change", 0) or 0)


def _never_called(msg) -> None:  # the subscription node is never spun; poll() takes the messages
    raise AssertionError("unreachable")


class RecorderNode(Node):
    """Records topics into ``settings.output``. Call :meth:`close` to finish the bag."""

    def __init__(self, node_name: str = "bag_recorder", **kwargs):
        super().__init__(node_name, **kwargs)
        s = declare_settings(self, RecorderSettings, topics=("",))
        self.settings = s
        self.bag_path = Path(s.output or default_bag_name())
        # BagError (a ValueError) when the directory exists or cannot be created
        self.writer = BagWriter(self.bag_path, compression=s.compression, max_bytes=s.max_bag_size,
                                max_duration=s.max_bag_duration, chunk_size=s.chunk_size)
        self.filter = TopicFilter([self._resolve(t) for t in s.topics], s.regex, s.exclude,
                                  s.all_topics, s.include_hidden)
        self.stats: dict[str, TopicStats] = {}
        self._subs: dict[str, object] = {}
        self._polled: list[tuple] = []
        # subscriptions go on a second node that is never spun (see poll())
        self._sub_node = Node(f"{node_name}_subscriptions", context=self.context,
                              start_parameter_services=False, enable_rosout=False)
        self._skipped: dict[str, str] = {}
        self._pending: list[tuple[object, bytes]] = []   # (topic handle, CDR) awaiting a sim stamp
        self.last_message_time = time.monotonic()
        self.started = time.monotonic()
        self.closed = False
        # reports on wall time: a lockstep run held at t = 0 until the bag records (`mobi loop`) waits
        # for these (mobi_bag.matching), and on sim time none would go out before the run starts
        self.diag = Diagnostics(self, "recording", period=s.status_period, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.diag.set_value("bag", str(self.bag_path))
        # sim-time stamps: a /clock subscription of our own, taken first in every poll
        self._timeline = SimTimeline()
        self._clock_sub = None
        if s.stamp == "sim":
            self._clock_sub = self._sub_node.create_subscription(
                Clock_, CLOCK, _never_called,
                QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=0, reliability=ReliabilityPolicy.BEST_EFFORT),
                event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))
        # wall-clock timers: with use_sim_time the node clock stands still until /clock arrives
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._discovery = self.create_timer(s.discovery_period, self.discover, clock=steady)
        self._poller = self.create_timer(s.poll_period, self.poll, clock=steady)
        self._flusher = self.create_timer(s.chunk_interval, self.writer.flush, clock=steady)
        self._status = self.create_timer(1.0, self._update_status, clock=steady)
        self.get_logger().info(f"recording into {self.bag_path}")

    def _resolve(self, topic: str) -> str:
        try:
            return self.resolve_topic_name(topic)
        except Exception:  # noqa: BLE001 - invalid name: keep as given, never matches a graph name
            return topic

    # -- discovery ---------------------------------------------------------------------------
    def discover(self) -> None:
        """Subscribe to every selected topic that has a publisher and no subscription yet."""
        for name, types in self.get_topic_names_and_types():
            if name in self._subs or name in self._skipped or not self.filter.matches(name):
                if name in self.stats:
                    self.stats[name].set_publishers(self.count_publishers(name))
                continue
            pubs = self.get_publishers_info_by_topic(name)
            if not pubs:
                continue  # only subscribers so far: the QoS to match is unknown
            msgtype = types[0]
            if len(types) > 1:
                self.get_logger().warning(f"{name} has several types {types}; recording {msgtype}")
            self._subscribe(name, msgtype, pubs)

    def _subscribe(self, name: str, msgtype: str, pubs) -> None:
        s = self.settings
        try:
            cls = message_class(msgtype)
        except (ImportError, AttributeError, ValueError) as e:
            self._skip(name, f"type {msgtype} not importable here ({e})")
            return
        offered = [p.qos_profile for p in pubs]
        rel, dur = adapt_qos([(int(q.reliability), int(q.durability)) for q in offered])
        graph_hash = str(pubs[0].topic_type_hash)
        try:
            handle = self.writer.add_topic(name, msgtype, [to_bag_qos(q) for q in offered],
                                           rihs01=graph_hash if graph_hash.startswith("RIHS01_") else None)
        except BagError as e:
            self._skip(name, str(e))
            return
        computed = self.writer.registry.definition(msgtype)[1]
        if graph_hash.startswith("RIHS01_") and graph_hash != computed:
            self.get_logger().warning(f"{name}: type hash from the graph {graph_hash} differs from the "
                                      f".msg definition's {computed}; the embedded definition may be stale")
        st = TopicStats(name, msgtype, reliability=rel)
        st.set_publishers(len(pubs))
        if s.queue_depth > 0:
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=s.queue_depth,
                             reliability=ReliabilityPolicy(rel), durability=DurabilityPolicy(dur))
        else:
            qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=0,
                             reliability=ReliabilityPolicy(rel), durability=DurabilityPolicy(dur))

        def on_lost(info, _st=st):  # not called: poll_events() takes the events (see _take_lost)
            _st.lost_events += int(info.total_count_change)

        try:
            sub = self._sub_node.create_subscription(
                cls, name, _never_called, qos, raw=True,
                event_callbacks=SubscriptionEventCallbacks(message_lost=on_lost, use_default_callbacks=False))
        except Exception as e:  # noqa: BLE001 - unsupported event type in this rmw
            self.get_logger().warning(f"{name}: no 'message lost' events ({e}); sequence gaps only")
            sub = self._sub_node.create_subscription(cls, name, _never_called, qos, raw=True,
                                                     event_callbacks=SubscriptionEventCallbacks(
                                                         use_default_callbacks=False))
        self._polled.append((name, sub, cls, handle, st))
        self._subs[name] = sub
        self.stats[name] = st
        self.get_logger().info(f"subscribed to {name} [{msgtype}] "
                               f"{'reliable' if rel == RELIABLE else 'best_effort'}"
                               f"{', transient_local' if dur == 1 else ''}")

    def _skip(self, name: str, why: str) -> None:
        self._skipped[name] = why
        self.diag.reject("topic_skipped", f"{name}: {why}")

    # -- messages ----------------------------------------------------------------------------
    def _stamp(self, info) -> int:
        """Log time [ns]: receive time, or the sim time (last /clock) at the reception instant."""
        recv = int(info["received_timestamp"])
        if self.settings.stamp == "receive":
            return recv
        t = self._timeline.at(recv)
        return 0 if t is None else t

    def _take_clock(self) -> None:
        if self._clock_sub is None:
            return
        try:
            with self._clock_sub.handle:
                while True:
                    r = self._clock_sub.handle.take_message(Clock_, False)
                    if r is None:
                        return
                    msg, info = r
                    self._timeline.add(int(info["received_timestamp"]),
                                       msg.clock.sec * 1_000_000_000 + msg.clock.nanosec)
        except InvalidHandle:
            return

    def _on_message(self, handle, st: TopicStats, data: bytes, info) -> None:
        self.last_message_time = time.monotonic()
        seq = info.get("publication_sequence_number") if isinstance(info, dict) else None
        st.received(len(data), seq)
        t = self._stamp(info)
        if t <= 0:  # received before the first /clock: hold until sim time is known
            self._pending.append((handle, data))
            return
        if self._pending:
            for h, d in self._pending:
                self.writer.write(h, t, d)
            self._pending.clear()
        self.writer.write(handle, t, data)

    def poll(self) -> int:
        """Take every queued message of every subscription; returns how many were taken.

        The subscriptions live on a node that no executor spins, so a message costs one
        ``take`` here instead of a wait-set rebuild per message (the receive stamp comes from the
        middleware's message info, so polling late does not change it).
        """
        self._take_clock()
        n = 0
        batch = self.settings.drain_batch
        for name, sub, cls, handle, st in self._polled:
            try:
                with sub.handle:
                    for _ in range(batch):
                        r = sub.handle.take_message(cls, True)
                        if r is None:
                            break
                        self._on_message(handle, st, r[0], r[1])
                        n += 1
            except InvalidHandle:
                continue
        return n

    def poll_events(self) -> None:
        """Collect 'message lost' QoS events of every subscription (taken here, not by an executor)."""
        for _name, sub, _cls, _handle, st in self._polled:
            for h in sub.event_handlers:
                st.lost_events += _take_lost(h)

    def _update_status(self) -> None:
        self.poll_events()
        for name, st in self.stats.items():
            self.diag.set_value(f"{name}.messages", st.messages)
            self.diag.set_value(f"{name}.lost", st.lost)
        for name, sub, _cls, _handle, _st in self._polled:    # the reader's side of discovery
            try:
                self.diag.set_value(f"{name}.matched_publishers", sub.get_publisher_count())
            except InvalidHandle:
                continue
        self.diag.set_value("messages", sum(st.messages for st in self.stats.values()))

    # -- end ---------------------------------------------------------------------------------
    def stop_discovery(self) -> None:
        self._discovery.cancel()

    def destroy_node(self) -> None:
        self._polled.clear()
        self._sub_node.destroy_node()
        super().destroy_node()

    def close(self) -> str:
        """Finish the bag (metadata.yaml) and return the summary text."""
        if self.closed:
            return ""
        self.closed = True
        self.poll()
        self.poll_events()
        for name, why in self._skipped.items():
            self.get_logger().warning(f"not recorded: {name}: {why}")
        if self._pending:  # no stamped message after them: first /clock value, else 1 ns
            t0 = self._timeline.first() if len(self._timeline) else 1
            for h, d in self._pending:
                self.writer.write(h, t0, d)
            self._pending.clear()
        duration = time.monotonic() - self.started
        summary = format_summary(list(self.stats.values()), duration, str(self.bag_path))
        self.writer.set_custom_data("mobi_bag.record_summary", json.dumps(
            {n: {"messages": s.messages, "bytes": s.bytes, "lost": s.lost, "lost_events": s.lost_events,
                 "sequence_gaps": s.seq_gaps, "first_seq": s.first_seq, "last_seq": s.last_seq,
                 "reliability": "reliable" if s.reliability == RELIABLE else "best_effort"}
             for n, s in sorted(self.stats.items())}))
        self.writer.close()
        return summary

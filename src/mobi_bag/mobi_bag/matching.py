"""Is the recorder matched, both ways, with every writer of the topics a bag must hold whole?

The ROS graph can show the recorder's subscription before DDS has matched it with a writer: a
node's participant learns of a new reader on its own discovery thread, and until it has, what
its writer publishes is not sent to that reader (reliable or not). So "the recorder subscribes
to t" (the graph) does not mean "the recorder gets what is published on t now". Each side of a
match is known only in its own process:

- the writer's side: every mobi node reports ``matched.<topic>`` on /diagnostics, the number of
  readers its publisher of that topic is matched with (``Publisher.get_subscription_count()``,
  the middleware's matched count; :class:`mobi_common.node_util.Diagnostics`);
- the reader's side: the recorder reports ``<topic>.matched_publishers``
  (``Subscription.get_publisher_count()``).

:class:`MatchWatch` keeps the latest of those reports and :meth:`MatchWatch.missing` says, per
topic, what is not matched yet, against the graph as a third node sees it: the recorder's reader
matched with as many writers as the graph has compatible publishers, and each publisher matched
with as many readers as the graph has compatible subscriptions (the recorder's among them).
"""
from __future__ import annotations

import time

from rclpy.qos import QoSCompatibility, qos_check_compatible

#: the /diagnostics key prefix of a node's publisher matched counts (mobi_common.node_util)
WRITER_KEY = "matched."
#: the /diagnostics key suffix of the recorder's reader matched counts (mobi_bag.recorder_node)
READER_SUFFIX = ".matched_publishers"
#: wall seconds between two looks at the graph in :func:`watch_recording`
GRAPH_EVERY_S = 0.1


def fqn(namespace: str, name: str) -> str:
    """A node's fully qualified name, as its Diagnostics' hardware_id gives it."""
    return f"{namespace.rstrip('/')}/{name}"


def compatible(pub_qos, sub_qos) -> bool:
    """Whether DDS would match a writer offering ``pub_qos`` with a reader asking ``sub_qos``."""
    return qos_check_compatible(pub_qos, sub_qos)[0] != QoSCompatibility.ERROR


class MatchWatch:
    """The latest matched counts per node (hardware_id), from /diagnostics messages (:meth:`add`)."""

    def __init__(self):
        self.reports: dict[str, dict[str, int]] = {}

    def add(self, msg) -> None:
        """Take one DiagnosticArray (use as the /diagnostics subscription callback)."""
        for st in msg.status:
            got = {}
            for kv in st.values:
                if kv.key.startswith(WRITER_KEY) or kv.key.endswith(READER_SUFFIX):
                    try:
                        got[kv.key] = int(kv.value)
                    except ValueError:
                        continue
            if got:
                self.reports.setdefault(st.hardware_id, {}).update(got)

    def missing(self, node, recorder: str, topics) -> list[str]:
        """What keeps the recorder named ``recorder`` from recording what is published now on
        ``topics``, one line per topic (empty when nothing does), as ``node`` sees the graph."""
        out = []
        for t in topics:
            subs = node.get_subscriptions_info_by_topic(t)
            pubs = node.get_publishers_info_by_topic(t)
            mine = [s for s in subs if s.node_name.startswith(recorder)]
            if not mine:
                out.append(f"{t}: the recorder does not subscribe")
                continue
            want = sum(compatible(p.qos_profile, mine[0].qos_profile) for p in pubs)
            have = self.reports.get(fqn(mine[0].node_namespace, recorder), {}).get(t + READER_SUFFIX)
            if have is None or have < want:
                out.append(f"{t}: the recorder's reader is matched with {have} of {want} publishers")
                continue
            for p in pubs:
                who = fqn(p.node_namespace, p.node_name)
                want = sum(compatible(p.qos_profile, s.qos_profile) for s in subs)
                have = self.reports.get(who, {}).get(WRITER_KEY + t)
                if have is None or have < want:
                    out.append(f"{t}: {who}'s publisher is matched with {have} of {want} subscribers")
                    break
        return out


def watch_recording(probe, recorder: str, topics):
    """Subscribe ``probe`` (a :class:`mobi_common.testing.Probe`) to /diagnostics and return a
    function of no arguments giving :meth:`MatchWatch.missing` now (use it in ``probe.wait_for``:
    the probe wakes its waiters after every message). Call its ``close()`` once the wait is over:
    every node's reports, at rate 0 several a wall second, cost the probe's process CPU."""
    from diagnostic_msgs.msg import DiagnosticArray

    from rclpy.qos import QoSProfile, ReliabilityPolicy

    watch = MatchWatch()
    qos = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)   # every node's reports at rate 0
    sub = probe.in_spin(lambda: probe.node.create_subscription(DiagnosticArray, "/diagnostics", watch.add, qos))

    last = {"at": -1.0, "value": None}

    def missing() -> list[str]:     # the graph is asked at most every GRAPH_EVERY_S (the probe's
        now = time.monotonic()      # waits evaluate this at every message it receives)
        if last["value"] is None or last["value"] and now - last["at"] >= GRAPH_EVERY_S:
            last["at"], last["value"] = now, watch.missing(probe.node, recorder, topics)
        return last["value"]

    def close() -> None:
        probe.in_spin(lambda: probe.node.destroy_subscription(sub))
    missing.watch, missing.close = watch, close
    return missing

"""Conversions between rclpy QoS profiles and rosbags' ``Qos`` records (imports rclpy).

Durations: rosbags stores (sec, nsec); rmw's "infinite" is 2^63-1 ns = (9223372036, 854775807),
which is what rosbag2 writes too. The graph reports publishers' history as UNKNOWN with depth 0
(DDS does not share them); those are stored as reported, like rosbag2.
"""
from __future__ import annotations

import importlib

from rclpy.duration import Duration
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                       ReliabilityPolicy)
from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)

INFINITE_NS = 2**63 - 1


def _to_time(d: Duration) -> QosTime:
    ns = min(int(d.nanoseconds), INFINITE_NS)
    sec, nsec = divmod(ns, 1_000_000_000)
    return QosTime(sec, nsec)


def _from_time(t: QosTime) -> Duration:
    ns = t.sec * 1_000_000_000 + t.nsec
    if ns >= INFINITE_NS or ns < 0:
        return Duration(nanoseconds=0)  # rmw: 0 = default (infinite) for deadline/lifespan/lease
    return Duration(nanoseconds=ns)


def _enum(cls, value: int, default):
    try:
        return cls(int(value))
    except ValueError:
        return default


def to_bag_qos(p: QoSProfile) -> Qos:
    """rclpy profile -> rosbags ``Qos`` (what goes into offered_qos_profiles)."""
    return Qos(
        history=_enum(QosHistory, p.history, QosHistory.UNKNOWN),
        depth=int(p.depth),
        reliability=_enum(QosReliability, p.reliability, QosReliability.UNKNOWN),
        durability=_enum(QosDurability, p.durability, QosDurability.UNKNOWN),
        deadline=_to_time(p.deadline),
        lifespan=_to_time(p.lifespan),
        liveliness=_enum(QosLiveliness, p.liveliness, QosLiveliness.UNKNOWN),
        liveliness_lease_duration=_to_time(p.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(p.avoid_ros_namespace_conventions),
    )


def playback_qos(offered: list[Qos], depth: int) -> QoSProfile:
    """A publisher profile that every recorded subscriber could have matched.

    Reliable only when every offered profile was reliable; transient local only when every one
    was (then depth 1: late joiners get the last state, as with a latched topic). Otherwise keep
    last ``depth``. No recorded profile -> reliable, volatile.
    """
    rel = ReliabilityPolicy.RELIABLE
    dur = DurabilityPolicy.VOLATILE
    live = LivelinessPolicy.AUTOMATIC
    if offered:
        if any(q.reliability == QosReliability.BEST_EFFORT for q in offered):
            rel = ReliabilityPolicy.BEST_EFFORT
        if all(q.durability == QosDurability.TRANSIENT_LOCAL for q in offered):
            dur = DurabilityPolicy.TRANSIENT_LOCAL
    return QoSProfile(history=HistoryPolicy.KEEP_LAST,
                      depth=1 if dur == DurabilityPolicy.TRANSIENT_LOCAL else depth,
                      reliability=rel, durability=dur, liveliness=live)


def message_class(msgtype: str):
    """The generated Python class of ``pkg/msg/Name`` (ImportError/AttributeError if absent)."""
    parts = msgtype.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    pkg, sub, name = parts
    return getattr(importlib.import_module(f"{pkg}.{sub}"), name)

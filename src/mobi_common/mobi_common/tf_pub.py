"""Publishing ``/tf`` and ``/tf_static`` (tf2_msgs/TFMessage) from a node, with tf2_ros's QoS.

``/tf``: reliable, volatile, keep last 100; ``/tf_static``: reliable, transient local, keep last 1
(every static transform in one message, so a late subscriber gets them all). tf2_msgs is built by
the set-up from upstream's definitions (src/tf2_msgs); the frames are in :mod:`mobi_common.tf_frames`.
"""
from __future__ import annotations

from geometry_msgs.msg import TransformStamped
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from tf2_msgs.msg import TFMessage

from .tf_frames import Frame

TF_TOPIC = "/tf"
TF_STATIC_TOPIC = "/tf_static"
TF_QOS = QoSProfile(depth=2000, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE)
TF_STATIC_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)


def transform_msg(stamp, frame: Frame) -> TransformStamped:
    t = TransformStamped()
    t.header.stamp, t.header.frame_id, t.child_frame_id = stamp, frame.parent, frame.child
    t.transform.translation.x, t.transform.translation.y, t.transform.translation.z = (float(v) for v in frame.xyz)
    r = t.transform.rotation
    r.x, r.y, r.z, r.w = (float(v) for v in frame.quat)
    return t


class TFPublisher:
    """``/tf`` (``send``) and, when ``static`` frames are given, one latched ``/tf_static`` message."""

    def __init__(self, node, static: list[Frame] | None = None):
        self._node = node
        self._pub = node.create_publisher(TFMessage, TF_TOPIC, TF_QOS)
        self._static_pub = None
        if static:
            self._static_pub = node.create_publisher(TFMessage, TF_STATIC_TOPIC, TF_STATIC_QOS)
            stamp = node.get_clock().now().to_msg()
            self._static_pub.publish(TFMessage(transforms=[transform_msg(stamp, f) for f in static]))

    def send(self, transforms: list[TransformStamped]) -> None:
        self._pub.publish(TFMessage(transforms=transforms))

"""Fixtures of the mobi_bag tests: deterministic messages (seeded; stamps on a fixed grid)."""
from __future__ import annotations

import math
import os

import numpy as np
import pytest

from mobi_common.testing import Probe
from rclpy.serialization import serialize_message

T0 = 1_700_000_000_000_000_000  # [ns] first log time
DT = 10_000_000                 # [ns] between consecutive messages


def make_messages(n: int = 60, seed: int = 7, image_shape=(48, 64)):
    """[(topic, msgtype, t_ns, msg, cdr_bytes)] interleaving four types, one a mobi_interfaces type."""
    from mobi_interfaces.msg import SonarReading, SonarScan
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import Image
    from std_msgs.msg import String

    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        t = T0 + i * DT
        sec, nsec = divmod(t, 1_000_000_000)
        k = i % 4
        if k == 0:
            m = Image()
            m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
            m.header.frame_id = "camera_left"
            m.height, m.width = image_shape
            m.encoding = "mono8"
            m.step = image_shape[1]
            m.data = rng.integers(0, 256, size=image_shape, dtype=np.uint8).tobytes()
            out.append(("/stereo/left/image_raw", "sensor_msgs/msg/Image", t, m))
        elif k == 1:
            m = String(data=f"message {i} \u00e9")
            out.append(("/chatter", "std_msgs/msg/String", t, m))
        elif k == 2:
            m = SonarScan()
            m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
            m.header.frame_id = "odom"
            m.sensor_frame_prefix = "sonar_"
            m.field_of_view = math.radians(30.0)
            m.min_range, m.max_range = 0.15, 10.0
            for j in range(12):
                r = SonarReading()
                r.stamp.sec, r.stamp.nanosec = sec, nsec
                r.sensor = j
                r.bearing = j * math.pi / 6
                r.range = float(rng.uniform(0.2, 9.0)) if j != 5 else math.inf
                r.robot_pose.x, r.robot_pose.y, r.robot_pose.theta = 0.1 * i, -0.2, 0.01 * j
                m.readings.append(r)
            out.append(("/sonar/scan", "mobi_interfaces/msg/SonarScan", t, m))
        else:
            m = Odometry()
            m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
            m.header.frame_id, m.child_frame_id = "odom", "base_link"
            m.pose.pose.position.x = 0.01 * i
            m.pose.pose.orientation.w = 1.0
            m.pose.covariance = [float(v) for v in rng.normal(size=36)]
            out.append(("/odom", "nav_msgs/msg/Odometry", t, m))
    return [(topic, typ, t, m, serialize_message(m)) for topic, typ, t, m in out]


@pytest.fixture(scope="session")
def msgs():
    """60 messages: (topic, msgtype, t_ns, msg, cdr_bytes), 15 per topic, 10 ms apart from T0."""
    return make_messages(60)


@pytest.fixture(scope="session")
def grid():
    return T0, DT


@pytest.fixture
def probe():
    p = Probe("bag_test_probe")
    yield p
    p.close()


@pytest.fixture(scope="session")
def ns() -> str:
    """A namespace of this test session: other sessions that happen to share the ROS domain
    (it is picked from the pid) publish /odom, /wheels/state, /clock too."""
    return f"/bagtest{os.getpid()}"

"""Topic names and QoS profiles of the simulator (one place; relative names, remap freely).

Only ``/clock`` (and ``/diagnostics``, ``/tf``) are absolute. No robot node may subscribe to
anything under ``sim/`` (ground truth and per-reading truth labels are for tests and reports).
"""
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from mobi_common.node_util import LATCHED_QOS, RELIABLE_QOS, SENSOR_PUB_QOS, SENSOR_QOS

__all__ = ["CLOCK", "CLOCK_QOS", "WHEELS_STATE", "WHEELS_STATE_QOS", "WHEELS_COMMAND", "WHEELS_COMMAND_QOS",
           "LOCKSTEP_ACK", "LOCKSTEP_ACK_QOS", "GROUND_TRUTH", "GROUND_TRUTH_QOS", "TRUTH_PREFIX", "TRUTH_SONAR", "TRUTH_CONTACTS",
           "TRUTH_VERTICALS", "BUMPERS", "SONAR_RANGE", "STEREO_LEFT_IMAGE", "STEREO_RIGHT_IMAGE",
           "STEREO_LEFT_INFO", "STEREO_RIGHT_INFO", "PAN_TILT_STATE", "PAN_TILT_COMMAND",
           "SENSOR_PUB_QOS", "SENSOR_QOS", "RELIABLE_QOS", "LATCHED_QOS"]

#: rosgraph_msgs/Clock, sim time, one message per physics step (``clock_every``)
CLOCK = "/clock"
#: as rclcpp's ClockQoS: keep last 1, best effort (a late subscriber wants the newest time only)
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE)

#: sensor_msgs/JointState sim -> base: wheel_0..2 encoder angle [rad] (quantized), velocity [rad/s]
WHEELS_STATE = "wheels/state"
WHEELS_STATE_QOS = SENSOR_PUB_QOS
#: sensor_msgs/JointState base -> sim: wheel velocity set-points [rad/s], by name
WHEELS_COMMAND = "wheels/command"
WHEELS_COMMAND_QOS = RELIABLE_QOS

#: nav_msgs/Odometry, exact pose of base_link in map and its twist in base_link (tests only)
#: lockstep answers of participants other than the base (std_msgs/Header: stamp = tick, frame_id = name)
LOCKSTEP_ACK = "lockstep/ack"
LOCKSTEP_ACK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                              reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)

GROUND_TRUTH = "sim/ground_truth"
GROUND_TRUTH_QOS = SENSOR_PUB_QOS

#: per-reading truth labels of the devices (tests only)
TRUTH_PREFIX = "sim/truth/"
TRUTH_SONAR = TRUTH_PREFIX + "sonar"
TRUTH_CONTACTS = TRUTH_PREFIX + "contacts"
TRUTH_VERTICALS = TRUTH_PREFIX + "verticals"

#: device topics (published by the device plug-ins, listed here so every name has one home)
BUMPERS = "bumpers"
SONAR_RANGE = "sonar/range"
STEREO_LEFT_IMAGE = "stereo/left/image_raw"
STEREO_RIGHT_IMAGE = "stereo/right/image_raw"
STEREO_LEFT_INFO = "stereo/left/camera_info"
STEREO_RIGHT_INFO = "stereo/right/camera_info"
PAN_TILT_STATE = "pan_tilt/state"
PAN_TILT_COMMAND = "pan_tilt/command"

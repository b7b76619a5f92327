"""Topic and service names of mobi_stereo (relative; remap freely) and their QoS profiles."""
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from mobi_common.node_util import RELIABLE_QOS, SENSOR_QOS

LEFT_IMAGE = "stereo/left/image_raw"          # sensor_msgs/Image mono8 | rgb8, rectified pair
RIGHT_IMAGE = "stereo/right/image_raw"
LEFT_INFO = "stereo/left/camera_info"          # sensor_msgs/CameraInfo
RIGHT_INFO = "stereo/right/camera_info"        # right P[0, 3] = -f * baseline
PAN_TILT_STATE = "pan_tilt/state"              # sensor_msgs/JointState pan, tilt [rad]
VERTICALS = "stereo/verticals"                 # mobi_interfaces/VerticalEdgeArray, base_link
CAPTURE = "stereo/capture"                     # std_srvs/Trigger: process the next pair now

IMAGE_QOS = SENSOR_QOS
#: the images over a lossy link (``reliable_images``): reliable, keep the last few pairs
RELIABLE_IMAGE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=4, reliability=ReliabilityPolicy.RELIABLE,
                                durability=DurabilityPolicy.VOLATILE)
INFO_QOS = SENSOR_QOS
STATE_QOS = SENSOR_QOS
VERTICALS_QOS = RELIABLE_QOS

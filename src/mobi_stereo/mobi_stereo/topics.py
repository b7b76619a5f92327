"""Topic and service names of mobi_stereo (relative; remap freely) and their QoS profiles."""
from mobi_common.node_util import RELIABLE_QOS, SENSOR_QOS

LEFT_IMAGE = "stereo/left/image_raw"          # sensor_msgs/Image mono8 | rgb8, rectified pair
RIGHT_IMAGE = "stereo/right/image_raw"
LEFT_INFO = "stereo/left/camera_info"          # sensor_msgs/CameraInfo
RIGHT_INFO = "stereo/right/camera_info"        # right P[0, 3] = -f * baseline
PAN_TILT_STATE = "pan_tilt/state"              # sensor_msgs/JointState pan, tilt [rad]
VERTICALS = "stereo/verticals"                 # mobi_interfaces/VerticalEdgeArray, base_link
CAPTURE = "stereo/capture"                     # std_srvs/Trigger: process the next pair now

IMAGE_QOS = SENSOR_QOS
INFO_QOS = SENSOR_QOS
STATE_QOS = SENSOR_QOS
VERTICALS_QOS = RELIABLE_QOS

"""Topic, service and action names of mobi_worldmodel (relative; remap freely) and their QoS profiles."""
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from mobi_common.node_util import LATCHED_QOS, RELIABLE_QOS, SENSOR_QOS, STREAM_PUB_QOS

# served
SENSE = "worldmodel/sense"                 # action mobi_interfaces/Sense
SAVE = "worldmodel/save"                   # srv mobi_interfaces/SaveMap
LOAD = "worldmodel/load"                   # srv mobi_interfaces/LoadMap
# published
POSE = "worldmodel/pose"                   # geometry_msgs/PoseWithCovarianceStamped, robot in map
MAP = "worldmodel/map"                     # mobi_interfaces/WorldModel, latched
MARKERS = "worldmodel/markers"             # visualization_msgs/MarkerArray, latched
MAP_TO_ODOM = "worldmodel/map_to_odom"     # geometry_msgs/TransformStamped map -> odom, latched (no /tf here)
# used
NEW_FRAME = "base/new_frame"               # srv mobi_interfaces/NewFrame
PAN_TILT_COMMAND = "pan_tilt/command"      # sensor_msgs/JointState pan, tilt [rad]
PAN_TILT_STATE = "pan_tilt/state"          # sensor_msgs/JointState pan, tilt [rad], velocity [rad/s]
CAPTURE = "stereo/capture"                 # std_srvs/Trigger
VERTICALS = "stereo/verticals"             # mobi_interfaces/VerticalEdgeArray in base_link
ROTATIONAL_SCAN = "sonar/rotational_scan"  # action mobi_interfaces/RotationalScan
ODOM = "odom"                              # nav_msgs/Odometry odom -> base_link

STATE_QOS = SENSOR_QOS
ODOM_QOS = SENSOR_QOS
#: stereo/verticals is published reliable; a deeper queue so the capture's pair is not pushed out
#: by the stereo node's own rate-limited stream while the sense waits for it
VERTICALS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=20,
                           reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
COMMAND_QOS = RELIABLE_QOS
POSE_QOS = STREAM_PUB_QOS
MAP_QOS = LATCHED_QOS
MARKERS_QOS = LATCHED_QOS
MAP_TO_ODOM_QOS = LATCHED_QOS

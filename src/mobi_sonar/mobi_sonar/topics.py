"""Topic, service and action names of mobi_sonar (relative; remap freely) and the QoS of its inputs."""
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

SONAR_RANGE = "sonar/range"
ODOM = "odom"
SCAN = "sonar/scan"
FEATURES = "sonar/features"
ROTATIONAL_SCAN = "sonar/rotational_scan"
PASSIVE_SCAN = "sonar/passive_scan"
FOLLOW_PATH = "base/follow_path"
WORLD_MAP = "worldmodel/map"               # mobi_interfaces/WorldModel (latched): its walls are known walls
MAP_TO_ODOM = "worldmodel/map_to_odom"     # geometry_msgs/TransformStamped map -> odom (latched)

#: best effort (REP-2003 sensor data at the consumer) with a deep queue: the simulator publishes the
#: firings of a burst of physics steps together (up to 64 readings), odometry at 50 Hz
INPUT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=500,
                       reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE)

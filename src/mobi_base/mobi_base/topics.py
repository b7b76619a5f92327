"""Topic and service names of mobi_base (relative; remap freely) and the QoS each uses.

Only ``/clock``, ``/tf`` and ``/diagnostics`` are absolute (ARCHITECTURE.md §4).
"""
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from mobi_common.node_util import RELIABLE_QOS, SENSOR_PUB_QOS, SENSOR_QOS

#: sensor_msgs/JointState from the simulator (or hardware): wheel_0..2 encoder angle [rad], rate [rad/s]
WHEELS_STATE = "wheels/state"
#: sensor_msgs/JointState to the wheels: velocity set-points [rad/s] for wheel_0..2
WHEELS_COMMAND = "wheels/command"
#: geometry_msgs/TwistStamped body velocity command in base_link
CMD_VEL = "cmd_vel"
#: mobi_interfaces/AuthorizedTwist: cmd_vel signed with the run's key (command authority)
CMD_VEL_AUTHORIZED = "cmd_vel/authorized"
#: nav_msgs/Odometry, odom -> base_link, pose and twist with covariance
ODOM = "odom"
#: mobi_interfaces/srv/NewFrame: motion since the previous frame with its covariance
NEW_FRAME = "base/new_frame"
#: mobi_interfaces/BumperState from the bumpers (e-stop input)
BUMPERS = "bumpers"
#: sensor_msgs/Range per sonar firing (guarded-move input)
SONAR_RANGE = "sonar/range"
#: std_msgs/Header from the offboard side (link watchdog)
HEARTBEAT = "base/heartbeat"
#: mobi_interfaces/EStop, latched (transient local)
ESTOP = "base/estop"
#: std_srvs/Trigger: clear a latched e-stop
RESET_ESTOP = "base/reset_estop"
#: action mobi_interfaces/FollowPath
FOLLOW_PATH = "base/follow_path"
#: sensor_msgs/JointState pan, tilt [rad] of the head (for its frame on /tf)
PAN_TILT_STATE = "pan_tilt/state"

#: inputs: best effort so that a reliable or a best-effort publisher both match
#: reliable: in lockstep every wheels/state is a tick the base must answer (a lost one stalls the run)
WHEELS_STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50,
                              reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
CMD_VEL_QOS = SENSOR_QOS
PAN_TILT_STATE_QOS = SENSOR_QOS
#: outputs
#: published like a sensor stream (reliable, deep history): a recorder that falls behind at rate 0
#: still gets every command (a keep-last 10 writer overwrote samples a slow reader had not acked)
WHEELS_COMMAND_QOS = SENSOR_PUB_QOS
ODOM_QOS = SENSOR_PUB_QOS

# One sonar firing inside a rotational scan (paper Fig 7).
builtin_interfaces/Time stamp
uint8 sensor               # k of sonar_k
float64 bearing            # [rad] sensor axis in the scan frame
float64 range              # [m] REP-117: +inf no echo, -inf closer than minimum, NaN invalid
geometry_msgs/Pose2D robot_pose   # base_link in the scan frame at the firing [m, m, rad]
float64[9] robot_pose_covariance # row-major 3x3 of (x, y, theta) of robot_pose in the scan frame

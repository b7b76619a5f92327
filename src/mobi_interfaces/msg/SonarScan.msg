# A rotational sonar scan taken at one stop; readings are expressed in header.frame_id
# (the world-model frame of that stop, or odom).
std_msgs/Header header
string sensor_frame_prefix # e.g. "sonar_"
float64 field_of_view      # [rad] full cone angle (30 deg)
float64 min_range          # [m]
float64 max_range          # [m]
SonarReading[] readings

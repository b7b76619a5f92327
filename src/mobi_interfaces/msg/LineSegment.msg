# A straight segment fitted to sonar readings (least squares, paper section 4.3 b).
# Line in normal form: x cos(alpha) + y sin(alpha) = rho.
float64 rho                # [m]
float64 alpha              # [rad]
float64[4] covariance      # row-major 2x2 of (rho, alpha) [m^2, m rad; m rad, rad^2]
geometry_msgs/Point start  # [m] end points in header frame (z = 0)
geometry_msgs/Point end
uint32[] readings          # indices into the scan's readings
float64 rms_residual       # [m]
bool may_be_corner         # about one beam width long: a wall or a dihedral (section 4.3 f)

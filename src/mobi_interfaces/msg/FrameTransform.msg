# An uncertain relation T_{parent,child} = (x, y, theta) between two frames (Smith & Cheeseman).
string parent
string child
float64 x                  # [m] child origin in parent
float64 y                  # [m]
float64 theta              # [rad] child heading in parent, wrapped to (-pi, pi]
float64[9] covariance      # row-major 3x3 over (x, y, theta)

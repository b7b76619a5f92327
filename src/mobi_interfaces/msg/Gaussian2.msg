# A 2-D point with its covariance (a normal density, the paper's eq 1 restricted to the plane).
float64 x                  # [m]
float64 y                  # [m]
float64[4] covariance      # row-major 2x2 [m^2]

# What the sonar interpreter extracted from one scan.
std_msgs/Header header
LineSegment[] lines
Gaussian2[] corners            # dihedral vertices (concave corners, recessed door edges)
geometry_msgs/Polygon free_space   # region swept clear by the echoes [m]
uint32[] specular              # indices of readings explained as specular / multipath
uint32[] multipath             # the subset of `specular` explained as a double bounce (mirror + second surface)
Gaussian2[] patches            # unexplained readings: chord patches on the sensor axis
uint32[] patch_readings        # reading index for each patch
uint32[] corner_readings       # for each corner, how many readings support it
uint32 rejected               # readings refused (NaN, wrong frame, missing pose); counted on /diagnostics
